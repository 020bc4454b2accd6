"""Bad input, live: thousands of malformed messages on every key each running component reads.

A deployment (router, robot server, vision, recorder, supervisor; no restarts, so that a
crash shows) gets, on every key one of its components decodes, a corpus of payloads that must
be refused (:func:`support.faults.malformed`: garbage, a memory bomb, another schema version,
every one-field mutation, unknown joint names, intrinsics OpenCV cannot use) cycled to
``PER_KEY`` messages, as fast as the test can send them; and bad requests on every rpc key.
Judged from the components themselves:

- every process is still the one that started (same pid, no restart);
- each refused message is counted, on its key, exactly (the receivers' rpc ``info``/status);
- the logs name the key and the reason, rate-limited (not one line per message);
- every bad request gets ``ok: false`` with an error that is not an internal one;
- valid traffic goes on during the flood: states without a seq gap, observations, a valid
  command obeyed; a command beyond the limits is clamped;
- resident memory after a second flood is within ``RSS_GROWTH_MIB`` of after the first.
"""

from __future__ import annotations

import re
import threading
import time

import numpy as np
import pytest

from components.records.reader import Recording
from deploy.harness import ComponentSpec, rss_mib, start_deployment, wait_until
from protocols import keys
from protocols.joints import PARTS
from protocols.messages import (
    Belief,
    JointCommand,
    JointState,
    Observation,
    Touch,
)
from protocols.rpc import encode_request
from support.corpus import (
    CONTROLLER_KEYS,
    FUZZ_SOURCE,
    PART_REQUESTS,
    SUPERVISOR_REQUESTS,
    WORLD_REQUESTS,
    bad_requests,
    command_corpus,
    image_corpus,
    observation_corpus,
    state_corpus,
    target_corpus,
)
from support.faults import (
    GARBAGE,
    flood,
    flood_queries,
    logged_rejections,
    malformed,
    repeat,
    wait_for_counts,
)

pytestmark = pytest.mark.slow

ROBOT = "icubSim"
PER_KEY = 1000  #: malformed messages per key and flood
REQUESTS_PER_KEY = 150  #: bad requests per rpc key and flood
RSS_GROWTH_MIB = 30.0  #: allowed resident-memory growth between the two floods
#: How far the joint servo may pass a limit the reference stops at (0.3° at 60 deg/s, 0.5° at
#: the 100 deg/s position-mode speed limit): the reference itself never passes it.
SERVO_OVERSHOOT = 0.012

#: The reach stack, never restarted: a rejection that kills a component shows.
COMPONENTS = [
    ComponentSpec("sim", "sim"),
    ComponentSpec("vision", "vision"),
    ComponentSpec("head", "head"),
    ComponentSpec("arm_ai", "arm", ["--name", "{name}"]),
    ComponentSpec("recorder", "record", ["-o", "{run_dir}/record.mcap"]),
]
DEPLOYMENT_TABLES: dict[str, dict[str, object]] = {
    "router": {"lease_ms": 1000},
    "defaults": {"restart": "never", "start_timeout_s": 90},
}


def record_states(bus, part: str) -> tuple[list[tuple[float, JointState]], object]:
    got: list[tuple[float, JointState]] = []
    sub = bus.subscribe(
        keys.state(ROBOT, part), JointState, lambda _k, m: got.append((time.monotonic(), m))
    )
    return got, sub


def seq_gaps(states: list[JointState]) -> int:
    """States missing between the first and the last received (by ``seq``)."""
    seqs = [s.seq for s in states]
    return (seqs[-1] - seqs[0] + 1) - len(set(seqs)) if seqs else 0


def deployment(tmp_path_factory):
    d = start_deployment(
        tmp_path_factory.mktemp("badinput"), "badinput", COMPONENTS, **DEPLOYMENT_TABLES
    )
    try:
        d.wait_up(180)
        yield d
    finally:
        d.close()


#: The flood test counts every rejection since start-up, so it (and a rerun of it) gets a
#: deployment of its own; the other tests share one (start-up costs ~10 s).
fresh_deployment = pytest.fixture(scope="function")(deployment)
deployed = pytest.fixture(scope="module")(deployment)


def test_thousands_of_malformed_messages_on_every_key_are_counted_and_change_nothing(
    fresh_deployment,
):
    d = fresh_deployment
    bus = d.bus()
    start = d.status()
    pids = {u["name"]: u["pid"] for u in start["units"]}

    traffic = {keys.command(ROBOT, part, FUZZ_SOURCE): command_corpus(part) for part in PARTS}
    traffic |= {keys.camera(ROBOT, eye): image_corpus() for eye in ("left", "right")}
    traffic |= {keys.state(ROBOT, p): state_corpus(p) for p in ("head", "torso", "right_arm")}
    traffic |= {key: observation_corpus() for key in (keys.VISION_HAND, keys.VISION_OBJECT)}
    traffic[keys.target("arm_ai")] = target_corpus()
    traffic[keys.skin(ROBOT, "right_hand")] = malformed(Touch(0.0, 0, 1.0, True))
    payloads = {key: repeat(corpus, PER_KEY) for key, corpus in traffic.items()}
    requests = {keys.part_rpc(ROBOT, part): bad_requests(PART_REQUESTS) for part in PARTS}
    requests[keys.world_rpc(ROBOT)] = bad_requests(WORLD_REQUESTS)
    requests["vision/rpc"] = bad_requests([])
    requests["recorder/recorder/status"] = bad_requests([])
    requests["supervisor/badinput/rpc"] = bad_requests(SUPERVISOR_REQUESTS)
    queries = {k: (r * REQUESTS_PER_KEY)[:REQUESTS_PER_KEY] for k, r in requests.items()}

    arm_states, arm_sub = record_states(bus, "right_arm")
    valid: dict[str, list[float]] = {"hand": [], "arm_ai": [], "head": []}
    bus.subscribe(keys.VISION_HAND, Observation, lambda _k, m: valid["hand"].append(m.t))
    for name in CONTROLLER_KEYS:
        bus.subscribe(keys.belief(name), Belief, lambda _k, m, name=name: valid[name].append(m.t))

    rss: list[dict[str, float]] = []
    queues: list[dict] = []
    rates, replies = [], []
    windows = []
    for _ in range(2):
        begin = {name: len(got) for name, got in valid.items()}
        started = time.monotonic()
        rpc = threading.Thread(
            target=lambda: replies.append(flood_queries(bus.session, queries)), daemon=True
        )
        rpc.start()
        rates.append(flood(bus.session, payloads))
        rpc.join(120)
        windows.append((time.monotonic() - started, begin, {n: len(g) for n, g in valid.items()}))
        time.sleep(1.0)  # let the receivers drain what is in flight
        rss.append({name: rss_mib(pid) for name, pid in pids.items()})
        queues.append(bus.call("recorder/recorder/status", encode_request("status"), 5.0))
    print(f"flood rates {[round(r) for r in rates]} messages/s; RSS MiB {rss}")
    peaks = [q["queue_peak_bytes"] / 2**20 for q in queues]
    print(f"recorder queue peak after each flood: {peaks} MiB")

    # Every process is the one that started.
    status = d.status()
    assert {u["name"]: (u["pid"], u["state"]) for u in status["units"]} == {
        name: (pid, "running") for name, pid in pids.items()
    }, d.log()[-4000:]

    # Each refused message counted on its key, exactly.
    logs = d.run_dir / "logs"

    def sim_counts() -> dict[str, int]:
        counts: dict[str, int] = {}
        for part in PARTS:
            info = bus.call(keys.part_rpc(ROBOT, part), encode_request("info", log=0), 5.0)
            counts |= info["rejections"]
        world = bus.call(keys.world_rpc(ROBOT), encode_request("info"), 5.0)
        return counts | world["rejections"]

    expected_sim = {k: 2 * PER_KEY for k in payloads if "/command/" in k}
    expected_sim |= {k: 2 * REQUESTS_PER_KEY for k in requests if k.startswith(ROBOT)}
    wait_for_counts("the robot server's counts", sim_counts, expected_sim, 90)
    vision_reads = [keys.camera(ROBOT, e) for e in ("left", "right")]
    vision_reads += [keys.state(ROBOT, p) for p in ("head", "torso")]
    expected_vision = {k: 2 * PER_KEY for k in vision_reads}
    expected_vision["vision/rpc"] = 2 * REQUESTS_PER_KEY

    def vision_counts() -> dict[str, int]:
        return bus.call("vision/rpc", encode_request("info"), 5.0)["rejected"]

    wait_for_counts("vision's counts", vision_counts, expected_vision, 90)
    recorder = bus.call("recorder/recorder/status", encode_request("status"), 5.0)
    assert recorder["rejected"] == {"recorder/recorder/status": 2 * REQUESTS_PER_KEY}

    # Every bad request refused with a reason, none by an internal error.
    for flood_replies in replies:
        for key, answers in flood_replies.items():
            assert len(answers) == REQUESTS_PER_KEY, key
            for answer in answers:
                assert answer["ok"] is False and answer["error"], (key, answer)
                assert "internal error" not in answer["error"], (key, answer)

    # Logged with key and reason, at most about once a second per key.
    sim_log = (logs / "sim.log").read_text()
    for part in PARTS:
        key = keys.command(ROBOT, part, FUZZ_SOURCE)
        lines = re.findall(rf"rejected message on {key}: .+", sim_log)
        assert 1 <= len(lines) < 20, (part, len(lines))
    vision_log = (logs / "vision.log").read_text()
    assert re.search(rf"rejected message on {ROBOT}/cam/left: D: 3 coefficients", vision_log) or (
        re.search(rf"rejected message on {ROBOT}/cam/left: .+more since last report", vision_log)
    )

    # The controllers have no rpc: their logs account for every rejection once a last bad
    # message per key, a second after the flood, makes them tell what they held back.
    time.sleep(1.1)
    read = {key for keys_ in CONTROLLER_KEYS.values() for key in keys_}
    flood(bus.session, {key: [GARBAGE[1][1]] for key in read})
    for name, reads in CONTROLLER_KEYS.items():
        for key in reads:

            def accounted(name: str = name, key: str = key) -> bool:
                log = (logs / f"{name}.log").read_text()
                return logged_rejections(log, key) == 2 * PER_KEY + 1

            wait_until(f"{name}'s log to account for every rejection on {key}", accounted, 10)

    # Valid traffic went on: no state lost, observations and beliefs kept coming during each
    # flood (the garbage on the controllers' keys never reached them).
    arm_sub.undeclare()
    states = [s for _, s in arm_states if s.names == list(PARTS["right_arm"])]
    assert seq_gaps(states) == 0
    assert np.allclose(np.diff([s.t for s in states]), 0.01, atol=1e-6)  # 100 Hz of sim time
    for seconds, before, after in windows:
        made = {name: after[name] - before[name] for name in before}
        print(f"during a {seconds:.1f} s flood: {made}")
        assert all(n > 0 for n in made.values()), made

    # Memory stays bounded: a second flood grows no process by more than a few MiB, except
    # the recorder by what its receive queue (bounded, --queue-mb) held at its peak: payload
    # bytes, counted by the queue, and about as much again in per-message Python objects
    # (most of the flood is messages of a few hundred bytes).
    for name in pids:
        allowed = RSS_GROWTH_MIB + (2 * peaks[1] if name == "recorder" else 0.0)
        assert rss[1][name] - rss[0][name] < allowed, (name, rss)


def test_commands_beyond_the_limits_are_clamped_and_the_robot_stays_in_them(deployed):
    d = deployed
    bus = d.bus()
    arm = keys.part_rpc(ROBOT, "left_arm")  # the arm no controller commands here
    info = bus.call(arm, encode_request("info", log=0), 5.0)
    elbow = info["names"].index("elbow")
    upper = info["upper"][elbow]
    states, sub = record_states(bus, "left_arm")
    for i in range(10):
        far = JointCommand(0.0, i, "test", "position", ["elbow"], [100.0], [10.0])
        bus.publish(keys.command(ROBOT, "left_arm", far.source), far)
    wait_until(
        "the elbow at its upper limit",
        lambda: states and abs(states[-1][1].position[elbow] - upper) < 0.01,
        20,
    )
    after = bus.call(arm, encode_request("info", log=0), 5.0)
    assert after["clamped"] - info["clamped"] == 10
    time.sleep(0.5)
    sub.undeclare()
    overshoot = max(s.position[elbow] for _, s in states) - upper
    print(f"elbow overshoot beyond its limit: {overshoot * 1e3:.3f} mrad")
    assert overshoot < SERVO_OVERSHOOT


def test_the_record_keeps_bad_input_as_received_and_every_state(deployed):
    """The recorder stores what it received, garbage included; its readers skip what does
    not decode, and the robot's own states are all there."""
    d = deployed
    bus = d.bus()
    key = keys.command(ROBOT, "left_arm", FUZZ_SOURCE)
    corpus = command_corpus("left_arm")
    flood(bus.session, {key: repeat(corpus, 300)})
    time.sleep(1.5)
    d.close()
    record = Recording(d.run_dir / "record.mcap")
    assert record.closed_cleanly
    raw = [m.payload for m in record.raw([key])]
    assert raw[-300:] == repeat(corpus, 300)
    robot = list(PARTS["right_arm"])  # the robot's own states, not the injected ones
    states = [m.message for m in record.messages([keys.state(ROBOT, "right_arm")])]
    states = [s for s in states if s.names == robot]
    assert len(states) > 100 and seq_gaps(states) == 0
