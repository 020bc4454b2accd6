"""The Belief message carries every prediction error of F: F rebuilt from them is F published.

In-process (no bus): the arm and head controllers on the pure-numpy plant; each published
Belief's free_energy must equal ½|e|²/Σ summed over the errors it publishes, with the
variances of the controller's parameters, so an error left out (or published for a term
that is off) shows as a mismatch.
"""

from __future__ import annotations

import numpy as np
import pytest

from components.active_inference import params
from components.active_inference.free_energy import Variances
from components.active_inference.params import model_joint_limits
from components.arm.controller import ActiveInferenceArm
from components.head.controller import ActiveInferenceHead
from kinematics import nominal_model
from protocols.messages import Belief, Target
from robot_sim.poses import SEED_START_POSE_DEG, radians
from support.plant import KinematicPlant, run_closed_loop

NOMINAL = nominal_model()
START = radians(SEED_START_POSE_DEG)
#: A reachable point 5 cm from the seed's hand (root frame, m), and an object off-centre.
TARGET = NOMINAL.marker_position("right", START) + np.array([-0.03, 0.03, -0.03])
OBJECT = (-0.35, 0.0, 0.15)


def rebuilt_free_energy(belief: Belief, variances: Variances) -> float:
    """½|e|²/Σ over the errors the belief publishes (a None error: its term is off)."""
    terms = (
        (belief.error_proprio, variances.proprio),
        (belief.error_visual, variances.visual),
        (belief.error_dynamics, variances.dynamics),
        (belief.error_velocity, variances.velocity),
    )
    return sum(0.5 * float(np.sum(np.square(e))) / s for e, s in terms if e is not None)


def plant() -> KinematicPlant:
    return KinematicPlant(NOMINAL, dict(START), model_joint_limits(NOMINAL))


def assert_free_energy_is_its_errors(beliefs: list[Belief], variances: Variances) -> None:
    published = np.array([b.free_energy for b in beliefs])
    rebuilt = np.array([rebuilt_free_energy(b, variances) for b in beliefs])
    assert published.max() > 1e-3  # something to explain (the reach is under way)
    np.testing.assert_allclose(rebuilt, published, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("overrides", [(), ("use_encoders=false",), ("use_velocity=false",)])
def test_arm_free_energy_is_the_sum_of_its_published_errors(overrides):
    arm = ActiveInferenceArm("arm", "right", params.load("arm", overrides=overrides))
    goal = Target(t=0.0, seq=1, space="3d", position=TARGET.tolist())
    trace = run_closed_loop(arm, plant(), 3.0, target=goal, vision_delay=0.06)
    beliefs = [o.belief for o in trace.outputs]
    assert all((b.error_proprio is None) == (not arm.params.use_encoders) for b in beliefs)
    assert all((b.error_velocity is None) == (not arm.params.use_velocity) for b in beliefs)
    assert sum(b.error_visual is not None for b in beliefs) > 0.9 * len(beliefs)
    assert_free_energy_is_its_errors(beliefs, arm.params.variances())
    for b in beliefs:  # the message validates and survives the wire
        assert Belief.decode(b.encode()) == b


def test_head_free_energy_is_the_sum_of_its_published_errors():
    head = ActiveInferenceHead("head", params.load("head"))
    trace = run_closed_loop(head, plant(), 3.0, object_point=OBJECT, vision_delay=0.06)
    beliefs = [o.belief for o in trace.outputs]
    assert all(b.error_proprio is not None and b.error_velocity is not None for b in beliefs)
    assert all(b.error_visual is None for b in beliefs)
    assert_free_energy_is_its_errors(beliefs, head.params.variances())


def test_a_belief_recorded_before_the_velocity_error_still_decodes():
    old = {
        "t": 1.0,
        "seq": 3,
        "controller": "arm",
        "space": "3d",
        "joints": ["torso/torso_yaw"],
        "mu": [0.1],
        "mu_dot": [0.0],
        "action": [0.0],
        "encoders": [0.1],
        "free_energy": 0.5,
        "error_proprio": [0.0],
        "error_dynamics": [0.0],
    }
    belief = Belief.from_dict(old)
    assert belief.error_proprio == [0.0] and belief.error_velocity is None
