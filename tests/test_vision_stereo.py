"""Triangulation against the kinematics module's own projection (pure, no images)."""

from __future__ import annotations

import numpy as np

from components.vision.stereo import StereoView, projection_matrix, triangulate
from kinematics import nominal_model
from kinematics.camera import ICUB_SIM_CAMERA

MODEL = nominal_model()
HEAD_TORSO = [
    "torso/torso_yaw",
    "torso/torso_roll",
    "torso/torso_pitch",
    "head/neck_pitch",
    "head/neck_roll",
    "head/neck_yaw",
    "head/eyes_tilt",
    "head/eyes_version",
    "head/eyes_vergence",
]


def random_pose(rng: np.random.Generator) -> dict[str, float]:
    q = {j: float(rng.uniform(-0.3, 0.3)) for j in HEAD_TORSO}
    q["head/eyes_vergence"] = float(rng.uniform(0.0, 0.5))
    return q


def point_in_view(rng: np.random.Generator, q: dict[str, float]) -> np.ndarray:
    """A root-frame point 0.25–0.5 m in front of the left eye, inside its image."""
    pose = MODEL.camera_pose("left", q)
    local = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.08, 0.08), rng.uniform(0.25, 0.5)])
    return pose[:3, :3] @ local + pose[:3, 3]


def test_projection_matrix_agrees_with_the_kinematics_projection():
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = random_pose(rng)
        p = point_in_view(rng, q)
        for eye in ("left", "right"):
            P = projection_matrix(ICUB_SIM_CAMERA, MODEL.camera_pose(eye, q))
            h = P @ np.append(p, 1.0)
            expected = MODEL.pixel(eye, ICUB_SIM_CAMERA, q, p)
            assert np.allclose(h[:2] / h[2], expected, atol=1e-9)


def test_triangulation_recovers_points_projected_by_the_model():
    rng = np.random.default_rng(2)
    for _ in range(50):
        q = random_pose(rng)
        p = point_in_view(rng, q)
        view = StereoView.at(MODEL, q, ICUB_SIM_CAMERA, ICUB_SIM_CAMERA)
        left = MODEL.pixel("left", ICUB_SIM_CAMERA, q, p)
        right = MODEL.pixel("right", ICUB_SIM_CAMERA, q, p)
        result = triangulate(view, left, right)
        assert result.in_front
        assert result.reprojection_px < 1e-6
        assert np.linalg.norm(result.xyz - p) < 1e-8


def test_seed_initial_pose_pixels_give_the_reference_marker():
    """The reference table's marker and its pixels at the seed's initial pose."""
    deg = np.radians
    q = {"torso/torso_yaw": deg(-10.49), "head/neck_pitch": deg(-30.0)}
    q |= {"head/neck_yaw": deg(-28.8), "head/eyes_tilt": deg(-20.0)}
    view = StereoView.at(MODEL, q, ICUB_SIM_CAMERA, ICUB_SIM_CAMERA)
    result = triangulate(view, np.array([165.5, 122.2]), np.array([114.4, 122.2]))
    # the table's pixels are rounded to 0.1 px: about 0.5 mm at this depth
    assert np.linalg.norm(result.xyz - [-0.3256, 0.1005, 0.0506]) < 1.5e-3


def test_detections_that_are_not_one_point_are_flagged():
    rng = np.random.default_rng(3)
    q = random_pose(rng)
    p = point_in_view(rng, q)
    view = StereoView.at(MODEL, q, ICUB_SIM_CAMERA, ICUB_SIM_CAMERA)
    left = MODEL.pixel("left", ICUB_SIM_CAMERA, q, p)
    right = MODEL.pixel("right", ICUB_SIM_CAMERA, q, p)
    # a different blob in the right eye, 20 px lower: the rays do not meet
    assert triangulate(view, left, right + np.array([0.0, 20.0])).reprojection_px > 5.0
    # disparity of the wrong sign: the rays cross behind the cameras
    assert not triangulate(view, right, left + np.array([200.0, 0.0])).in_front
