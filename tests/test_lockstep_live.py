"""The lockstep clock on real processes: determinism, every tick and pair, faults, bad input.

A router, the robot server in lockstep, vision, the arm and head controllers and the recorder,
each its own process; the test drives the clock as the experiment driver does (a Hold).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from components.records.digest import channel_digests, record_digest
from components.records.reader import Recording
from deploy.harness import RouterStack as Stack
from protocols.keys import DEFAULT_ROBOT, VISION_HAND, VISION_OBJECT, clock_done, clock_tick
from protocols.lockstep import VISION_MEMBER, ClockError, Hold, Participant, clock_call, visible
from protocols.messages import ClockDone, ClockTick, JointCommand, Observation
from protocols.rpc import RpcError, encode_request

pytestmark = pytest.mark.slow

LOOP = {
    "vision": ["vision"],
    "arm": ["arm", "--arm", "right"],
    "head": ["head", "--track", "hand"],
}


def start_loop(stack: Stack, record: Path | None = None, *sim_args: str) -> None:
    stack.start("sim", ["sim", "--clock", "lockstep", "--rtf", "max", "--paused", *sim_args])
    for name, args in LOOP.items():
        stack.start(name, [*args, "--clock", "lockstep"])
    if record is not None:
        stack.start("recorder", ["record", "--clock", "lockstep", "-o", str(record)])


def wait_members(stack: Stack, bus, names: set[str], timeout: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for name in stack.procs:
            stack.check_alive(name)
        try:
            status = clock_call(bus, "status", timeout=1.0)
            if names <= {m["name"] for m in status["members"]}:
                return status
        except ClockError:
            pass
        time.sleep(0.1)
    raise TimeoutError(f"members {names} did not all join")


def drive(bus, until: float) -> tuple[Hold, Participant]:
    """Join as the driver, resume the paused clock and hold it at ``until``."""
    driver = Participant(bus, "driver", 0.0)
    driver.join()
    clock_call(bus, "resume")
    hold = Hold(driver, lambda: False)
    hold.advance_to(until)
    return hold, driver


def run_and_record(tmp: Path, sim_s: float) -> Path:
    tmp.mkdir()
    record = tmp / "record.mcap"
    stack = Stack(tmp)
    try:
        start_loop(stack, record)
        bus = stack.bus()
        wait_members(stack, bus, {"vision", "right_arm_ai", "head", "recorder"})
        hold, _ = drive(bus, sim_s)
        hold.stop_here()
    finally:
        stack.close()
    return record


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """One lockstep run of the loop, 1.5 s of sim time, recorded."""
    return run_and_record(tmp_path_factory.mktemp("lockstep") / "run", 1.5)


def test_two_runs_give_identical_payloads_on_every_deterministic_channel(recorded, tmp_path):
    first = recorded
    second = run_and_record(tmp_path / "b", 1.5)
    a = channel_digests(Recording(first))
    b = channel_digests(Recording(second))
    differing = [x.key for x, y in zip(a, b, strict=True) if x.deterministic and x != y]
    assert differing == []
    assert record_digest(a) == record_digest(b)
    keys = {c.key for c in a}
    assert {"icubSim/torso/command/right_arm_ai", "vision/hand", "controllers/head/belief"} <= keys
    # Every controller ticked every period and vision saw every pair, 1.5 s of sim time.
    counts = {c.key: c.count for c in a}
    assert counts["controllers/right_arm_ai/belief"] == pytest.approx(75, abs=1)
    assert counts["controllers/head/belief"] == pytest.approx(75, abs=1)
    assert counts["vision/hand"] == counts["icubSim/cam/left"]


def test_every_tick_of_a_controller_carries_the_observations_it_may_use(recorded):
    """Vision may lag the robot past the observation latency, but a controller's tick goes out
    only once vision reported every observation old enough for that tick: its watermark has
    them all (else what the tick sees would depend on what arrived in time)."""
    observed: dict[str, list[float]] = {VISION_HAND: [], VISION_OBJECT: []}
    ticks: list[ClockTick] = []
    for m in Recording(recorded).raw():
        if m.key in observed:
            observed[m.key].append(Observation.decode(m.payload).t)
        elif m.key == clock_tick(DEFAULT_ROBOT):
            ticks.append(ClockTick.decode(m.payload))
    checked = 0
    for tick in ticks:
        if not {"right_arm_ai", "head"} & set(tick.due):
            continue
        for key, stamps in observed.items():
            usable = sum(visible(t, tick.t, tick.observation_latency) for t in stamps)
            assert tick.watermark.get((VISION_MEMBER, key), 0) >= usable, (tick.t, key)
        checked += 1
    assert checked >= 70  # 1.5 s of 50 Hz ticks
    assert all(len(stamps) >= 40 for stamps in observed.values())


def rerun(record: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "deploy.cli", "rerun", str(record), *args],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
    )


@pytest.mark.parametrize(
    ("member", "command", "keys"),
    [
        ("right_arm_ai", ["arm", "--arm", "right"], 3),
        ("vision", ["vision"], 3),
    ],
)
def test_a_component_rerun_on_its_record_publishes_the_same_bytes(recorded, member, command, keys):
    done = rerun(recorded, member, "--", *command)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "bit-identical: yes" in done.stdout
    rows = [line for line in done.stdout.splitlines() if line.startswith("  ") and "/" in line]
    assert len(rows) == keys
    for row in rows:
        recorded_n, rerun_n, identical = row.split()[1:4]
        assert recorded_n == rerun_n == identical and int(identical) > 0


def test_another_controller_on_the_record_diverges_and_says_where(recorded, tmp_path):
    out = tmp_path / "divergence.json"
    done = rerun(recorded, "right_arm_ai", "--controller", "ik", "--out", str(out), "--", "arm")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "bit-identical: no" in done.stdout
    report = json.loads(out.read_text())
    assert report["command"][-4:] == ["--controller", "ik", "--name", "right_arm_ai"]
    torso = "icubSim/torso/command/right_arm_ai"
    commands = [d for d in report["differences"] if d["key"] == torso]
    assert commands and commands[0]["index"] == 0  # position moves instead of velocities


def test_a_killed_participant_is_let_go_at_once_and_a_hung_one_after_the_timeout(tmp_path):
    stack = Stack(tmp_path)
    try:
        start_loop(stack, None, "--participant-timeout", "1.0")
        bus = stack.bus()
        wait_members(stack, bus, {"vision", "right_arm_ai", "head"})
        hold, _ = drive(bus, 0.2)

        os.kill(stack.procs["head"].pid, signal.SIGKILL)
        started = time.monotonic()
        hold.advance_to(0.5)
        status = clock_call(bus, "status")
        assert status["lost"] == {"head": 1}
        assert "head" not in {m["name"] for m in status["members"]}
        assert time.monotonic() - started < 5.0

        vision = stack.procs["vision"]
        os.kill(vision.pid, signal.SIGSTOP)
        try:
            started = time.monotonic()
            hold.advance_to(0.8)  # waits ~1 s for vision, then goes on without it
            waited = time.monotonic() - started
            status = clock_call(bus, "status")
            assert status["timeouts"] == {"vision": 1}
            assert waited >= 1.0
        finally:
            os.kill(vision.pid, signal.SIGCONT)
        # Back, vision sees the ticks no longer list it, and joins again.
        deadline = time.monotonic() + 20.0
        while "vision" not in {m["name"] for m in clock_call(bus, "status")["members"]}:
            assert time.monotonic() < deadline, "vision did not join again"
            hold.advance_to(hold.t + 0.05)
        hold.advance_to(hold.t + 0.2)
    finally:
        stack.close()


def test_clock_requests_and_dones_that_are_wrong_are_refused_counted_and_change_nothing(
    tmp_path,
):
    stack = Stack(tmp_path)
    try:
        stack.start("sim", ["sim", "--clock", "lockstep", "--rtf", "max", "--paused"])
        bus = stack.bus()
        deadline = time.monotonic() + 60
        while True:
            try:
                clock_call(bus, "status", timeout=1.0)
                break
            except ClockError:
                assert time.monotonic() < deadline
        bad = [
            (dict(op="warp"), "unknown operation 'warp'"),
            (dict(op="step", steps=-1), "not a whole number ≥ 1"),
            (dict(op="step", steps=1.5), "step.steps: expected an integer, got float"),
            (dict(op="step", steps=True), "step.steps: expected an integer, got bool"),
            (dict(op="step", seconds=-0.1), "must be positive"),
            (dict(op="step"), "expected one of 'steps'"),
            (dict(op="join", name="x", session="s", lookahead=-1), "lookahead"),
        ]
        for request, problem in bad:
            op = request.pop("op")
            with pytest.raises(RpcError, match=problem):
                bus.call("icubSim/clock/rpc", encode_request(op, **request))
        clock_call(bus, "join", name="probe", session="one", lookahead=0.0)
        with pytest.raises(ClockError, match="already joined"):
            clock_call(bus, "join", name="probe", session="one", lookahead=0.0)
        with pytest.raises(ClockError, match="taken by another session"):
            clock_call(bus, "join", name="probe", session="two", lookahead=0.0)
        # A done for an instant not yet reached, and one in another's name.
        bus.publish(
            clock_done("icubSim", "probe"),
            ClockDone(t=5.0, seq=1, name="probe", keys=[], counts=[]),
        )
        bus.publish(
            clock_done("icubSim", "probe"),
            ClockDone(t=0.0, seq=2, name="someone", keys=[], counts=[]),
        )
        clock_call(bus, "leave", name="probe", session="one")
        # The world goes on: 25 steps, exactly, then paused again.
        before = clock_call(bus, "status")
        after = clock_call(bus, "step", steps=25, wait=True, timeout=10.0)
        assert after["t"] == pytest.approx(before["t"] + 0.025, abs=1e-9)
        assert after["paused"]
        status = clock_call(bus, "status")
        assert status["members"] == [] and status["joins"] == 1
        # Every refusal was counted on its key (the rpc's, and the done's).
        assert status["rejections"] == {
            "icubSim/clock/rpc": len(bad) + 2,
            "icubSim/clock/done/probe": 2,
        }
        # A command stamped for a time already past (applied 13 ms after t = 0, the robot is
        # at 25 ms) is refused and counted; the board obeys nothing.
        late = JointCommand(
            t=0.0, seq=1, source="late", mode="velocity", names=["torso_yaw"], values=[0.1]
        )
        bus.publish("icubSim/torso/command/late", late)
        clock_call(bus, "step", steps=10, wait=True, timeout=10.0)
        torso = bus.call("icubSim/torso/rpc", encode_request("info"))
        assert torso["rejections"] == {"icubSim/torso/command/late": 1}
        assert torso["obeyed"] == {}
        assert clock_call(bus, "status")["stale_commands"] == 1
    finally:
        stack.close()


def test_rtf_paces_a_lockstep_robot_that_nobody_holds_back(tmp_path):
    stack = Stack(tmp_path)
    try:
        stack.start("sim", ["sim", "--clock", "lockstep", "--rtf", "0.5", "--paused"])
        bus = stack.bus()
        wait_members(stack, bus, set())
        clock_call(bus, "resume")
        started = time.monotonic()
        time.sleep(2.0)
        t = clock_call(bus, "status")["t"]
        assert t <= 0.5 * (time.monotonic() - started) + 0.05  # never ahead of R × wall time
        assert t > 0.5  # and it does run
    finally:
        stack.close()


def test_a_restarted_robot_is_joined_again_and_its_clock_goes_on(tmp_path):
    stack = Stack(tmp_path)
    try:
        start_loop(stack, None)
        bus = stack.bus()
        wait_members(stack, bus, {"vision", "right_arm_ai", "head"})
        clock_call(bus, "resume")
        os.kill(stack.procs["sim"].pid, signal.SIGKILL)
        stack.procs["sim"].wait()
        # A new robot, time from 0 again, running: the members see time go back and join it.
        stack.start("sim", ["sim", "--clock", "lockstep", "--rtf", "max"])
        status = wait_members(stack, bus, {"vision", "right_arm_ai", "head"})
        assert status["joins"] == 3
        deadline = time.monotonic() + 30.0
        while clock_call(bus, "status")["t"] < 1.0:
            assert time.monotonic() < deadline, "the new robot's clock did not go on"
            time.sleep(0.1)
        ticks = bus.call("icubSim/right_arm/rpc", encode_request("info"))["obeyed"]
        assert ticks.get("right_arm_ai", 0) > 20  # the arm commands the new robot
    finally:
        stack.close()
