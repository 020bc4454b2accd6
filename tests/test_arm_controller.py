"""The active inference arm controller on a pure-numpy plant (q ← q + aT, vision = exact FK)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from components.active_inference import params
from components.active_inference.params import model_joint_limits
from components.arm.controller import ActiveInferenceArm
from components.control.controller import Inputs
from kinematics import RIGHT_MARKER_OFFSET, nominal_model
from kinematics.camera import ICUB_SIM_CAMERA
from protocols.messages import EyeDetection, Target
from support.plant import KinematicPlant, run_closed_loop

D = np.radians
SEED_POSE = {
    "torso/torso_yaw": D(-10.49),
    "right_arm/shoulder_pitch": D(-25.0),
    "right_arm/shoulder_roll": D(22.14),
    "right_arm/shoulder_yaw": D(5.40),
    "right_arm/elbow": D(55.48),
    "right_arm/wrist_prosup": D(45.0),
    "head/neck_pitch": D(-30.0),
    "head/neck_yaw": D(-28.8),
    "head/eyes_tilt": D(-20.0),
}
NOMINAL = nominal_model()
#: Reachable targets: the marker at arm poses inside the belief limits (deg: torso_yaw,
#: shoulder_roll, shoulder_yaw, elbow), away from the start.
REACHABLE_POSES_DEG = [
    (-25.0, 40.0, 0.0, 70.0),
    (0.0, 30.0, 20.0, 40.0),
    (-35.0, 55.0, -10.0, 60.0),
]


def controller(*overrides: str, arm: str = "right") -> ActiveInferenceArm:
    return ActiveInferenceArm("test", arm, params.load("arm", overrides=overrides))


def plant(body=NOMINAL, field_of_view=False) -> KinematicPlant:
    return KinematicPlant(
        body, dict(SEED_POSE), model_joint_limits(NOMINAL), field_of_view=field_of_view
    )


def marker_at(pose_deg) -> np.ndarray:
    q = dict(SEED_POSE)
    joints = (
        "torso/torso_yaw",
        "right_arm/shoulder_roll",
        "right_arm/shoulder_yaw",
        "right_arm/elbow",
    )
    q.update(zip(joints, D(pose_deg), strict=True))
    return NOMINAL.marker_position("right", q)


def target(position, space="3d") -> Target:
    return Target(t=0.0, seq=1, space=space, position=[float(x) for x in position])


@pytest.mark.parametrize("pose_deg", REACHABLE_POSES_DEG)
def test_reaches_a_reachable_3d_target_and_the_belief_meets_the_encoders(pose_deg):
    goal = marker_at(pose_deg)
    robot = plant()
    trace = run_closed_loop(controller(), robot, 20.0, target=target(goal), vision_delay=0.06)
    assert np.linalg.norm(robot.hand("right") - goal) < 1e-3
    last = trace.outputs[-1].belief
    np.testing.assert_allclose(last.mu, last.encoders, atol=D(0.2))
    # The path really moved (it did not start at the goal).
    assert np.linalg.norm(trace.hand[0] - goal) > 0.03


def test_reaches_a_2d_target_in_the_left_image():
    goal_pixel = NOMINAL.pixel(
        "left", ICUB_SIM_CAMERA, SEED_POSE, marker_at(REACHABLE_POSES_DEG[1])
    )
    robot = plant(field_of_view=True)
    trace = run_closed_loop(
        controller('space="2d"'), robot, 20.0, target=target(goal_pixel, "2d"), vision_delay=0.06
    )
    seen = NOMINAL.pixel("left", ICUB_SIM_CAMERA, robot.q, robot.hand("right"))
    assert np.linalg.norm(seen - goal_pixel) < 1.0
    assert np.linalg.norm(np.array(trace.outputs[0].belief.hand_seen) - goal_pixel) > 30.0


def biased_body():
    """The true robot's marker sits 17 mm away from where the nominal model puts it."""
    moved = np.add(RIGHT_MARKER_OFFSET, [0.01, 0.01, -0.01])
    return NOMINAL.with_marker_offset("right", moved)


def test_encoders_only_with_a_biased_model_converges_to_the_biased_point():
    """The paper's encoders-only failure: the model's hand reaches ρ, the real hand does not."""
    goal = marker_at(REACHABLE_POSES_DEG[0])
    robot = plant(body=biased_body())
    run_closed_loop(controller("use_vision=false"), robot, 20.0, target=target(goal))
    believed = NOMINAL.marker_position("right", robot.q)
    assert np.linalg.norm(believed - goal) < 1e-3
    bias = np.linalg.norm(robot.hand("right") - believed)
    assert np.linalg.norm(robot.hand("right") - goal) == pytest.approx(bias, abs=1e-3)
    assert bias > 0.015


def test_vision_corrects_most_of_the_model_bias():
    goal = marker_at(REACHABLE_POSES_DEG[0])
    robot = plant(body=biased_body())
    run_closed_loop(controller(), robot, 20.0, target=target(goal), vision_delay=0.06)
    # The equilibrium trades encoders against vision: (I + Σ_p/Σ_v JJᵀ)⁻¹ of the 17 mm bias.
    assert np.linalg.norm(robot.hand("right") - goal) < 0.007


def test_reaches_the_object_that_vision_sees():
    goal = marker_at(REACHABLE_POSES_DEG[2])
    robot = plant()
    run_closed_loop(controller(), robot, 20.0, object_point=goal, vision_delay=0.06)
    assert np.linalg.norm(robot.hand("right") - goal) < 1e-3


def test_left_arm_reaches_a_mirrored_target():
    q = {j.replace("right_arm", "left_arm"): v for j, v in SEED_POSE.items()}
    q["torso/torso_yaw"] = D(10.49)
    robot = KinematicPlant(NOMINAL, q, model_joint_limits(NOMINAL), field_of_view=False)
    start = NOMINAL.marker_position("left", q)
    goal = start + np.array([-0.03, -0.04, 0.05])
    run_closed_loop(controller(arm="left"), robot, 20.0, arm="left", target=target(goal))
    assert np.linalg.norm(robot.hand("left") - goal) < 1e-3


def test_visual_term_drops_out_when_the_hand_is_unseen_or_stale():
    ctl = controller()
    robot = plant()
    ctl.reset(0.0, robot.q)
    hand = robot.observe(robot.hand("right"))
    inputs = Inputs(
        t=0.0, encoders=dict(robot.q), hand=hand, target=target(marker_at((0, 30, 20, 40)))
    )
    assert ctl.update(inputs).belief.error_visual is not None
    stale = replace(inputs, t=0.5)  # the observation is 0.5 s old: more than 0.1 s
    assert ctl.update(stale).belief.error_visual is None
    unseen = replace(inputs, t=0.52, hand=replace(hand, t=0.52, xyz=None))
    out = ctl.update(unseen)
    assert out.belief.error_visual is None and out.belief.hand_seen is None


def test_an_arm_unseen_at_first_moves_on_the_forward_model_then_reaches_with_vision():
    """The moving-object run's start: for the first 3 s the eyes do not see the hand, so the
    visual term is off and the arm runs on encoders and the forward model; then it is seen."""
    goal = marker_at(REACHABLE_POSES_DEG[0])
    robot = plant()
    observe = robot.observe
    unseen = EyeDetection(False)

    def late_sight(point, t=None):
        seen = observe(point, t)
        return seen if robot.t >= 3.0 else replace(seen, left=unseen, right=unseen, xyz=None)

    robot.observe = late_sight
    trace = run_closed_loop(controller(), robot, 20.0, target=target(goal), vision_delay=0.06)
    blind = [o.belief for t, o in zip(trace.t, trace.outputs, strict=True) if t < 3.0]
    assert len(blind) == 150
    assert all(b.error_visual is None and b.hand_seen is None for b in blind)
    at_sight = trace.hand[len(blind) - 1]
    assert np.linalg.norm(at_sight - goal) < 0.5 * np.linalg.norm(trace.hand[0] - goal)
    later = [o.belief for t, o in zip(trace.t, trace.outputs, strict=True) if t >= 3.1]
    assert all(b.error_visual is not None for b in later)
    assert np.linalg.norm(robot.hand("right") - goal) < 1e-3


def carried_and_true_hand(trace, plant_start: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """Each tick's carried s_v (the belief's ``hand_seen``) and the true hand at that tick."""
    before = [NOMINAL.marker_position("right", plant_start), *trace.hand[:-1]]
    ticks = [k for k, o in enumerate(trace.outputs) if o.belief.hand_seen is not None]
    seen = np.array([trace.outputs[k].belief.hand_seen for k in ticks])
    return seen, np.array([before[k] for k in ticks])


def test_delayed_hand_observation_is_carried_to_the_tick():
    """s_v from images 60 ms old follows the hand now while the arm moves at up to 10 deg/s
    (uncarried, it would lag by the hand's travel in 60 ms, a few mm)."""
    robot = plant()
    start = dict(robot.q)
    goal = marker_at(REACHABLE_POSES_DEG[0])
    trace = run_closed_loop(controller(), robot, 3.0, target=target(goal), vision_delay=0.06)
    seen, true = carried_and_true_hand(trace, start)
    lag = [np.linalg.norm(a - b) for a, b in zip(true[3:], true[:-3], strict=True)]
    assert max(lag) > 1.5e-3  # the arm moved: 60 ms of lag would show
    assert np.abs(seen - true).max() < 2e-4


def test_the_carried_hand_is_not_swamped_by_encoder_noise():
    """With 10° of encoder noise on the belief's joints, s_v carried by the belief's motion
    stays within a few mm of the true hand; carried by the difference of two noisy encoder
    readings (computed here from the same run), it would be off by centimetres."""
    robot = plant()
    start = dict(robot.q)
    goal = marker_at(REACHABLE_POSES_DEG[0])
    noise = {j: D(10.0) for j in controller().joints}
    trace = run_closed_loop(
        controller(), robot, 3.0, target=target(goal), vision_delay=0.06, encoder_noise=noise
    )
    seen, true = carried_and_true_hand(trace, start)
    rms = np.sqrt(np.mean(np.sum((seen - true) ** 2, axis=1)))
    ctl = controller()
    q_now = trace.outputs[-1].belief.encoders
    q_then = trace.outputs[-4].belief.encoders
    others = dict(start)
    now = NOMINAL.marker_position("right", others | dict(zip(ctl.joints, q_now, strict=True)))
    then = NOMINAL.marker_position("right", others | dict(zip(ctl.joints, q_then, strict=True)))
    differenced = np.linalg.norm(now - then)  # what encoder differencing adds to s_v
    print(f"carried s_v RMS error {rms * 1e3:.2f} mm; differencing adds {differenced * 1e3:.0f} mm")
    assert rms < 5e-3 and differenced > 2e-2, (rms, differenced)


def test_touching_the_object_stops_the_action():
    robot = plant()
    far = marker_at(REACHABLE_POSES_DEG[0])
    trace = run_closed_loop(
        controller(), robot, 6.0, object_point=far, touch=lambda plant: plant.t > 3.0
    )
    moving = trace.outputs[round(2.9 / 0.02)].command.values
    stopped = [o.command.values for o in trace.outputs if o.belief.t > 3.0]
    assert np.abs(moving).max() > D(1.0)
    assert all(np.all(v == 0.0) for v in stopped)


def test_touching_the_object_on_the_way_to_a_target_point_does_not_stop_the_arm():
    robot = plant()
    goal = marker_at(REACHABLE_POSES_DEG[0])
    run_closed_loop(
        controller(), robot, 20.0, target=target(goal), touch=lambda plant: 3.0 < plant.t < 4.0
    )
    assert np.linalg.norm(robot.hand("right") - goal) < 1e-3


def test_reset_puts_the_belief_at_rest_on_the_encoders():
    ctl = controller()
    robot = plant()
    run_closed_loop(ctl, robot, 1.0, target=target(marker_at(REACHABLE_POSES_DEG[0])))
    assert np.abs(ctl.state.mu_dot).max() > 0
    robot.q["right_arm/elbow"] = D(30.0)
    ctl.reset(0.0, robot.q)
    assert ctl.state.mu[3] == pytest.approx(D(30.0))
    assert not ctl.state.mu_dot.any() and not ctl.state.action.any() and ctl.rho is None


def test_commands_and_belief_respect_the_saturations():
    robot = plant()
    trace = run_closed_loop(controller(), robot, 4.0, target=target(marker_at((0, 30, 20, 40))))
    actions = np.array([o.command.values for o in trace.outputs])
    mu_dots = np.array([o.belief.mu_dot for o in trace.outputs])
    assert np.abs(actions).max() <= D(5.0) + 1e-12
    assert np.abs(mu_dots).max() <= D(5.0) + 1e-12
    assert np.abs(actions).max() == pytest.approx(D(5.0))  # saturated while far away


def test_a_start_target_is_the_attractor_until_a_target_arrives_and_not_the_seen_object():
    goal, elsewhere = marker_at(REACHABLE_POSES_DEG[0]), marker_at(REACHABLE_POSES_DEG[2])
    arm = ActiveInferenceArm("test", "right", params.load("arm"), start_target=goal)
    robot = plant()
    run_closed_loop(arm, robot, 20.0, object_point=elsewhere, vision_delay=0.06)
    assert np.linalg.norm(robot.hand("right") - goal) < 1e-3
    arm = ActiveInferenceArm("test", "right", params.load("arm"), start_target=goal)
    robot = plant()
    run_closed_loop(arm, robot, 20.0, target=target(elsewhere), vision_delay=0.06)
    assert np.linalg.norm(robot.hand("right") - elsewhere) < 1e-3
    with pytest.raises(ValueError, match="start target"):
        ActiveInferenceArm("test", "right", params.load("arm"), "object", start_target=goal)
