"""The active inference head controller on a pure-numpy plant (q ← q + aT, pixels = projection)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from components.active_inference import params
from components.active_inference.params import model_joint_limits
from components.control.controller import Command, Inputs
from components.head.controller import ActiveInferenceHead
from kinematics import nominal_model
from kinematics.camera import ICUB_SIM_CAMERA
from support.plant import KinematicPlant, run_closed_loop

D = np.radians
SEED_HEAD = {
    "torso/torso_yaw": D(-10.49),
    "head/neck_pitch": D(-30.0),
    "head/neck_yaw": D(-28.8),
    "head/eyes_tilt": D(-20.0),
}
NOMINAL = nominal_model()
#: Points in view at the start whose centring needs all three joints within their limits.
POINTS = [(-0.35, 0.0, 0.15), (-0.45, 0.1, 0.05)]


def left_pixel(q, point):
    return NOMINAL.pixel("left", ICUB_SIM_CAMERA, q, point)


def head(*overrides: str) -> ActiveInferenceHead:
    return ActiveInferenceHead("head", params.load("head", overrides=overrides))


def plant() -> KinematicPlant:
    return KinematicPlant(NOMINAL, dict(SEED_HEAD), model_joint_limits(NOMINAL))


@pytest.mark.parametrize("point", POINTS)
@pytest.mark.parametrize("stereo", [True, False])
def test_head_centres_a_fixed_point_and_keeps_it_there(point, stereo):
    robot = plant()
    assert np.linalg.norm(left_pixel(robot.q, point) - ICUB_SIM_CAMERA.centre) > 50.0
    if not stereo:  # monocular: the object's depth is unknown, only its left-eye pixel
        observe = robot.observe
        robot.observe = lambda p, t=None: replace(observe(p, t), xyz=None)
    trace = run_closed_loop(head(), robot, 8.0, object_point=point, vision_delay=0.06)
    errors = [
        np.linalg.norm(np.array(o.belief.hand_seen) - ICUB_SIM_CAMERA.centre) for o in trace.outputs
    ]
    first = next(k for k, e in enumerate(errors) if e < 15.0)
    assert first * 0.02 < 5.0
    assert max(errors[first:]) < 15.0
    assert np.linalg.norm(left_pixel(robot.q, point) - ICUB_SIM_CAMERA.centre) < 1.0
    # Only the belief's joints moved; neck_roll and the eyes' version/vergence are held.
    commanded = set(trace.outputs[-1].command.joints)
    assert commanded == {"head/neck_pitch", "head/neck_yaw", "head/eyes_tilt"}


@pytest.mark.parametrize("carried", [True, False])
def test_head_keeps_the_object_centred_while_the_torso_turns(carried):
    """The arm turns the torso at 5°/s: fed forward, the head keeps the object within a few
    pixels; without the carried term (the paper's attractor) it lags by |q̇|/ρ₄."""
    point = POINTS[0]
    robot = plant()
    ctl = head()
    if not carried:
        ctl.model = replace(ctl.model, carriers=())
    run_closed_loop(ctl, robot, 4.0, object_point=point, vision_delay=0.06)  # centred first
    turning = Command("velocity", ("torso/torso_yaw",), np.array([D(5.0)]))
    trace = run_closed_loop(ctl, robot, 4.0, object_point=point, other=turning)
    errors = [
        np.linalg.norm(np.array(o.belief.hand_seen) - ICUB_SIM_CAMERA.centre)
        for o in trace.outputs[50:]
    ]  # after the first second of turning
    assert robot.q["torso/torso_yaw"] > SEED_HEAD["torso/torso_yaw"] + D(15.0)
    if carried:
        assert max(errors) < 4.0
    else:
        assert max(errors) > 5.0


def test_each_joint_acts_on_its_own_error_only():
    """The authors' eyes_tilt row summed all three joints' errors; here a lone neck_yaw error
    moves neck_yaw only."""
    ctl = head()
    q = dict(SEED_HEAD)
    ctl.reset(0.0, q)
    q["head/neck_yaw"] += D(3.0)  # the encoder moved away from the belief
    out = ctl.update(Inputs(t=0.02, encoders=q))
    action = dict(zip(out.command.joints, out.command.values, strict=True))
    assert action["head/neck_yaw"] < 0.0
    assert action["head/neck_pitch"] == 0.0 and action["head/eyes_tilt"] == 0.0


def test_without_a_fresh_object_the_head_comes_to_rest():
    robot = plant()
    point = POINTS[0]
    ctl = head()
    ctl.reset(0.0, robot.q)
    seen = robot.observe(point)
    moving = ctl.update(Inputs(t=0.02, encoders=dict(robot.q), object=seen))
    assert moving.belief.hand_seen is not None
    old = ctl.update(Inputs(t=1.0, encoders=dict(robot.q), object=seen))
    assert old.belief.hand_seen is None and old.belief.hand_predicted is None
