"""The learned visual offset: no steady offset of the seen hand from the target when the real
body differs from the model (pure numpy: the offset's step, and closed loops on the plant)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import fsolve

from components.active_inference import params
from components.active_inference.free_energy import (
    Prediction,
    Sensation,
    State,
    Variances,
    errors,
    free_energy,
)
from components.active_inference.params import model_joint_limits
from components.active_inference.visual_offset import learned_offset
from components.arm.controller import ActiveInferenceArm
from kinematics import RIGHT_MARKER_OFFSET, nominal_model
from kinematics.camera import ICUB_SIM_CAMERA
from protocols.messages import Belief, Target
from robot_sim.discrepancy import preset
from robot_sim.poses import SEED_START_POSE_DEG, radians
from support.plant import KinematicPlant, run_closed_loop

NOMINAL = nominal_model()
START = radians(SEED_START_POSE_DEG)
#: The real marker 17 mm from where the model puts it.
MOVED_MARKER = NOMINAL.with_marker_offset("right", np.add(RIGHT_MARKER_OFFSET, [0.01, 0.01, -0.01]))
OLD = "learn_visual_offset=false"


def test_the_offset_learns_the_visual_error_keeps_it_unseen_and_is_bounded():
    b = np.array([1.0, -2.0])
    e = np.array([4.0, 2.0])
    np.testing.assert_allclose(learned_offset(b, e, 0.02, 0.5, 60.0), b + 0.04 * e)
    np.testing.assert_array_equal(learned_offset(b, None, 0.02, 0.5, 60.0), b)
    capped = learned_offset(np.array([50.0, 0.0]), np.array([0.0, 1000.0]), 0.02, 0.5, 60.0)
    assert np.linalg.norm(capped) == pytest.approx(60.0)
    np.testing.assert_allclose(capped / 60.0, np.array([50.0, 40.0]) / np.hypot(50.0, 40.0))


def test_the_offsets_step_descends_the_free_energy():
    """b̂ ← b̂ − dt (Σ_v/τ_b) ∂F/∂b̂, ∂F/∂b̂ by central differences of F with g_v + b̂."""
    variances = Variances(proprio=1.0, visual=2000.0, dynamics=0.1)
    state = State.at(np.array([0.3, 0.1]))
    sensation = Sensation(np.array([0.32, 0.05]), np.array([120.0, 95.0]))
    g, b = np.array([110.0, 101.0]), np.array([3.0, -1.5])

    def f_of(offset):
        prediction = Prediction(np.zeros(2), g + offset, np.eye(2))
        return free_energy(errors(state, sensation, prediction), variances)

    h = 1e-4
    grad = np.array([(f_of(b + h * u) - f_of(b - h * u)) / (2 * h) for u in np.eye(2)])
    e_v = errors(state, sensation, Prediction(np.zeros(2), g + b, np.eye(2))).visual
    dt, time = 0.02, 0.7
    expected = b - dt * (variances.visual / time) * grad
    np.testing.assert_allclose(learned_offset(b, e_v, dt, time, 60.0), expected, rtol=1e-7)


def arm(space: str, joints: tuple[str, ...], *overrides: str) -> ActiveInferenceArm:
    names = ", ".join(f'"{j}"' for j in joints)
    table = params.load("arm", overrides=[f'space="{space}"', f"joints=[{names}]", *overrides])
    return ActiveInferenceArm("test", "right", table, attractor="target")


def left_pixel(body, q) -> np.ndarray:
    return body.pixel("left", ICUB_SIM_CAMERA, q, body.marker_position("right", q))


def reach(body, controller, goal, space: str, seconds: float) -> tuple[KinematicPlant, Belief]:
    """The plant after ``seconds`` of reaching for ``goal``, and the last Belief."""
    plant = KinematicPlant(body, dict(START), model_joint_limits(NOMINAL))
    target = Target(t=0.0, seq=1, space=space, position=[float(x) for x in goal])
    trace = run_closed_loop(controller, plant, seconds, target=target, vision_delay=0.06)
    return plant, trace.outputs[-1].belief


def test_2d_reach_that_stalled_at_the_old_equilibrium_now_converges():
    """Belief (shoulder_yaw, elbow), the marker 17 mm off, a target 50 px from the start.

    Without the offset the descent rests where f = 0 (the model's hand on ρ) and ∂F/∂μ = 0
    (encoders and vision balanced): g(μ) = ρ and (s_p − μ)/Σ_p + Jᵀ(h(s_p) − g(μ))/Σ_v = 0,
    h the real body's pixel. fsolve solves these 4 equations in (s_p, μ): the reach stops
    there, outside the 5 px disk. With the offset learned it converges on the target, the
    belief on the encoders and b̂ on the real body's bias h(s_p) − g(s_p)."""
    joints = ("right_arm/shoulder_yaw", "right_arm/elbow")
    pose = dict(START) | dict(zip(joints, np.radians([20.0, 90.0]), strict=True))
    goal = left_pixel(NOMINAL, pose)
    assert np.linalg.norm(goal - left_pixel(MOVED_MARKER, START)) > 45.0

    old = arm("2d", ("shoulder_yaw", "elbow"), OLD)
    sigma_p, sigma_v = old.params.sigma_p, old.params.sigma_v_2d

    def balance(x: np.ndarray) -> np.ndarray:
        s_p, mu = x[:2], x[2:]
        q = dict(START) | dict(zip(joints, s_p, strict=True))
        g, jac = old.model.hand(mu, q)
        w = (s_p - mu) / sigma_p + jac.T @ (left_pixel(MOVED_MARKER, q) - g) / sigma_v
        return np.concatenate([g - goal, w])

    start = np.array([pose[j] for j in joints])
    solution, _, solved, _ = fsolve(balance, np.concatenate([start, start]), full_output=True)
    assert solved == 1
    at_rest = dict(START) | dict(zip(joints, solution[:2], strict=True))
    stall = np.linalg.norm(left_pixel(MOVED_MARKER, at_rest) - goal)
    assert stall > 5.0

    plant, _ = reach(MOVED_MARKER, old, goal, "2d", 20.0)
    np.testing.assert_allclose([plant.q[j] for j in joints], solution[:2], atol=np.radians(0.05))
    seen = left_pixel(MOVED_MARKER, plant.q)
    assert np.linalg.norm(seen - goal) == pytest.approx(stall, abs=0.05)

    new = arm("2d", ("shoulder_yaw", "elbow"))
    plant, belief = reach(MOVED_MARKER, new, goal, "2d", 20.0)
    assert np.linalg.norm(left_pixel(MOVED_MARKER, plant.q) - goal) < 0.5
    assert np.linalg.norm(belief.error_visual) < 0.5  # g(μ) + b̂ predicts the seen hand


@pytest.mark.parametrize(
    ("body", "old_error"),
    [
        (MOVED_MARKER, 3e-3),
        (dataclasses.replace(preset("real-robot"), seed=1).apply(NOMINAL), 1e-3),
    ],
    ids=["moved-marker", "real-robot-seed-1"],
)
def test_3d_reach_ends_on_the_target_where_it_rested_millimetres_off(body, old_error):
    """The default 3-D belief (torso and arm) on a body that differs from the model: the seen
    hand ends on a prism vertex, where without the offset it rests millimetres off."""
    vertex = np.array([-0.4, 0.1, 0.05])
    joints = ("torso_yaw", "shoulder_roll", "shoulder_yaw", "elbow")
    old, _ = reach(body, arm("3d", joints, OLD), vertex, "3d", 15.0)
    assert np.linalg.norm(old.hand("right") - vertex) > old_error
    new, belief = reach(body, arm("3d", joints), vertex, "3d", 15.0)
    assert np.linalg.norm(new.hand("right") - vertex) < 0.5e-3
    assert np.linalg.norm(belief.error_visual) < 0.5e-3
