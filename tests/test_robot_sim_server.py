"""``aicub sim`` as a real process on a real router, seen from a test client on the bus."""

from __future__ import annotations

import math
import threading
import time
from collections import defaultdict
from dataclasses import replace

import cv2
import msgpack
import numpy as np
import pytest

from deploy.harness import RouterStack, cpu_seconds, thread_cpu_seconds
from kinematics import PinholeCamera, nominal_model
from protocols import keys
from protocols.bus import Bus
from protocols.codec import Message
from protocols.lockstep import Ledger
from protocols.messages import Image, JointCommand, JointState, Touch, WorldTruth
from protocols.rpc import RpcError, encode_request
from robot_sim.discrepancy import PRESETS
from robot_sim.poses import SEED_START_POSE_DEG, radians
from robot_sim.server import Outbox

pytestmark = pytest.mark.slow

ROBOT = keys.DEFAULT_ROBOT
DEG = math.pi / 180.0
PARTS = ("torso", "head", "right_arm", "left_arm")
MARKER_HSV = ((15, 101, 144), (34, 231, 255))


class Collector:
    """Keeps every message received on some keys, with its wall-clock arrival time."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.messages: dict[str, list[Message]] = defaultdict(list)
        self.arrivals: dict[str, list[float]] = defaultdict(list)  # time.monotonic(), s
        self._lock = threading.Lock()

    def listen(self, key: str, message_type: type[Message]) -> None:
        def keep(k: str, msg: Message) -> None:
            now = time.monotonic()
            with self._lock:
                self.messages[k].append(msg)
                self.arrivals[k].append(now)

        self.bus.subscribe(key, message_type, keep)

    def get(self, key: str) -> list:
        with self._lock:
            return list(self.messages[key])

    def timed(self, key: str, after: float) -> list[tuple[float, Message]]:
        """(arrival time, message) of the messages on ``key`` with sim time t > ``after``."""
        with self._lock:
            pairs = zip(self.arrivals[key], self.messages[key], strict=True)
            return [(arrival, m) for arrival, m in pairs if m.t > after]

    def clear(self) -> None:
        with self._lock:
            self.messages.clear()
            self.arrivals.clear()

    def first(self, key: str, accept, timeout: float = 20.0) -> Message:
        """The first message on ``key`` for which ``accept(message)`` holds."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = [m for m in self.get(key) if accept(m)]
            if found:
                return found[0]
            time.sleep(0.02)
        raise TimeoutError(f"{key}: no message as expected in {timeout} s")

    def wait(self, key: str, n: int = 1, timeout: float = 20.0, after: float = -1.0) -> list:
        """The messages on ``key`` with t > ``after``, once there are ``n`` of them."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = [m for m in self.get(key) if m.t > after]
            if len(found) >= n:
                return found
            time.sleep(0.02)
        raise TimeoutError(f"{key}: fewer than {n} messages after t={after} in {timeout} s")


def rpc(bus: Bus, key: str, op: str, **args) -> dict:
    return bus.call(key, encode_request(op, **args), timeout=5.0)


def command(
    source: str,
    names: list[str],
    values: list[float],
    mode: str = "velocity",
    ref_speed: list[float] | None = None,
) -> JointCommand:
    return JointCommand(
        t=0.0, seq=0, source=source, mode=mode, names=names, values=values, ref_speed=ref_speed
    )


def joint(states: list[JointState], name: str) -> np.ndarray:
    """(t, position) rows of one joint."""
    i = states[0].names.index(name)
    return np.array([(s.t, s.position[i]) for s in states])


def pose_of(states_by_part: dict[str, JointState]) -> dict[str, float]:
    return {
        f"{part}/{n}": x
        for part, s in states_by_part.items()
        for n, x in zip(s.names, s.position, strict=True)
    }


def obeyed_times(info: dict, after: float) -> list[float]:
    """Sim times of the commands a board obeyed after ``after``."""
    return [t for t, _source in info["obeyed_log"] if t > after]


def steady_rows(rows: np.ndarray, info: dict, after: float) -> np.ndarray:
    """The (t, position) rows of the longest stretch in which the board obeyed a command at
    least every 50 ms, its first 0.2 s (the servo's start-up) left out. The commands come
    from this process in wall time: on a loaded machine a stall of more than the watchdog's
    100 ms stops the joint, and the speed measured across it would be the stall's, not the
    board's."""
    times = np.array(obeyed_times(info, after))
    breaks = np.flatnonzero(np.diff(times) > 0.05)
    starts = np.concatenate(([0], breaks + 1))
    ends = np.concatenate((breaks, [len(times) - 1]))
    longest = int(np.argmax(times[ends] - times[starts]))
    first, last = times[starts[longest]], times[ends[longest]]
    assert last - first > 0.5, f"no steady stretch of commands: {times}"
    return rows[(rows[:, 0] > first + 0.2) & (rows[:, 0] < last)]


def send_for(bus: Bus, part: str, cmd: JointCommand, seconds: float, period: float = 0.02):
    key = keys.command(ROBOT, part, cmd.source)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        bus.publish(key, cmd)
        time.sleep(period)


class Robot:
    """A running router + ``aicub sim`` and a client listening to everything it publishes."""

    def __init__(self, stack: RouterStack, *args: str, prefix: str = ROBOT) -> None:
        self.stack = stack
        self.prefix = prefix
        stack.start("sim", ["sim", *args, *(["--robot", prefix] if prefix != ROBOT else [])])
        stack.wait_alive("sim")
        self.bus = stack.bus()
        self.seen = Collector(self.bus)
        for part in PARTS:
            self.seen.listen(keys.state(prefix, part), JointState)
        for eye in ("left", "right"):
            self.seen.listen(keys.camera(prefix, eye), Image)
        self.seen.listen(keys.world_truth(prefix), WorldTruth)
        for hand in ("right_hand", "left_hand"):
            self.seen.listen(keys.skin(prefix, hand), Touch)
        self.seen.wait(keys.state(prefix, "right_arm"))

    def world(self, op: str, **args) -> dict:
        return rpc(self.bus, keys.world_rpc(self.prefix), op, **args)

    def part(self, part: str, op: str, **args) -> dict:
        return rpc(self.bus, keys.part_rpc(self.prefix, part), op, **args)

    def reset(self, pose: dict[str, float] | None = None) -> float:
        """Reset the world (and forget what was received); returns the sim time of the reset."""
        t = self.world("reset", **({"pose": pose} if pose else {}))["t"]
        for part in PARTS:
            self.part(part, "set_active_source", source=None)
        self.seen.clear()
        return t

    def states_at(self, after: float) -> dict[int, dict[str, JointState]]:
        """Complete sets of part states after sim time ``after``, by seq."""
        by_seq: dict[int, dict[str, JointState]] = defaultdict(dict)
        for part in PARTS:
            for s in self.seen.get(keys.state(self.prefix, part)):
                if s.t > after:
                    by_seq[s.seq][part] = s
        return {seq: parts for seq, parts in by_seq.items() if len(parts) == len(PARTS)}

    def alive(self) -> None:
        self.stack.check_alive("sim")

    def states_until(self, part: str, t: float) -> list[JointState]:
        """All states of ``part`` received so far, once one with sim time past ``t`` arrived
        (waiting in sim time keeps the tests right on a loaded machine, whatever the rtf)."""
        self.seen.wait(keys.state(self.prefix, part), after=t, timeout=60.0)
        return self.seen.get(keys.state(self.prefix, part))


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    stack = RouterStack(tmp_path_factory.mktemp("sim"))
    try:
        yield Robot(stack)
    finally:
        stack.close()


def rate(times: np.ndarray) -> float:
    """Messages per second over the span of ``times`` (s)."""
    return (len(times) - 1) / (times[-1] - times[0])


def test_rates_are_100_hz_for_states_and_30_hz_for_images_in_sim_and_wall_time(robot):
    """States, truth and touch at 100 Hz and images at 30 Hz (±15%, as the issue asks), both
    in the messages' own sim time ``t`` and in wall-clock arrival time at this client; and the
    server's own achieved real-time factor (its ``info``, over windows of ≥ 2 s) is 1 ± 0.15.
    A server that keeps sim-time rates but runs at 0.3× real time fails the last two. (At a
    load average of 4 on 2 cores the arrival rates were within 1% and the factor 0.99.)"""
    t0 = robot.reset()
    robot.seen.wait(keys.camera(ROBOT, "right"), n=90, after=t0, timeout=60.0)
    rate_keys = [keys.state(ROBOT, p) for p in PARTS]
    rate_keys += [keys.world_truth(ROBOT), keys.skin(ROBOT, "right_hand")]
    expected = {key: 100.0 for key in rate_keys}
    expected |= {keys.camera(ROBOT, eye): 30.0 for eye in ("left", "right")}
    for key, hz in expected.items():
        arrivals, messages = zip(*robot.seen.timed(key, after=t0), strict=True)
        assert len(messages) > 2.5 * hz, key
        assert rate(np.array([m.t for m in messages])) == pytest.approx(hz, rel=0.15), key
        assert rate(np.array(arrivals)) == pytest.approx(hz, rel=0.15), key
    deadline = time.monotonic() + 20.0
    while (achieved := robot.world("info")["rtf_achieved"]) is None:
        assert time.monotonic() < deadline, "the server measured no real-time factor"
        time.sleep(0.5)
    assert achieved == pytest.approx(1.0, abs=0.15)
    for eye in ("left", "right"):
        images = [m for m in robot.seen.get(keys.camera(ROBOT, eye)) if m.t > t0]
        for image in images:
            assert (image.width, image.height, image.encoding) == (320, 240, "rgb8")
            assert len(image.data) == 320 * 240 * 3
        np.testing.assert_allclose(
            images[0].K, [257.34083, 0, 160, 0, 257.34083, 120, 0, 0, 1], atol=1e-4
        )
    lefts = {m.seq: m.t for m in robot.seen.get(keys.camera(ROBOT, "left"))}
    rights = {m.seq: m.t for m in robot.seen.get(keys.camera(ROBOT, "right"))}
    common = set(lefts) & set(rights)
    assert len(common) > 30 and all(lefts[s] == rights[s] for s in common)


def test_the_server_accounts_for_its_cpu_by_activity(robot):
    """``info`` splits the physics and publishing threads' CPU by activity: each is charged,
    and together they are at most the whole process's (the renderer's and zenoh's threads,
    as /proc names them, are the rest)."""
    robot.seen.wait(keys.camera(ROBOT, "left"), n=10, timeout=60.0)
    account = robot.world("info")["cpu_s"]
    pid = robot.stack.procs["sim"].pid
    threads = thread_cpu_seconds(pid)
    whole = cpu_seconds(pid)
    for activity in ("physics", "rendering", "sensors", "publishing", "requests and clock"):
        assert account[f"physics thread: {activity}"] > 0.0, activity
    assert account["publishing thread: publishing"] > 0.0
    assert sum(account.values()) <= whole + 0.05  # /proc counts in clock ticks of 10 ms
    # By thread (what cost_bench splits by kind): zenoh's runtime has threads of its own, and
    # the live threads' CPU is at most the process's.
    assert any(name.startswith(("rx-", "tx-")) for name in threads), sorted(threads)
    assert sum(account.values()) <= sum(threads.values()) + 0.05 <= whole + 0.1


def test_right_marker_is_seen_by_both_eyes_at_the_start_pose(robot):
    t0 = robot.reset()
    model = nominal_model()
    left = robot.seen.wait(keys.camera(ROBOT, "left"), after=t0 + 0.05)[0]
    right = robot.seen.first(keys.camera(ROBOT, "right"), lambda m: m.seq == left.seq)
    images = {"left": left, "right": right}
    for part in PARTS:
        robot.states_until(part, left.t)
    states = robot.states_at(t0)
    nearest = min(states.values(), key=lambda parts: abs(parts["head"].t - left.t))
    q = pose_of(nearest)
    np.testing.assert_allclose(
        [q[j] for j in SEED_START_POSE_DEG],
        list(radians(SEED_START_POSE_DEG).values()),
        atol=1e-3,
    )
    marker = model.marker_position("right", q)
    for eye, image in images.items():
        camera = PinholeCamera.from_matrix(image.width, image.height, image.K)
        u, v = model.pixel(eye, camera, q, marker)
        assert 0 < u < image.width and 0 < v < image.height
        hsv = cv2.cvtColor(np.ascontiguousarray(image.array()), cv2.COLOR_RGB2HSV)
        yellow = cv2.inRange(hsv, np.array(MARKER_HSV[0]), np.array(MARKER_HSV[1])) > 0
        row, col = math.floor(v), math.floor(u)
        assert yellow[row - 3 : row + 4, col - 3 : col + 4].all(), eye


def test_velocity_command_moves_the_joint_at_the_commanded_speed_then_watchdog_stops(robot):
    t0 = robot.reset()
    stops = robot.part("right_arm", "info")["watchdog_stops"]
    speed = 6 * DEG
    send_for(robot.bus, "right_arm", command("test", ["elbow"], [speed]), seconds=1.5)
    info = robot.part("right_arm", "info")
    last = obeyed_times(info, t0)[-1]
    rows = joint(robot.states_until("right_arm", last + 0.5), "elbow")
    rows = rows[rows[:, 0] > t0]
    # Speed over the commanded stretch (servo start-up left out), by least squares in sim time.
    during = steady_rows(rows, info, t0)
    assert len(during) > 30
    slope = np.polyfit(during[:, 0], during[:, 1], 1)[0]
    assert slope == pytest.approx(speed, rel=0.10)
    # The watchdog: 100 ms after the last obeyed command the joint has stopped.
    after = rows[rows[:, 0] > last + 0.2]
    assert len(after) > 10
    assert np.ptp(after[:, 1]) < 0.02 * DEG
    info = robot.part("right_arm", "info")
    assert info["watchdog_stops"] > stops
    assert info["modes"][3] == "velocity"


def test_commands_beyond_the_limits_are_clamped(robot):
    t0 = robot.reset()
    send_for(robot.bus, "right_arm", command("test", ["shoulder_yaw"], [90 * DEG]), seconds=1.2)
    info = robot.part("right_arm", "info")
    last = obeyed_times(info, t0)[-1]
    robot.seen.wait(keys.state(ROBOT, "right_arm"), after=last)
    rows = joint(robot.seen.get(keys.state(ROBOT, "right_arm")), "shoulder_yaw")
    during = steady_rows(rows, info, t0)
    slope = np.polyfit(during[:, 0], during[:, 1], 1)[0]
    assert slope == pytest.approx(10 * DEG, rel=0.10)  # the velocity limit, not 90 deg/s
    assert info["clamped"] >= 1
    # A position beyond the elbow's upper limit (106°) stops at the limit.
    robot.bus.publish(
        keys.command(ROBOT, "right_arm", "test"),
        command("test", ["elbow"], [200 * DEG], mode="position", ref_speed=[60 * DEG]),
    )
    t1 = robot.part("right_arm", "info")["obeyed_log"][-1][0]
    rows = joint(robot.states_until("right_arm", t1 + 1.5), "elbow")  # 51° at 60 deg/s
    assert rows[-1, 1] == pytest.approx(106 * DEG, abs=0.1 * DEG)
    assert np.all(rows[:, 1] <= 106.5 * DEG)  # the servo overshoots a 60 deg/s stop by 0.3°
    assert t0 < t1


BAD_COMMANDS: list[bytes] = [
    b"\x00\xffnot msgpack at all",
    msgpack.packb([1, 2, 3]),
    msgpack.packb({"v": 1, "t": 0.0, "seq": 0}),  # fields missing
    *(
        msgpack.packb({**command("bad", ["elbow"], [0.1]).to_dict(), "v": 1, **change})
        for change in (
            {"names": "elbow"},  # not a list
            {"values": [0.1, 0.2]},  # lengths differ
            {"names": ["knee"]},  # not a joint of the part
            {"names": ["neck_pitch"]},  # another part's joint
            {"values": [float("nan")]},
            {"values": [float("inf")]},
            {"values": ["fast"]},
            {"mode": "torque"},
            {"names": [], "values": []},
            {"mode": "position", "ref_speed": [-1.0]},
            {"v": 7},
            {"t": "now"},
            {"source": "arm_ai"},  # another sender's name on the key of "bad"
        )
    ),
]


def test_a_burst_of_malformed_commands_leaves_the_server_alive_and_obedient(robot):
    robot.reset()
    key = keys.command(ROBOT, "right_arm", "bad")
    before = robot.part("right_arm", "info")["rejections"].get(key, 0)
    rounds = 20
    for _ in range(rounds):
        for payload in BAD_COMMANDS:
            robot.bus.publish(key, payload)
    with pytest.raises(RpcError, match="unknown operation"):
        robot.part("right_arm", "explode")
    with pytest.raises(RpcError, match="not msgpack"):
        robot.bus.call(keys.part_rpc(ROBOT, "right_arm"), b"\x93garbage", timeout=5.0)
    with pytest.raises(RpcError, match="position"):
        robot.world("set_object", position=[0.1, float("nan"), 0.0])
    with pytest.raises(RpcError, match="unknown joint"):
        robot.world("reset", pose={"right_arm/knee": 0.3})
    with pytest.raises(RpcError, match="arm"):
        robot.world("set_marker_offset", arm="tail", offset=[0.0, 0.0, 0.0])

    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        info = robot.part("right_arm", "info")
        if info["rejections"].get(key, 0) - before >= rounds * len(BAD_COMMANDS):
            break
        time.sleep(0.1)
    assert info["rejections"][key] - before == rounds * len(BAD_COMMANDS)
    assert info["rejections"][keys.part_rpc(ROBOT, "right_arm")] >= 2
    assert "bad" not in info["obeyed"] and "arm_ai" not in info["obeyed"]  # none reached it
    world = robot.world("info")
    assert world["rejections"][keys.world_rpc(ROBOT)] >= 3
    robot.alive()
    # Still obedient: a good command moves the joint.
    t0 = robot.part("right_arm", "info")["t"]
    send_for(robot.bus, "right_arm", command("good", ["elbow"], [10 * DEG]), seconds=0.6)
    rows = joint(robot.seen.wait(keys.state(ROBOT, "right_arm"), after=t0), "elbow")
    assert rows[-1, 1] - rows[0, 1] > 1 * DEG
    assert robot.part("right_arm", "info")["obeyed"]["good"] > 10
    assert "rejected message on icubSim/right_arm/command/bad" in robot.stack.log("sim")


def test_only_the_active_source_is_obeyed(robot):
    robot.reset()
    reply = robot.part("right_arm", "set_active_source", source="aic")
    assert reply["active_source"] == "aic"
    t0 = reply["t"]
    send_for(robot.bus, "right_arm", command("ik", ["elbow"], [10 * DEG]), seconds=0.5)
    rows = joint(robot.seen.wait(keys.state(ROBOT, "right_arm"), after=t0), "elbow")
    assert np.ptp(rows[:, 1]) < 0.01 * DEG
    send_for(robot.bus, "right_arm", command("aic", ["elbow"], [10 * DEG]), seconds=0.5)
    info = robot.part("right_arm", "info")
    assert info["ignored"]["ik"] > 10 and "ik" not in info["obeyed"]
    assert info["obeyed"]["aic"] > 10
    assert {s for t, s in info["obeyed_log"] if t > t0} == {"aic"}
    rows = joint(robot.seen.get(keys.state(ROBOT, "right_arm")), "elbow")
    rows = rows[rows[:, 0] > t0]
    assert rows[-1, 1] - rows[0, 1] > 1 * DEG
    with pytest.raises(RpcError, match="source"):
        robot.part("right_arm", "set_active_source")


def test_world_truth_is_the_kinematic_marker_at_the_published_joints(robot):
    model = nominal_model()
    t0 = robot.reset({"right_arm/shoulder_roll": 0.5, "head/neck_yaw": -0.3})
    # While the arm moves at 10 deg/s, truth and states of the same tick agree.
    send_for(robot.bus, "right_arm", command("test", ["shoulder_pitch", "elbow"], [0.1, 0.1]), 0.8)
    truths = {m.seq: m for m in robot.seen.wait(keys.world_truth(ROBOT), n=60, after=t0)}
    pairs = [(truths[seq], parts) for seq, parts in robot.states_at(t0).items() if seq in truths]
    assert len(pairs) > 40
    worst = 0.0
    for truth, parts in pairs:
        q = pose_of(parts)
        assert truth.t == parts["right_arm"].t
        for arm, seen in (("right", truth.hand_right), ("left", truth.hand_left)):
            worst = max(worst, float(np.linalg.norm(seen - model.marker_position(arm, q))))
    assert worst <= 1e-3


def test_world_rpc_moves_the_object_and_the_marker_and_touch_follows(robot):
    model = nominal_model()
    robot.reset()
    t_set = robot.world("set_object", position=[-0.25, 0.05, 0.12])["t"]
    truth = robot.seen.wait(keys.world_truth(ROBOT), after=t_set)[0]
    np.testing.assert_allclose(truth.object, [-0.25, 0.05, 0.12], atol=1e-9)
    # A moving object: linear between waypoints in sim time from the request.
    waypoints = [[-0.3, 0.0, 0.1], [-0.3, 0.2, 0.1], [-0.2, 0.2, 0.2]]
    start = robot.world("set_object", waypoints=waypoints, times=[0.0, 0.5, 1.0])["t"]
    truths = robot.seen.wait(keys.world_truth(ROBOT), n=120, after=start)
    for truth in truths:
        s = truth.t - start
        expected = [np.interp(s, [0.0, 0.5, 1.0], [w[k] for w in waypoints]) for k in range(3)]
        np.testing.assert_allclose(truth.object, expected, atol=1e-9)
    # The marker moved in the palm (the adaptation experiment).
    t_marker = robot.world("set_marker_offset", arm="right", offset=[0.0, -0.03, -0.02])["t"]
    truth = robot.seen.wait(keys.world_truth(ROBOT), after=t_marker)[0]
    parts = robot.states_at(t_marker)[truth.seq]
    moved = model.with_marker_offset("right", [0.0, -0.03, -0.02])
    np.testing.assert_allclose(
        truth.hand_right, moved.marker_position("right", pose_of(parts)), atol=1e-6
    )
    assert robot.world("info")["marker_offset"]["right"] == [0.0, -0.03, -0.02]
    # Touch: put the ball on the hand marker.
    robot.reset()
    hand = robot.world("get_truth")["hand_right"]
    t_touch = robot.world("set_object", position=hand)["t"]
    touches = robot.seen.wait(keys.skin(ROBOT, "right_hand"), n=10, after=t_touch + 0.05)
    assert all(m.contact and m.force > 0.0 for m in touches)
    assert not any(m.contact for m in robot.seen.get(keys.skin(ROBOT, "left_hand")))
    # Reset puts the pose, the object and the marker back.
    reply = robot.world("reset", pose={"right_arm/elbow": 1.0})
    assert reply["pose"]["right_arm/elbow"] == pytest.approx(1.0, abs=1e-6)
    info = robot.world("info")
    assert info["marker_offset"]["right"] == list(model.marker_offset["right"])
    assert info["object"] == pytest.approx([-0.30, 0.04, 0.10])


def test_home_moves_a_part_back_to_the_start_pose(robot):
    robot.reset({"right_arm/elbow": 1.3})
    t = robot.part("right_arm", "home")["t"]
    rows = joint(robot.states_until("right_arm", t + 2.5), "elbow")  # 19° at 10 deg/s
    assert rows[-1, 1] == pytest.approx(55.48 * DEG, abs=0.05 * DEG)
    assert robot.part("right_arm", "info")["modes"] == ["position"] * 7


def test_discrepancy_moves_the_true_marker_by_the_configured_amount(stack):
    robot = Robot(stack, "--discrepancy", "real-robot", "--seed", "3")
    info = robot.world("info")
    assert info["discrepancy"]["seed"] == 3
    assert info["discrepancy"]["joint_offset_deg"] == pytest.approx(1.5)
    nominal = nominal_model()
    true_body = replace(PRESETS["real-robot"], seed=3).apply(nominal)
    t0 = robot.reset()
    truths = {m.seq: m for m in robot.seen.wait(keys.world_truth(ROBOT), n=20, after=t0)}
    pairs = [(truths[s], p) for s, p in robot.states_at(t0).items() if s in truths]
    assert len(pairs) > 5
    for truth, parts in pairs:
        q = pose_of(parts)
        expected = true_body.marker_position("right", q)
        assert np.linalg.norm(truth.hand_right - expected) <= 1e-3
        configured = expected - nominal.marker_position("right", q)
        observed = np.asarray(truth.hand_right) - nominal.marker_position("right", q)
        np.testing.assert_allclose(observed, configured, atol=1e-3)
        assert np.linalg.norm(configured) > 0.005  # a body error that IK would feel


def test_encoder_noise_the_large_camera_and_another_robot_prefix(stack):
    robot = Robot(
        stack, "--encoder-noise-deg", "2", "--camera-size", "640x480", "--seed", "1", prefix="X"
    )
    t0 = robot.reset()  # the rpc answers on X/world/rpc
    image = robot.seen.wait(keys.camera("X", "left"), after=t0)[0]
    assert (image.width, image.height, len(image.data)) == (640, 480, 640 * 480 * 3)
    assert image.K[0] == pytest.approx(514.681, abs=1e-3) and image.K[2] == 320.0
    states = robot.seen.wait("X/right_arm/state", n=200, after=t0)
    elbow = joint(states, "elbow")[:, 1]
    assert np.degrees(np.std(elbow)) == pytest.approx(2.0, rel=0.2)
    assert np.degrees(np.mean(elbow)) == pytest.approx(55.48, abs=0.5)


class PublishingBus:
    """What the outbox needs of a bus: a ledger (lockstep) or none, and publish, recorded
    with the thread that published."""

    def __init__(self, ledger: Ledger | None) -> None:
        self.ledger = ledger
        self.published: list[tuple[str, str]] = []
        self.out = threading.Event()

    def publish(self, key: str, message: Message) -> None:
        self.published.append((key, threading.current_thread().name))
        self.out.set()


def a_state(t: float) -> JointState:
    return JointState(t=t, seq=0, names=["torso_yaw"], position=[0.0], velocity=[0.0])


def test_in_lockstep_the_outbox_publishes_at_once_in_the_callers_thread():
    bus = PublishingBus(Ledger("sim"))
    outbox = Outbox(bus)
    here = threading.current_thread().name
    outbox.put([("icubSim/torso/state", a_state(0.01)), ("icubSim/head/state", a_state(0.01))])
    outbox.put_tick("icubSim/clock/tick", a_state(0.01))
    assert bus.published == [
        ("icubSim/torso/state", here),
        ("icubSim/head/state", here),
        ("icubSim/clock/tick", here),
    ]
    assert "sim-outbox" not in {t.name for t in threading.enumerate()}
    outbox.close()


def test_in_realtime_the_outbox_publishes_from_its_own_thread():
    bus = PublishingBus(None)
    outbox = Outbox(bus)
    try:
        outbox.put([("icubSim/torso/state", a_state(0.01))])
        assert bus.out.wait(5.0)
        assert bus.published == [("icubSim/torso/state", "sim-outbox")]
    finally:
        outbox.close()
