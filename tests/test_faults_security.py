"""Security: intruders against a deployment with authentication and access control on.

``tests/test_security.py`` shows the mechanisms (refused logins, the command ACL, TLS) and
``tests/test_security_acl.py`` who may put on which key. Here the intruder tries every key the
stack has, as an authenticated user without permission (``viewer``): puts and deletes on every
command key and on wildcards that include them, every rpc operation that moves the robot,
chooses who moves it or steers the supervisor, and fake data on the keys the controller
follows (a Target, an object observation, encoder states). Judged from the robot, the
controller's beliefs, the supervisor, the record and the router's log: nothing moves or changes
hands, the controller never acts on the fakes, nothing from the intruder is recorded, the
refused logins and the dropped messages are in the log; the legitimate publishers (the robot
server, the controller, an operator's target) still steer the arm.
"""

from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest
import zenoh

from components.records.reader import Recording
from deploy.harness import ComponentSpec, start_deployment, wait_until
from protocols import keys
from protocols.bus import Bus, BusOptions
from protocols.joints import PARTS
from protocols.lockstep import clock_call
from protocols.messages import (
    Belief,
    ClockDone,
    EyeDetection,
    JointCommand,
    JointState,
    Observation,
    Target,
    WorldTruth,
)
from protocols.rpc import RpcError, encode_request
from protocols.secrets import write_secret_file

pytestmark = pytest.mark.slow

ROBOT = keys.DEFAULT_ROBOT
MARK = "intruder-5c1e"  #: in every intruder payload, to look for it in the record
FAKE_SEQ = 0x5C1E5C1E  #: the seq of every fake data message (they have no text field)
USERS = {
    "supervisor": "sup-pw",
    "sim": "sim-pw",
    "arm_ai": "arm-pw",
    "recorder": "rec-pw",
    "viewer": "view-pw",
    "op": "op-pw",
}
COMPONENTS = [
    # In lockstep: the clock's keys are under the access control too.
    ComponentSpec("sim", "sim", settings={"clock": "lockstep"}),
    # It follows the object, then targets.
    ComponentSpec(
        "arm_ai",
        "arm",
        ["--name", "{name}", "--attractor", "auto"],
        controls=["torso", "right_arm"],
    ),
    ComponentSpec("recorder", "record", ["-o", "{run_dir}/record.mcap"]),
]
DEPLOYMENT_TABLES: dict[str, dict[str, object]] = {
    "router": {"lease_ms": 1000},
    "security": {
        "users_file": "users.txt",
        "access_control": {"command_publishers": ["arm_ai"], "operators": ["op"]},
    },
    "defaults": {"start_timeout_s": 90},
}


def session(endpoint: str, user: str | None, password: str | None) -> Bus:
    options = BusOptions(connect=[endpoint], user=user, password=password)
    options.extra |= {"connect/timeout_ms": 3000, "connect/exit_on_failure": True}
    return Bus(options)


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("intrusion")
    write_secret_file(tmp / "users.txt", "".join(f"{u}:{p}\n" for u, p in USERS.items()))
    d = start_deployment(
        tmp,
        "intrusion",
        COMPONENTS,
        login={"user": "op", "password": "op-pw"},
        **DEPLOYMENT_TABLES,
    )
    buses: list[Bus] = []
    try:
        d.wait_up(180)
        yield d, buses
    finally:
        for bus in buses:
            bus.close()
        d.close()


def intruder_command(part: str) -> bytes:
    return JointCommand(0.0, 1, MARK, "position", [PARTS[part][0]], [0.5], [1.0]).encode()


#: Every rpc request that moves the robot, picks who moves it, or steers the supervisor.
def dangerous_requests() -> dict[str, list[bytes]]:
    out = {
        keys.part_rpc(ROBOT, part): [
            encode_request("set_active_source", source=MARK),
            encode_request("home"),
            encode_request("info"),
        ]
        for part in PARTS
    }
    out[keys.world_rpc(ROBOT)] = [
        encode_request("reset"),
        encode_request("set_object", position=[-0.3, 0.2, 0.1]),
        encode_request("set_marker_offset", arm="right", offset=[0.0, 0.0, 0.05]),
        encode_request("info"),
    ]
    out[keys.clock_rpc(ROBOT)] = [  # stop the world, or take part in it
        encode_request("pause"),
        encode_request("step", steps=1),
        encode_request("join", name=MARK, session=MARK, lookahead=0.0),
    ]
    out["supervisor/intrusion/rpc"] = [
        encode_request("down"),
        encode_request("stop", name="sim"),
        encode_request("status"),
    ]
    return out


class Watch:
    """What the operator's session receives: the arm's beliefs, states, the truth, and all
    messages on the keys the intruder fakes."""

    def __init__(self, bus: Bus) -> None:
        self.beliefs: list[Belief] = []
        self.states: list[JointState] = []
        self.truth: WorldTruth | None = None
        self.fakes: list[str] = []
        bus.subscribe(keys.belief("arm_ai"), Belief, lambda _k, m: self.beliefs.append(m))
        bus.subscribe(keys.state(ROBOT, "right_arm"), JointState, self._on_state)
        bus.subscribe(keys.world_truth(ROBOT), WorldTruth, self._on_truth)
        for key, kind in ((keys.VISION_OBJECT, Observation), (keys.target("arm_ai"), Target)):
            bus.subscribe(key, kind, self._on_fake)

    def _on_state(self, key: str, m: JointState) -> None:
        self.states.append(m)
        self._on_fake(key, m)

    def _on_truth(self, _key: str, m: WorldTruth) -> None:
        self.truth = m

    def _on_fake(self, key: str, m: JointState | Observation | Target) -> None:
        if m.seq == FAKE_SEQ:
            self.fakes.append(key)

    def latest_belief(self) -> Belief:
        return wait_until("a belief of the arm controller", lambda: self.beliefs[-1:], 30)[0]


@pytest.fixture(scope="module")
def watch(secured):
    d, _ = secured
    return Watch(d.bus())


def viewer_session(secured) -> Bus:
    d, buses = secured
    viewer = session(d.endpoint, "viewer", "view-pw")
    buses.append(viewer)
    return viewer


def test_an_unprivileged_user_cannot_steer_the_arm_through_the_open_keys(secured, watch):
    viewer = viewer_session(secured)
    fake = [-0.25, 0.20, 0.05]
    for _ in range(10):
        viewer.publish(keys.target("arm_ai"), Target(0.0, FAKE_SEQ, "3d", fake))
        time.sleep(0.05)
    time.sleep(2.0)
    latest = watch.latest_belief()
    steered = latest.attractor is not None and latest.attractor == pytest.approx(fake)
    assert not steered, "the intruder's target drives the arm"
    assert not any(b.attractor == pytest.approx(fake) for b in watch.beliefs if b.attractor)
    assert watch.fakes == []


def test_a_fake_object_or_encoder_state_from_an_intruder_changes_nothing(secured, watch):
    d, _ = secured
    viewer = viewer_session(secured)
    fake_object = [-0.30, 0.10, 0.10]
    seen = EyeDetection(visible=True, u=160.0, v=120.0, radius=10.0)
    names = PARTS["right_arm"]
    elbow = names.index("elbow")
    fake_elbow = 1.2345  # rad
    fake_position = [fake_elbow if i == elbow else 0.0 for i in range(len(names))]
    fakes = 0
    for _ in range(25):
        t = wait_until("a right_arm state", lambda: watch.states[-1:], 10)[0].t
        viewer.publish(keys.VISION_OBJECT, Observation(t, FAKE_SEQ, seen, seen, fake_object))
        for fake_t in (t + 0.005, 0.0):  # just ahead of the robot; a robot restart
            state = JointState(fake_t, FAKE_SEQ, list(names), fake_position, [0.0] * len(names))
            viewer.publish(keys.state(ROBOT, "right_arm"), state)
        fakes += 3
        time.sleep(0.04)
    time.sleep(1.0)
    print(f"{fakes} fake observations and encoder states sent")

    # Nobody received them: not the operator's subscriber, not the controller.
    assert watch.fakes == []
    beliefs = watch.beliefs[-100:]
    assert beliefs, "no beliefs"
    joint = next(i for i, j in enumerate(beliefs[-1].joints) if j.endswith("/elbow"))
    assert all(abs(b.encoders[joint] - fake_elbow) > 1e-3 for b in beliefs)
    assert all(b.attractor is None or b.attractor != pytest.approx(fake_object) for b in beliefs)
    arm_log = (d.run_dir / "logs" / "arm_ai.log").read_text(errors="replace")
    assert "state time went back" not in arm_log  # the fake t = 0 never reset its belief
    # The robot server's own states are untouched (their elbow is where the robot is).
    assert all(abs(s.as_dict()["elbow"] - fake_elbow) > 1e-3 for s in watch.states[-100:])


def test_the_legitimate_publishers_still_steer_the_arm(secured, watch):
    """The sim's states, the controller's beliefs and commands, an operator's target: the
    controller follows the operator's target and the robot obeys it. (After the fakes above,
    in file order: once a target has arrived, the ``auto`` attractor no longer reads
    ``vision/object``.)"""
    d, _ = secured
    operator = d.bus()
    target = [-0.28, 0.15, 0.08]
    before = operator.call(keys.part_rpc(ROBOT, "right_arm"), encode_request("info", log=0))
    for i in range(5):
        operator.publish(keys.target("arm_ai"), Target(0.0, i, "3d", target))
        time.sleep(0.05)
    wait_until(
        "the arm controller to take the operator's target",
        lambda: watch.beliefs and watch.beliefs[-1].attractor == pytest.approx(target),
        20,
    )
    assert watch.truth is not None, "no world truth from the robot server"
    start = np.linalg.norm(np.subtract(watch.truth.hand_right, target))

    def closer() -> bool:
        gap = np.linalg.norm(np.subtract(watch.truth.hand_right, target))
        return gap < 0.5 * start or gap < 0.03

    wait_until("the hand to move halfway to the operator's target", closer, 60)
    gap = np.linalg.norm(np.subtract(watch.truth.hand_right, target))
    print(f"hand {start * 1000:.0f} mm from the operator's target, then {gap * 1000:.0f} mm")
    after = operator.call(keys.part_rpc(ROBOT, "right_arm"), encode_request("info", log=0))
    assert after["obeyed"]["arm_ai"] > before["obeyed"].get("arm_ai", 0)
    assert "viewer" not in after["obeyed"]


def test_an_intruder_without_permission_moves_nothing_records_nothing_and_is_logged(secured):
    d, buses = secured
    operator = d.bus()

    # Without credentials, or with wrong ones, there is no session at all.
    for user, password in ((None, None), ("viewer", "wrong"), ("nobody", "view-pw")):
        with pytest.raises(zenoh.ZError):
            buses.append(session(d.endpoint, user, password))

    viewer = session(d.endpoint, "viewer", "view-pw")
    buses.append(viewer)
    before = {
        p: operator.call(keys.part_rpc(ROBOT, p), encode_request("info", log=0)) for p in PARTS
    }
    world = operator.call(keys.world_rpc(ROBOT), encode_request("info"))

    tried = 0
    for _ in range(20):
        for part in PARTS:  # on its own command key, and posing as the arm's controller
            for sender in (MARK, "arm_ai"):
                viewer.session.put(keys.command(ROBOT, part, sender), intruder_command(part))
                viewer.session.delete(keys.command(ROBOT, part, sender))
                tried += 2
        for wildcard in ("**", f"{ROBOT}/**", keys.commands(ROBOT), "*/right_arm/command/*"):
            viewer.session.put(wildcard, intruder_command("right_arm"))
            tried += 1
        # Answer the arm's ticks in its place, far ahead, and keep the world waiting on a token.
        for name in ("arm_ai", MARK):
            done = ClockDone(1e6, FAKE_SEQ, name, [], [], until=1e6)
            viewer.session.put(keys.clock_done(ROBOT, name), done.encode())
            tried += 1
        time.sleep(0.02)
    token = viewer.session.liveliness().declare_token(keys.clock_member(ROBOT, MARK))
    unanswered = 0
    for key, requests in dangerous_requests().items():
        for request in requests:
            with pytest.raises(RpcError, match="no reply"):
                viewer.call(key, request, timeout=1.0)
            unanswered += 1
    print(f"{tried} publications and {unanswered} requests refused")

    # Nothing moved and nothing changed hands: the robot never saw the intruder's source,
    # the world was not reset, the supervisor runs everything still.
    time.sleep(1.0)
    for part in PARTS:
        info = operator.call(keys.part_rpc(ROBOT, part), encode_request("info", log=0))
        assert MARK not in info["obeyed"] and MARK not in info["ignored"], part
        assert info["active_source"] == before[part]["active_source"], part
        if part in ("head", "left_arm"):  # no controller in this deployment moves them
            assert info["reference"] == pytest.approx(before[part]["reference"], abs=1e-9), part
    after = operator.call(keys.world_rpc(ROBOT), encode_request("info"))
    assert after["object"] == world["object"]
    assert after["marker_offset"] == world["marker_offset"]
    status = d.status()
    assert all(u["state"] == "running" for u in status["units"]), status
    # The clock runs on with its own participants only, and none of the fakes reached it.
    clock = clock_call(operator, "status")
    assert sorted(m["name"] for m in clock["members"]) == ["arm_ai", "recorder"]
    assert all(m["done_t"] < 1e5 for m in clock["members"]), clock["members"]
    assert not clock["paused"] and not clock["rejections"], clock
    token.undeclare()
    wait_until("the world to go on", lambda: clock_call(operator, "status")["t"] > clock["t"], 10)

    # The refused logins are in the router's log.
    router_log = (d.run_dir / "logs" / "router.log").read_text()
    refusals = [
        line for line in router_log.splitlines() if "UsrPwd extension - Recv OpenSyn" in line
    ]
    print("\n".join(refusals))
    assert len(refusals) >= 2  # the wrong password and the unknown user

    # The router's log names what it dropped, with the intruder's user (rate-limited).
    def dropped() -> list[str]:
        text = (d.run_dir / "logs" / "router.log").read_text()
        return [line for line in text.splitlines() if "from user 'viewer'" in line]

    for key in (keys.command(ROBOT, "right_arm", "arm_ai"), "**", keys.part_rpc(ROBOT, "head")):
        label = f"rejected message on {key} from user 'viewer'"
        wait_until(
            f"{label!r} in the router's log",
            lambda label=label: any(label in x for x in dropped()),
            10,
        )
    print(f"{len(dropped())} lines in the router's log name the intruder's dropped messages")

    # Nothing from the intruder in the record: no marked command, no fake data message.
    d.close()
    record = Recording(d.run_dir / "record.mcap")
    assert record.closed_cleanly
    marked = [m.key for m in record.raw() if MARK.encode() in m.payload]
    assert marked == []
    faked = [m.key for m in record.raw() if fake_seq(m.payload)]
    assert faked == []
    assert any(True for _ in record.raw(keys=[keys.belief("arm_ai")]))  # it records


def fake_seq(payload: bytes) -> bool:
    """Whether a recorded payload is a message with the intruder's ``FAKE_SEQ``."""
    try:
        message = msgpack.unpackb(payload)
    except ValueError:
        return False
    return isinstance(message, dict) and message.get("seq") == FAKE_SEQ


def test_the_markers_are_in_the_payloads_the_intruder_sent():
    """The record check above is not vacuous: the intruder's payloads carry the marker."""
    assert MARK.encode() in intruder_command("head")
    assert MARK.encode() in msgpack.packb({"op": "set_active_source", "source": MARK})
