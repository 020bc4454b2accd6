"""The example controllers on the full stack: router, aicub sim, vision and ``aicub control``,
each its own process, in lockstep (fast, and the same run every time). Judged by the
simulator's truth (the hand marker's centre) and by what the eyes see (the object's pixel)."""

from __future__ import annotations

import numpy as np
import pytest

from components.control.controller import Command, Inputs
from deploy.harness import RouterStack
from protocols import keys
from protocols.lockstep import clock_call
from protocols.messages import JointState, Observation, Target, WorldTruth
from protocols.rpc import encode_request
from tests.test_arm_live import CENTRE, OBJECT, POINT, Watch
from tests.test_lockstep_live import drive, rerun, wait_members

pytestmark = pytest.mark.slow


def start(stack: RouterStack, *components: tuple[str, list[str]]) -> tuple[object, Watch]:
    """The paused lockstep robot (the object where test_arm_live puts it), vision and
    ``components``, a watch on the truth and vision."""
    sim = ["sim", "--clock", "lockstep", "--rtf", "max", "--paused"]
    stack.start("sim", [*sim, "--object", *(str(x) for x in OBJECT)])
    stack.start("vision", ["vision", "--clock", "lockstep"])
    for name, args in components:
        stack.start(name, [*args, "--name", name, "--clock", "lockstep"])
    bus = stack.bus()
    watch = Watch()
    watch.listen(bus, keys.world_truth("icubSim"), WorldTruth)
    watch.listen(bus, keys.VISION_OBJECT, Observation)
    wait_members(stack, bus, {"vision", *(name for name, _ in components)}, timeout=120.0)
    return bus, watch


def test_the_resolved_rate_example_reaches_a_target_by_the_simulators_truth(stack, tmp_path):
    record = tmp_path / "record.mcap"
    _, watch = start(
        stack,
        ("reach", ["control", "examples.reach:ResolvedRateReach"]),
        ("head", ["head", "--track", "hand"]),  # keeps the hand in view
        ("recorder", ["record", "-o", str(record)]),
    )
    bus = stack.bus()
    hold, _ = drive(bus, 0.5)
    # Published while the world is held: the reach sees it from the next tick on.
    bus.publish(keys.target("reach"), Target(t=hold.t, seq=1, space="3d", position=list(POINT)))
    hold.advance_to(6.5)
    clock_call(bus, "pause")
    hold.release()

    truths = watch.get(keys.world_truth("icubSim"))
    error = [(m.t, float(np.linalg.norm(np.array(m.hand_right) - POINT))) for m in truths]
    start_error = next(e for t, e in error if t >= 0.5)
    reached = next(t for t, e in error if e < 0.01)
    final = [e for t, e in error if t >= 5.5]
    assert start_error > 0.05 and max(final) < 0.005
    print(
        f"\nreach: {100 * start_error:.1f} cm off at the target's arrival, within 1 cm after "
        f"{reached - 0.5:.2f} s, {1000 * max(final):.1f} mm off (truth) from 5.5 s"
    )
    # Recorded as the built-ins are: run again on its record, it publishes the same bytes.
    stack.stop("recorder")
    done = rerun(record, "reach", "--", "control", "examples.reach:ResolvedRateReach")
    assert done.returncode == 0 and "bit-identical: yes" in done.stdout, done.stdout + done.stderr


def test_the_gaze_example_brings_the_object_to_the_image_centre_and_keeps_it_there(stack):
    _, watch = start(stack, ("gaze", ["control", "examples.gaze:CentreObject"]))
    bus = stack.bus()
    hold, _ = drive(bus, 3.0)
    clock_call(bus, "pause")
    hold.release()

    offsets = [
        (o.t, float(np.hypot(o.left.u - CENTRE[0], o.left.v - CENTRE[1])))
        for o in watch.get(keys.VISION_OBJECT)
        if o.left.visible
    ]
    assert offsets[0][1] > 50.0
    centred = next(t for t, d in offsets if d < 5.0)
    after = [d for t, d in offsets if t >= 2.0]
    assert len(after) > 20 and max(after) < 3.0
    print(
        f"\ngaze: the object {offsets[0][1]:.0f} px off the centre at first, within 5 px "
        f"after {centred:.2f} s, at most {max(after):.1f} px off from 2 s"
    )


class FailsAfterOneSecond:
    """Bends the elbow for one second of sim time, then raises at every update."""

    parts = ("right_arm",)
    period = 0.02

    def reset(self, t: float, encoders: dict[str, float]) -> None:
        self.start = t

    def update(self, inputs: Inputs) -> Command:
        if inputs.t - self.start > 1.0:
            raise RuntimeError("a bug in a user's controller")
        return Command("velocity", ("right_arm/elbow",), np.array([0.2]))


def test_a_controller_that_keeps_raising_is_logged_the_watchdog_stops_the_arm_it_goes_on(stack):
    _, watch = start(stack, ("buggy", ["control", "tests.test_control_live:FailsAfterOneSecond"]))
    bus = stack.bus()
    watch.listen(bus, keys.state("icubSim", "right_arm"), JointState)
    hold, _ = drive(bus, 2.5)
    states = watch.get(keys.state("icubSim", "right_arm"))
    elbow = states[0].names.index("elbow")
    moving = [s.velocity[elbow] for s in states if 0.5 <= s.t <= 1.0]
    stopped = [s.velocity[elbow] for s in states if s.t >= 1.3]
    assert min(moving) > 0.15 and max(abs(v) for v in stopped) < 1e-3
    info = bus.call(keys.part_rpc("icubSim", "right_arm"), encode_request("info"), timeout=5.0)
    assert info["watchdog_stops"] >= 1
    # Still a member of the clock and alive: the world went on past its failures.
    hold.advance_to(3.0)
    clock_call(bus, "pause")
    hold.release()
    stack.check_alive("buggy")
    assert "buggy" in bus.alive_components(timeout=1.0)
    log = stack.log("buggy")
    assert "controller update failed, nothing sent" in log
    assert "RuntimeError: a bug in a user's controller" in log and "Traceback" in log
