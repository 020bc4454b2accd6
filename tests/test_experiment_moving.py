"""Experiment 5 (moving): head tracking, hand-to-object error, sightings and touch from a record.

A 3-D run built with known figures: the controller starts at 2 s (its first Belief) with the
hand out of view, the object starts moving at 3 s, the hand is first seen at 4 s and closes in
on the object to 4 cm at 8 s, where the palm touches it until 10 s; during the contact every
action but one is zero. The object sits 10 px from the image centre until 8 s, then 20 px.
"""

from __future__ import annotations

import numpy as np
import pytest

from components.active_inference.params import model_joint_limits
from components.arm.node import build_parser, load_params
from components.ik.solver import IkSolver
from experiments import moving
from kinematics import nominal_model
from kinematics.camera import ICUB_SIM_CAMERA
from protocols import keys
from protocols.messages import Belief, EyeDetection, Observation, Touch, WorldTruth
from robot_sim.poses import SEED_START_POSE_DEG, radians
from tests.experiment_records import UNSEEN, Marks, write_record

OBJECT = np.array([-0.35, 0.08, 0.10])
T_START, T_CONTROLLER, T_GO, T_SEEN, T_TOUCH, T_RELEASE, T_END = 1, 2, 3, 4, 8, 10, 13
ROBOT = keys.DEFAULT_ROBOT


def gap(t: float) -> float:
    """Seen hand to object (m): 20 cm closing linearly to 4 cm at T_TOUCH."""
    return 0.20 - 0.16 * min(max(t - T_GO, 0.0) / (T_TOUCH - T_GO), 1.0)


def centring(t: float) -> float:
    return 10.0 if t < T_TOUCH else 20.0


def messages():
    out = []
    cu, cv = ICUB_SIM_CAMERA.centre
    for k, t in enumerate(np.round(np.arange(0.5, T_END + 0.3, 0.05), 6)):  # vision at 20 Hz
        obj = EyeDetection(True, cu + centring(t), cv, 8.0)
        out.append((t, keys.VISION_OBJECT, Observation(t, k, obj, obj, OBJECT.tolist())))
        hand_xyz = OBJECT + np.array([gap(t), 0.0, 0.0])
        if t >= T_SEEN:
            eye = EyeDetection(True, 100.0, 100.0, 5.0)
            hand = Observation(t, k, eye, eye, hand_xyz.tolist())
        else:
            hand = Observation(t, k, UNSEEN, UNSEEN, None)
        out.append((t, keys.VISION_HAND, hand))
    for k, t in enumerate(np.round(np.arange(0.5, T_END + 0.3, 0.01), 6)):  # robot at 100 Hz
        truth = WorldTruth(
            t, k, (OBJECT + np.array([gap(t) + 0.005, 0, 0])).tolist(), [0, 0, 0], OBJECT.tolist()
        )
        out.append((t, keys.world_truth(ROBOT), truth))
        contact = bool(T_TOUCH <= t <= T_RELEASE)
        out.append((t, keys.skin(ROBOT, "right_hand"), Touch(float(t), k, 2.0 * contact, contact)))
    for k, t in enumerate(np.round(np.arange(T_CONTROLLER + 0.005, T_END + 0.3, 0.02), 6)):
        speed = 0.0 if T_TOUCH + 0.04 <= t <= T_RELEASE + 0.01 else 0.05
        if abs(t - 9.005) < 1e-6:
            speed = np.radians(1.0)  # one update that missed the contact
        belief = Belief(
            t=t,
            seq=k,
            controller="arm_right",
            space="3d",
            joints=["torso/torso_yaw", "right_arm/elbow"],
            mu=[0.0, 1.0],
            mu_dot=[0.0, 0.0],
            action=[speed, -0.5 * speed],
            encoders=[0.0, 1.0],
            free_energy=1.0,
            error_proprio=[0.0, 0.0],
            error_dynamics=[0.0, 0.0],
        )
        out.append((t, keys.belief("arm_right"), belief))
    marks = Marks("moving")
    marks.add(0.6, "start", condition="3d", detail={"seed": 2, "space": "3d"})
    mark = {"trial": 0, "condition": "3d", "space": "3d"}
    marks.add(T_START, "trial_start", **mark)
    marks.add(T_GO, "event", trial=0, condition="3d", detail={"object": "moving"})
    marks.add(T_END, "trial_end", **mark)
    return out + marks.messages


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    return write_record(tmp_path_factory.mktemp("moving") / "3d" / "record.mcap", messages())


def test_tracking_reaching_sighting_and_touch_from_the_record(record):
    results = moving.summarize(record)
    run = results["runs"]["3d"]
    assert run["settings"]["seed"] == 2
    assert run["moving_s"] == pytest.approx(T_END - T_GO)
    head = run["head"]
    samples = np.round(np.arange(0.5, T_END + 0.3, 0.05), 6)
    inside = samples[(samples >= T_GO) & (samples <= T_END)]
    assert head["seen_fraction"] == 1.0
    assert head["mean_px"] == pytest.approx(np.mean([centring(t) for t in inside]))
    assert head["max_px"] == pytest.approx(20.0)
    arm = run["arms"]["right"]
    assert arm["enters_view_s"] == pytest.approx(T_SEEN - (T_CONTROLLER + 0.005), abs=1e-6)
    assert arm["stereo_s"] == pytest.approx(arm["enters_view_s"])
    assert arm["seen_at_start"] is False
    assert arm["min_error_cm"] == pytest.approx(4.0, abs=1e-6)
    assert arm["final_error_cm"] == pytest.approx(4.0, abs=1e-6)
    assert arm["final_true_distance_cm"] == pytest.approx(4.5, abs=1e-6)
    assert arm["error_at_touch_cm"] == pytest.approx(4.0, abs=0.2)
    touch = arm["touch"]
    assert touch["first_contact_s"] == pytest.approx(T_TOUCH - T_GO, abs=1e-6)
    assert touch["contact_s"] == pytest.approx(T_RELEASE - T_TOUCH, abs=0.02)
    # beliefs at 8.065 … 10.005 s follow 60 ms of unbroken contact: 98, one of them moving
    assert touch["stopped_fraction"] == pytest.approx(97 / 98)
    assert touch["max_action_in_contact_deg_s"] == pytest.approx(1.0)
    table = moving.report(results)
    assert "3d" in table and "100 %" in table and "99 %" in table


def test_figure(record, tmp_path):
    path = moving.figure([record], tmp_path / "moving.png", "test")
    assert path.stat().st_size > 10_000


def test_components_per_space():
    opts = moving.MovingOptions.parse(["--spaces", "2d", "--duration", "5"])
    specs = {c.name: c for c in moving.components(opts, 0, "2d")}
    assert {"arm_right", "arm_left", "head"} <= set(specs)
    assert "--monocular" in specs["vision"].args
    assert specs["arm_left"].controls == ["left_arm"]
    assert any("shoulder_pitch" in a for a in specs["arm_left"].args)
    specs = {c.name: c for c in moving.components(opts, 0, "3d")}
    assert "arm_left" not in specs and specs["arm_right"].controls == ["right_arm", "torso"]
    with pytest.raises(SystemExit):
        moving.MovingOptions.parse(["--spaces", "4d"])


@pytest.mark.parametrize("arm", ["right", "left"])
def test_2d_set_up_both_arms_start_just_out_of_view_and_can_reach_where_the_object_ends(arm):
    """On the nominal body, at the 2-D start pose with the torso locked: each hand is out of
    the left eye's view by less than 80 px, the belief starts at the encoders (inside its
    limits), and the 2-D belief's joints can bring the marker onto the object's last place
    (the 3-D run's last place is out of the left hand's reach)."""
    opts = moving.MovingOptions.parse(["--spaces", "2d"])
    spec = next(c for c in moving.components(opts, 0, "2d") if c.name == f"arm_{arm}")
    params = load_params(build_parser().parse_args(spec.args))  # as `aicub arm` reads them
    joints = params.joint_ids(arm)
    body = nominal_model()
    limits = params.step_limits(model_joint_limits(body))
    q = {**radians(SEED_START_POSE_DEG), **radians(moving.start_pose_deg("2d"))}
    start = np.array([q.get(j, 0.0) for j in joints])
    assert np.all(start >= limits.mu_min) and np.all(start <= limits.mu_max)
    u, v = body.pixel("left", ICUB_SIM_CAMERA, q, body.marker_position(arm, q))
    width, height = ICUB_SIM_CAMERA.width, ICUB_SIM_CAMERA.height
    outside = max(-u, u - width, -v, v - height)
    assert 0 < outside < 80
    solver = IkSolver(arm, joints, limits.mu_min, limits.mu_max, body)
    assert solver.solve(moving.waypoints("2d")[-1], q).residual < 0.002
    if arm == "left":
        assert solver.solve(moving.waypoints("3d")[-1], q).residual > 0.05
