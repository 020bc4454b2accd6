"""``aicub pub``, ``call``, ``param``, ``target`` and ``object`` against a running robot: a
router, ``aicub sim``, an active inference arm that reaches for targets and a recorder, each
its own process; the tools are run as a person runs them, ``aicub …`` in a subprocess."""

from __future__ import annotations

import json
import re
import threading

import numpy as np
import pytest

from components.records.reader import Recording
from deploy.harness import wait_until
from protocols import keys
from protocols.messages import Belief, ParameterChange, Target, WorldTruth
from protocols.rpc import encode_request
from tests.test_cli_options import aicub as aicub_offline
from tests.test_tools import aicub

pytestmark = pytest.mark.slow

ARM = "arm"
#: The arm's default variances (components/active_inference/defaults.toml, [arm]).
SIGMA_P, SIGMA_MU, SIGMA_P_DOT = 1.0, 0.1, 2.0


class Heard:
    """Every message of one key, in arrival order."""

    def __init__(self, bus, key: str, kind: type) -> None:
        self.messages: list = []
        self._lock = threading.Lock()
        bus.subscribe(key, kind, self._keep)

    def _keep(self, _key: str, message) -> None:
        with self._lock:
            self.messages.append(message)

    def all(self) -> list:
        with self._lock:
            return list(self.messages)


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    from deploy.harness import RouterStack

    logs = tmp_path_factory.mktemp("shell")
    stack = RouterStack(logs)
    stack.record = logs / "record.mcap"
    try:
        stack.start("sim", ["sim"])
        stack.wait_alive("sim")
        stack.start(ARM, ["arm", "--name", ARM, "--attractor", "target"])
        stack.start("recorder", ["record", "-o", str(stack.record)])
        stack.wait_alive(ARM)
        stack.wait_alive("recorder")
        yield stack
    finally:
        stack.close()


def one_line_error(out, *fragments: str) -> None:
    """The tool failed with one line naming the problem, no traceback."""
    assert out.returncode == 1, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def free_energy(belief: Belief, sigma_p: float) -> float:
    """F of the Belief's prediction errors with Σ_p = ``sigma_p`` (no vision here)."""

    def term(errors, variance):
        return 0.0 if errors is None else 0.5 * float(np.dot(errors, errors)) / variance

    return (
        term(belief.error_proprio, sigma_p)
        + term(belief.error_dynamics, SIGMA_MU)
        + term(belief.error_velocity, SIGMA_P_DOT)
    )


def test_pub_reaches_a_subscriber_decoded_and_the_arm_follows(robot):
    bus = robot.bus()
    targets = Heard(bus, keys.target(ARM), Target)
    beliefs = Heard(bus, keys.belief(ARM), Belief)
    point = [-0.3, 0.1, 0.1]
    fields = json.dumps({"space": "3d", "position": point})
    out = aicub(robot, "pub", keys.target(ARM), fields, "--rate", "10", "--count", "2")
    assert out.returncode == 0, out.stderr
    assert len(out.stdout.strip().splitlines()) == 2
    wait_until("both targets", lambda: len(targets.all()) == 2, 10.0)
    first, second = targets.all()
    assert (first.seq, second.seq) == (1, 2) and first.position == second.position == point
    assert 0 < first.t < second.t  # the robot's sim time when each was sent
    wait_until(
        "the arm to take the target as its attractor",
        lambda: any(b.attractor == point for b in beliefs.all()),
        10.0,
    )


def test_call_prints_the_robots_info_reply_as_json(robot):
    out = aicub(robot, "call", "icubSim/right_arm/rpc", '{"op": "info", "log": 3}')
    assert out.returncode == 0, out.stderr
    reply = json.loads(out.stdout)
    assert reply["ok"] is True and reply["part"] == "right_arm"
    assert reply["names"][:2] == ["shoulder_pitch", "shoulder_roll"]
    assert len(reply["obeyed_log"]) == 3 and ARM in reply["obeyed"]


def test_object_moves_the_object(robot):
    out = aicub(robot, "object", "-0.3", "0.05", "0.2")
    assert out.returncode == 0 and json.loads(out.stdout)["ok"] is True, out.stderr
    out = aicub(robot, "call", "icubSim/world/rpc", '{"op": "get_truth"}')
    assert json.loads(out.stdout)["object"] == pytest.approx([-0.3, 0.05, 0.2], abs=1e-9)


def test_param_set_takes_effect_at_the_next_tick_and_is_recorded(robot):
    bus = robot.bus()
    beliefs = Heard(bus, keys.belief(ARM), Belief)
    out = aicub(robot, "target", ARM, "-0.3", "0.15", "0.05")  # moving: μ off the encoders
    assert out.returncode == 0 and "Target t=" in out.stdout, out.stderr
    out = aicub(robot, "param", "list", ARM)
    assert out.returncode == 0, out.stderr
    assert re.search(r"^sigma_p\s+1\s+rad²\s+> 0\s", out.stdout, re.M), out.stdout
    assert re.search(r"^action_gain\.elbow\s+50\s", out.stdout, re.M), out.stdout

    out = aicub(robot, "param", "set", ARM, "sigma_p", "0.25")
    assert out.returncode == 0, out.stderr
    accepted = re.search(
        r"sigma_p 1 → 0\.25 accepted, at its next tick \(after t=([\d.]+)", out.stdout
    )
    applied = re.search(r"sigma_p = 0\.25 from the tick at t=([\d.]+) s", out.stdout)
    assert accepted and applied, out.stdout
    after, tick = float(accepted.group(1)), float(applied.group(1))

    # The first tick after the one the request arrived behind is the change's, and every
    # Belief before it has F of the old Σ_p, from it on of the new one.
    wait_until("beliefs past the change", lambda: beliefs.all()[-1].t > tick + 0.1, 10.0)
    heard = beliefs.all()
    printed = 0.0005  # the tool prints times to the ms; ticks are 20 ms apart
    first_after = min(b.t for b in heard if b.t > after + printed)
    assert first_after == pytest.approx(tick, abs=printed)
    assert any(b.t < tick - printed for b in heard)
    for b in heard:
        new = b.t >= tick - printed
        sigma_p, other = (0.25, SIGMA_P) if new else (SIGMA_P, 0.25)
        assert b.free_energy == pytest.approx(free_energy(b, sigma_p), rel=1e-9), b.t
        assert b.free_energy != pytest.approx(free_energy(b, other), rel=1e-6), b.t

    out = aicub(robot, "param", "get", ARM, "sigma_p")
    assert re.match(r"sigma_p\s+0\.25\s", out.stdout), out.stdout
    logged = f"parameter sigma_p: 1 → 0.25 from the tick at t={tick:.3f} s"
    wait_until("the arm to log the change", lambda: logged in robot.log(ARM), 10.0)

    # The change is in the record, stamped with its tick.
    robot.stop("recorder")
    changes = [
        m.message
        for m in Recording(robot.record).messages([keys.param_changes(ARM)])
        if isinstance(m.message, ParameterChange)
    ]
    assert [(c.name, c.previous, c.value) for c in changes] == [("sigma_p", SIGMA_P, 0.25)]
    assert changes[0].t == first_after  # the very tick, to the bit


def test_bad_input_is_one_line_exits_1_and_changes_nothing(robot):
    bus = robot.bus()
    targets = Heard(bus, keys.target(ARM), Target)
    changes = Heard(bus, keys.param_changes(ARM), ParameterChange)
    truths = Heard(bus, keys.world_truth("icubSim"), WorldTruth)
    wait_until("a world truth", lambda: bool(truths.all()), 10.0)
    object_before = truths.all()[-1].object

    out = aicub(robot, "pub", keys.target(ARM), '{"space": "3d", "position": [0.1, 0.2]}')
    one_line_error(out, "not a valid Target", "position: 3d target needs 3 values")
    out = aicub(robot, "pub", keys.target(ARM), '{"space": "3d", "position": [0, 0, 0], "x": 1}')
    one_line_error(out, "Target has no field(s) 'x'")
    out = aicub(robot, "pub", keys.target(ARM), "{not json")
    one_line_error(out, "JSON: not JSON")
    out = aicub(robot, "pub", "no/type/here", "{}")
    one_line_error(out, "no/type/here: no message type is declared for this key")
    elbow = '{"source": "me", "mode": "velocity", "names": ["elbw"], "values": [0.1]}'
    out = aicub(robot, "pub", keys.command("icubSim", "right_arm", "me"), elbow)
    one_line_error(out, "names: unknown joints of right_arm: ['elbw']")
    posing = elbow.replace("elbw", "elbow")
    out = aicub(robot, "pub", keys.command("icubSim", "right_arm", "someone"), posing)
    one_line_error(out, "source: 'me' on the command key of 'someone'")
    # A target the controller would refuse, or that nobody would hear.
    out = aicub(robot, "target", ARM, "-0.3", "0.1")
    one_line_error(out, f"{ARM} reaches in 3d: give X Y Z (m), not a 2d target")
    out = aicub(robot, "target", "rihgt_arm", "-0.3", "0.1", "0.1")
    one_line_error(out, "no component 'rihgt_arm' is running (running: ")

    out = aicub(robot, "call", "nobody/serves/this", '{"op": "info"}')
    one_line_error(out, "nobody/serves/this: nobody serves this key")
    out = aicub(robot, "call", "icubSim/world/rpc", '{"op": "set_object", "position": [1, 2]}')
    one_line_error(out, "set_object.position: expected 3 items")
    out = aicub(robot, "call", "icubSim/world/rpc", '{"op": "teleport"}')
    one_line_error(out, "unknown operation 'teleport'")

    out = aicub(robot, "param", "set", ARM, "sigma_q", "1")
    one_line_error(out, "arm has no parameter 'sigma_q'", "sigma_p")
    out = aicub(robot, "param", "set", ARM, "sigma_mu", "-0.5")
    one_line_error(out, "sigma_mu must be > 0", "got -0.5")
    out = aicub(robot, "param", "set", ARM, "sigma_mu", "nan")
    one_line_error(out, "is not a finite number")
    out = aicub(robot, "param", "list", "nobody")
    one_line_error(out, "no controller 'nobody' answers on controllers/nobody/params")

    out = aicub(robot, "param", "get", ARM, "sigma_mu")
    assert re.match(r"sigma_mu\s+0\.1\s", out.stdout), out.stdout
    assert targets.all() == [] and changes.all() == []
    assert truths.all()[-1].object == object_before


def test_in_lockstep_a_change_at_a_sim_time_takes_effect_at_that_tick(stack, tmp_path):
    """Sent while the clock stands still, with ``--at``: the tick is the one named, whenever
    the request arrived, and the lockstep record has it there."""
    from protocols.lockstep import ClockError, clock_call

    record = tmp_path / "lockstep.mcap"
    stack.start("sim", ["sim", "--clock", "lockstep", "--rtf", "max", "--paused"])
    stack.start(ARM, ["arm", "--name", ARM, "--attractor", "target", "--clock", "lockstep"])
    stack.start("recorder", ["record", "--clock", "lockstep", "-o", str(record)])
    bus = stack.bus()

    def joined() -> bool:
        try:
            status = clock_call(bus, "status", timeout=1.0)
        except ClockError:
            return False
        return {ARM, "recorder"} <= {m["name"] for m in status["members"]}

    wait_until("the arm to join the clock", joined, 60.0)
    beliefs = Heard(bus, keys.belief(ARM), Belief)
    changes = Heard(bus, keys.param_changes(ARM), ParameterChange)
    out = aicub(stack, "target", ARM, "-0.3", "0.15", "0.05")
    assert out.returncode == 0, out.stderr
    out = aicub(stack, "param", "set", ARM, "sigma_p", "0.25", "--at", "0.5")
    assert out.returncode == 0, out.stderr
    assert "accepted, at its first tick at or after t=0.5 s" in out.stdout, out.stdout
    out = aicub(stack, "clock", "step", "--seconds", "1")
    assert out.returncode == 0, out.stderr

    def settled() -> bool:
        """The second stepped, the arm done with it, we and the recorder have all it sent."""
        status = clock_call(bus, "status")
        done_t = {m["name"]: m["done_t"] for m in status["members"]}.get(ARM)
        heard = beliefs.all()
        if status["steps_left"] or done_t is None or not heard or heard[-1].t < done_t - 1e-9:
            return False
        counts = bus.call("recorder/recorder/status", encode_request("status"))["counts"]
        return counts.get(keys.belief(ARM)) == len(heard) and bool(changes.all())

    wait_until("the stepped second to be done and recorded", settled, 60.0)
    (change,) = changes.all()
    assert change.t == pytest.approx(0.5, abs=1e-9)
    for b in beliefs.all():
        sigma_p = 0.25 if b.t >= change.t else SIGMA_P
        assert b.free_energy == pytest.approx(free_energy(b, sigma_p), rel=1e-9), b.t
    assert any(abs(b.t - (change.t - 0.02)) < 1e-9 for b in beliefs.all())
    stack.stop("recorder")
    recorded = [m.message for m in Recording(record).messages([keys.param_changes(ARM)])]
    assert recorded == [change]
    # A re-run on the record makes the change again at its tick: the same bytes.
    out = aicub_offline(
        "rerun", str(record), ARM, "--", "arm", "--name", ARM, "--attractor", "target"
    )
    assert out.returncode == 0 and "bit-identical: yes" in out.stdout, out.stdout + out.stderr


def test_target_of_a_part_goes_to_every_controller_the_deployment_has_for_it(tmp_path):
    from deploy.harness import ComponentSpec, start_deployment

    arm = ["torso", "right_arm"]
    components = [
        ComponentSpec("sim", "sim"),
        ComponentSpec("right_arm_ai", "arm", ["--attractor", "target"], controls=arm),
        ComponentSpec("right_arm_ik", "arm", ["--controller", "ik"], controls=arm, autostart=False),
    ]
    with start_deployment(tmp_path, "shell", components) as deployed:
        deployed.wait_up()
        beliefs = Heard(deployed.bus(), keys.belief("right_arm_ai"), Belief)
        out = deployed.cli("target", "right_arm", "-0.3", "0.1", "0.1", "--duration", "4")
        assert out.returncode == 0, out.stderr
        assert [line.split(":")[0] for line in out.stdout.splitlines()] == [
            keys.target("right_arm_ai"),
            keys.target("right_arm_ik"),
        ]
        wait_until(
            "the running controller to take the target",
            lambda: any(b.attractor == [-0.3, 0.1, 0.1] for b in beliefs.all()),
            10.0,
        )
