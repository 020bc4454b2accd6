"""Security: intruders against a deployment with authentication and access control on.

``tests/test_security.py`` shows the mechanisms (refused logins, the command ACL, TLS). Here
the intruder tries every key the stack has, as an authenticated user without permission
(``viewer``): puts and deletes on every command key and on wildcards that include them,
every rpc operation that moves the robot, chooses who moves it or steers the supervisor.
Judged from the robot, the supervisor, the record and the router's log: nothing moves or
changes hands, nothing from the intruder is recorded, the refused logins are in the log.
The open keys (states, vision, targets: readable and writable by every user, documented in
docs/DEPLOYMENT.md) are the known hole, shown by a strict xfail.
"""

from __future__ import annotations

import time

import msgpack
import pytest
import zenoh

from components.records.reader import Recording
from protocols import keys
from protocols.bus import Bus, BusOptions
from protocols.joints import PARTS
from protocols.messages import Belief, JointCommand, Target
from protocols.rpc import RpcError, encode_request
from tests.deployed import Deployed
from tests.faults import wait_until

pytestmark = pytest.mark.slow

ROBOT = keys.DEFAULT_ROBOT
MARK = "intruder-5c1e"  #: in every intruder payload, to look for it in the record
USERS = {
    "supervisor": "sup-pw",
    "sim": "sim-pw",
    "arm_ai": "arm-pw",
    "recorder": "rec-pw",
    "viewer": "view-pw",
    "op": "op-pw",
}
DEPLOYMENT = """
name = "intrusion"
[router]
lease_ms = 1000
[security]
users_file = "users.txt"
access_control = { command_publishers = ["arm_ai"], operators = ["op"] }
[defaults]
start_timeout_s = 90
[[component]]
name = "sim"
command = "sim"
[[component]]
name = "arm_ai"
command = "arm"
args = ["--name", "{name}", "--attractor", "target"]
controls = ["torso", "right_arm"]
[[component]]
name = "recorder"
command = "record"
args = ["-o", "{run_dir}/record.mcap"]
"""


def session(endpoint: str, user: str | None, password: str | None) -> Bus:
    options = BusOptions(connect=[endpoint], user=user, password=password)
    options.extra |= {"connect/timeout_ms": 3000, "connect/exit_on_failure": True}
    return Bus(options)


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("intrusion")
    (tmp / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    d = Deployed(tmp, DEPLOYMENT, "intrusion", login={"user": "op", "password": "op-pw"})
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
    out["supervisor/intrusion/rpc"] = [
        encode_request("down"),
        encode_request("stop", name="sim"),
        encode_request("status"),
    ]
    return out


@pytest.mark.xfail(
    strict=True,
    reason="every authenticated user may publish on the open keys (controllers/**, vision/**,"
    " the robot's states): a fake Target, object observation or encoder state steers a"
    " controller, which then moves the robot. Fix: per-key publisher users in"
    " deploy/security.py (the sim's user alone on its data keys, vision on vision/**, each"
    " controller and the experiment runner on its own controllers/<name>/*).",
)
def test_an_unprivileged_user_cannot_steer_the_arm_through_the_open_keys(secured):
    d, buses = secured
    beliefs: list[Belief] = []
    d.bus().subscribe(keys.belief("arm_ai"), Belief, lambda _k, m: beliefs.append(m))
    viewer = session(d.endpoint, "viewer", "view-pw")
    buses.append(viewer)
    fake = [-0.25, 0.20, 0.05]
    for i in range(10):
        viewer.publish(keys.target("arm_ai"), Target(0.0, i, "3d", fake))
        time.sleep(0.05)
    time.sleep(2.0)
    latest = wait_until("a belief of the arm controller", lambda: beliefs and beliefs[-1], 10)
    steered = latest.attractor is not None and latest.attractor == pytest.approx(fake)
    assert not steered, "the intruder's target drives the arm"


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
        for part in PARTS:
            viewer.session.put(keys.command(ROBOT, part), intruder_command(part))
            viewer.session.delete(keys.command(ROBOT, part))
            tried += 2
        for wildcard in ("**", f"{ROBOT}/**", f"{ROBOT}/*/command", "*/right_arm/command"):
            viewer.session.put(wildcard, intruder_command("right_arm"))
            tried += 1
        time.sleep(0.02)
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

    # The refused logins are in the router's log.
    router_log = (d.run_dir / "logs" / "router.log").read_text()
    refusals = [
        line for line in router_log.splitlines() if "UsrPwd extension - Recv OpenSyn" in line
    ]
    print("\n".join(refusals))
    assert len(refusals) >= 2  # the wrong password and the unknown user

    # Nothing from the intruder in the record.
    d.close()
    record = Recording(d.run_dir / "record.mcap")
    assert record.closed_cleanly
    marked = [m.key for m in record.raw() if MARK.encode() in m.payload]
    assert marked == []


def test_the_markers_are_in_the_payloads_the_intruder_sent():
    """The record check above is not vacuous: the intruder's payloads carry the marker."""
    assert MARK.encode() in intruder_command("head")
    assert MARK.encode() in msgpack.packb({"op": "set_active_source", "source": MARK})
