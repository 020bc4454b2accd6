"""The recorder as a process on a real bus: a router, ``aicub record``, a test-side publisher."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import msgpack
import pytest
import zenoh
from mcap.reader import make_reader

from components.recorder.process import status_key
from components.records.layout import LIVELINESS_TOPIC
from components.records.reader import Recording
from deploy.harness import ROOT
from protocols.bus import qos_for
from protocols.rpc import RpcError, encode_request
from support.synthetic import SystemTraffic

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def traffic() -> SystemTraffic:
    return SystemTraffic(frames=10)


def wait_ready(stack, bus, name="recorder", timeout=30.0) -> dict:
    """The status queryable is declared after the subscriptions: a reply means listening."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            return bus.call(status_key(name), encode_request("status"), timeout=1.0)
        except RpcError:
            stack.check_alive(name)
            time.sleep(0.1)
    raise TimeoutError("recorder did not answer")


def wait_written(bus, count, name="recorder", timeout=20.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status = bus.call(status_key(name), encode_request("status"))
        if status["written"] >= count:
            return status
        time.sleep(0.1)
    raise TimeoutError(f"recorder wrote {status['written']} of {count}: {status['counts']}")


class Publisher:
    """Publishes system traffic in real time from a thread; remembers what it sent and when.

    With congestion control BLOCK on every key (kept by the router on the way to the recorder);
    the bus's live QoS lets images be dropped under congestion. Here every message must
    arrive, so that any loss is the recorder's.
    """

    def __init__(self, bus, traffic, duration):
        self.bus, self.traffic, self.duration = bus, traffic, duration
        self.sent: list[tuple[str, bytes, float]] = []  # key, payload, monotonic time
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run)
        self.publishers = {}

    def publish(self, key, payload):
        if key not in self.publishers:
            qos = {**qos_for(key), "congestion_control": zenoh.CongestionControl.BLOCK}
            self.publishers[key] = self.bus.session.declare_publisher(key, **qos)
        self.publishers[key].put(payload)

    def _run(self):
        start = time.monotonic()
        for item in self.traffic.messages(self.duration):
            delay = start + item.t - time.monotonic()
            if self.stop.wait(max(0.0, delay)):
                return
            payload = item.message.encode()
            self.publish(item.key, payload)
            self.sent.append((item.key, payload, time.monotonic()))

    def run(self):
        self.thread.start()
        self.thread.join()
        return self

    def by_key(self, before=float("inf")):
        out: dict[str, list[bytes]] = {}
        for key, payload, t in self.sent:
            if t < before:
                out.setdefault(key, []).append(payload)
        return out


def recorded_by_key(path):
    out: dict[str, list[bytes]] = {}
    for m in Recording(path).raw():
        out.setdefault(m.key, []).append(m.payload)
    return out


def test_record_a_run_and_read_it_back(stack, tmp_path, traffic):
    deployment = tmp_path / "deploy.toml"
    deployment.write_text('[components.sim]\nargs = ["--rtf", "1"]\n')
    out = tmp_path / "run.mcap"
    stack.start(
        "recorder",
        [
            "record",
            "-o",
            str(out),
            "--meta",
            "experiment=readback",
            "--deployment",
            str(deployment),
        ],
    )
    bus = stack.bus()
    wait_ready(stack, bus)
    probe = stack.bus()
    token = probe.announce("probe")
    pub = Publisher(bus, traffic, duration=1.5).run()
    pub.publish("junk/raw", b"\xc1 not msgpack")  # bad input is recorded as received
    token.undeclare()
    expected = pub.by_key()
    expected["junk/raw"] = [b"\xc1 not msgpack"]
    total = sum(map(len, expected.values()))
    # 1.5 s: states, truth, skins at 100 Hz; images, observations at 30; commands, beliefs at 50
    assert total == 7 * 150 + 5 * 45 + 5 * 75 + 1
    wait_written(bus, total + 3)  # + liveliness: recorder, probe up, probe down
    assert stack.stop("recorder") == 0  # SIGTERM: summary and index written

    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes
    rec = Recording(out)
    assert rec.closed_cleanly
    got = recorded_by_key(out)
    liveliness = [msgpack.unpackb(p) for p in got.pop(LIVELINESS_TOPIC)]
    assert got == expected  # every key, every payload byte, in order
    assert {"component": "probe", "alive": True} in liveliness
    assert liveliness[-1] == {"component": "probe", "alive": False}
    log_times = [m.log_time for m in rec.raw()]
    assert log_times == sorted(log_times)
    span = (log_times[-1] - log_times[0]) / 1e9
    assert 1.3 < span < 10.0  # receive clock in s, generous for a loaded machine
    for m in rec.raw(["icubSim/cam/left"]):
        assert m.publish_time == round(msgpack.unpackb(m.payload)["t"] * 1e9)

    meta = rec.metadata()
    assert {"aicub", "zenoh", "mujoco", "python", "mcap"} <= set(meta["aicub"])
    assert meta["run"] == {"experiment": "readback"}
    assert meta["deployment"]["content"] == deployment.read_text()
    assert meta["recorder"]["dropped"] == "0"


def test_record_only_the_given_keys(stack, tmp_path, traffic):
    out = tmp_path / "states.mcap"
    keys = ["icubSim/*/state", "icubSim/torso/**", "vision/**"]  # overlapping: torso once
    stack.start("recorder", ["record", "-o", str(out), "--keys", *keys])
    bus = stack.bus()
    wait_ready(stack, bus)
    pub = Publisher(bus, traffic, duration=0.5).run()
    wanted = ("icubSim/torso/command/arm_ai", "vision/hand", "vision/hand_left", "vision/object")
    expected = {k: v for k, v in pub.by_key().items() if k.endswith("/state") or k in wanted}
    assert len(expected) == 4 + len(wanted)
    wait_written(bus, sum(map(len, expected.values())) + 1)
    assert stack.stop("recorder") == 0
    got = recorded_by_key(out)
    got.pop(LIVELINESS_TOPIC)
    assert got == expected


def test_split_duration_rotates_the_files_of_a_run(stack, tmp_path, traffic):
    """``--split-duration`` through the recorder's own arguments: complete files of at most
    that much receive time each, that together hold everything sent."""
    out = tmp_path / "split.mcap"
    stack.start("recorder", ["record", "-o", str(out), "--split-duration", "0.5"])
    bus = stack.bus()
    wait_ready(stack, bus)
    sent = Publisher(bus, traffic, duration=1.6).run().by_key()
    wait_written(bus, sum(map(len, sent.values())) + 1)
    assert stack.stop("recorder") == 0
    paths = sorted(tmp_path.glob("split_*.mcap"))
    assert not out.exists() and len(paths) >= 4  # ≥ 1.6 s of traffic after the first token
    got: dict[str, list[bytes]] = {}
    for path in paths:
        rec = Recording(path)
        assert rec.closed_cleanly
        first, last = rec.time_range()
        assert last - first < 0.5e9
        assert "--split-duration 0.5" in rec.metadata()["aicub"]["command"]
        for m in rec.raw():
            got.setdefault(m.key, []).append(m.payload)
    got.pop(LIVELINESS_TOPIC)
    assert got == sent


def test_kill_9_loses_at_most_about_a_second(stack, tmp_path, traffic):
    out = tmp_path / "killed.mcap"
    # chunks far larger than the run, so that only the flush timer can save anything
    recorder = stack.start("recorder", ["record", "-o", str(out), "--chunk-mb", "256"])
    bus = stack.bus()
    wait_ready(stack, bus)
    pub = Publisher(bus, traffic, duration=6.0)
    pub.thread.start()
    time.sleep(3.0)
    killed_at = time.monotonic()
    os.killpg(recorder.pid, signal.SIGKILL)
    recorder.wait()
    pub.stop.set()
    pub.thread.join()

    rec = Recording(out)
    assert not rec.closed_cleanly
    got = recorded_by_key(out)
    got.pop(LIVELINESS_TOPIC)
    sent = pub.by_key()
    for key, payloads in got.items():
        assert payloads == sent[key][: len(payloads)], f"{key}: not a prefix of what was sent"
    # everything published more than a second before the kill is in the file
    for key, payloads in pub.by_key(before=killed_at - 1.0).items():
        assert len(got.get(key, [])) >= len(payloads), key
    assert sum(map(len, got.values())) > 0.5 * sum(map(len, sent.values()))

    def aicub(*args):
        return subprocess.run(
            [sys.executable, "-m", "deploy.cli", *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )

    shown = aicub("info", str(out))
    assert shown.returncode == 0, shown.stderr
    assert "closed:    NO" in shown.stdout and "aicub repair" in shown.stdout
    fixed = tmp_path / "fixed.mcap"
    done = aicub("repair", str(out), "-o", str(fixed))
    assert done.returncode == 0, done.stderr
    assert Recording(fixed).closed_cleanly
    assert list(Recording(fixed).raw()) == list(rec.raw())
    assert "closed:    cleanly" in aicub("info", str(fixed)).stdout
