"""Kinematics against the reference sanity values and against finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from kinematics import Chain, DHLink, dh_transform, frames, nominal_model
from kinematics.camera import ICUB_SIM_CAMERA, PinholeCamera
from kinematics.icub import arm_joint_ids

MODEL = nominal_model()
DEG = np.pi / 180

SEED_POSE = {
    "torso/torso_yaw": -10.49,
    "right_arm/shoulder_pitch": -25.0,
    "right_arm/shoulder_roll": 22.14,
    "right_arm/shoulder_yaw": 5.40,
    "right_arm/elbow": 55.48,
    "right_arm/wrist_prosup": 45.0,
    "head/neck_pitch": -30.0,
    "head/neck_yaw": -28.8,
    "head/eyes_tilt": -20.0,
}


def rad(pose_deg: dict[str, float]) -> dict[str, float]:
    return {k: v * DEG for k, v in pose_deg.items()}


def random_pose(rng: np.random.Generator) -> dict[str, float]:
    q = {}
    for chain in (*MODEL.arms.values(), *MODEL.eyes.values()):
        for link in chain.links:
            for j in link.coupling:
                q.setdefault(j, rng.uniform(link.min_angle, link.max_angle))
    q["head/eyes_vergence"] = rng.uniform(0.0, 0.5)
    return q


def test_right_palm_hanging_and_home():
    assert MODEL.palm_pose("right", {})[:3, 3] == pytest.approx(
        [-0.0108, 0.0941, -0.1768], abs=1e-4
    )
    home = rad(
        {"right_arm/shoulder_pitch": -30, "right_arm/shoulder_roll": 30, "right_arm/elbow": 45}
    )
    assert MODEL.palm_pose("right", home)[:3, 3] == pytest.approx(
        [-0.2982, 0.2105, 0.0292], abs=1e-4
    )


def test_eyes_at_zero_and_baseline():
    right = MODEL.camera_pose("right", {})[:3, 3]
    left = MODEL.camera_pose("left", {})[:3, 3]
    assert right == pytest.approx([-0.0628, 0.034, 0.3408], abs=1e-4)
    assert left == pytest.approx([-0.0628, -0.034, 0.3408], abs=1e-4)
    assert np.linalg.norm(right - left) == pytest.approx(0.068, abs=1e-9)


def test_seed_initial_pose_marker_and_pixels():
    q = rad(SEED_POSE)
    p = MODEL.marker_position("right", q)
    assert p == pytest.approx([-0.3256, 0.1005, 0.0506], abs=1e-4)
    assert MODEL.pixel("left", ICUB_SIM_CAMERA, q, p) == pytest.approx([165.5, 122.2], abs=0.05)
    assert MODEL.pixel("right", ICUB_SIM_CAMERA, q, p) == pytest.approx([114.4, 122.2], abs=0.05)


def test_palm_and_marker_reference_pose():
    q = rad(
        {
            "torso/torso_yaw": -10,
            "right_arm/shoulder_pitch": -25,
            "right_arm/shoulder_roll": 22,
            "right_arm/shoulder_yaw": 5,
            "right_arm/elbow": 55,
            "right_arm/wrist_prosup": 45,
        }
    )
    assert MODEL.palm_pose("right", q)[:3, 3] == pytest.approx(
        [-0.31617, 0.11089, 0.00769], abs=1e-5
    )
    assert MODEL.marker_position("right", q) == pytest.approx(
        [-0.32476, 0.10444, 0.04899], abs=1e-5
    )


def test_camera_frame_is_z_forward_y_down():
    """At the zero pose the eyes look forward (−x in the root frame), image v points down."""
    rot = MODEL.camera_pose("left", {})[:3, :3]
    assert rot[:, 2] == pytest.approx([-1.0, 0.0, 0.0], abs=1e-9)
    assert rot[:, 1] == pytest.approx([0.0, 0.0, -1.0], abs=1e-9)
    assert rot[:, 0] == pytest.approx([0.0, 1.0, 0.0], abs=1e-9)  # u grows to the robot's right


def test_sim_camera_intrinsics():
    assert ICUB_SIM_CAMERA.fx == pytest.approx(257.34, abs=0.01)
    assert (ICUB_SIM_CAMERA.cx, ICUB_SIM_CAMERA.cy) == (160.0, 120.0)
    big = PinholeCamera.from_fovy(640, 480, 50.0)
    assert big.fx == pytest.approx(514.681, abs=0.001)


def numeric_jacobian(fun, q: dict[str, float], joints: list[str], h: float = 1e-6) -> np.ndarray:
    columns = []
    for j in joints:
        plus, minus = dict(q), dict(q)
        plus[j] = q.get(j, 0.0) + h
        minus[j] = q.get(j, 0.0) - h
        columns.append((fun(plus) - fun(minus)) / (2 * h))
    return np.stack(columns, axis=1)


def random_rigid(rng: np.random.Generator) -> np.ndarray:
    rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation * np.sign(np.linalg.det(rotation)), rng.normal(0, 0.1, 3)
    return pose


def test_float_frames_are_the_homogeneous_transforms():
    """kinematics.frames on floats against the same 4×4 products in numpy."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        a, b = random_rigid(rng), random_rigid(rng)
        fa, fb = frames.from_matrix(a), frames.from_matrix(b)
        p = rng.normal(size=3)
        np.testing.assert_array_equal(frames.to_matrix(fa), a)
        np.testing.assert_allclose(frames.to_matrix(frames.compose(fa, fb)), a @ b, atol=1e-15)
        np.testing.assert_allclose(frames.apply(fa, *p), a[:3, :3] @ p + a[:3, 3], atol=1e-15)
        inverse = a[:3, :3].T @ (p - a[:3, 3])
        np.testing.assert_allclose(frames.apply_inverse(fa, *p), inverse, atol=1e-15)
        np.testing.assert_array_equal(frames.inverse_rotation(fa), a[:3, :3].T)


def test_frames_are_the_products_of_the_dh_matrices():
    """The chain's closed-form DH step against H = Rz(θ)·Tz(d)·Tx(a)·Rx(α) as 4×4 products
    (θ = θ₀ + Σ c_j q_j), on the iCub chains and on random links: any α and offset, a link
    coupled to two joints, a random base and end."""
    rng = np.random.default_rng(6)
    links = tuple(
        DHLink(
            *rng.normal(0, 0.1, 2),
            *rng.uniform(-np.pi, np.pi, 2),
            -np.pi,
            np.pi,
            {"a/q0": 0.5, "a/q1": -1.5} if i == 3 else {f"a/q{i}": 1.0},
        )
        for i in range(6)
    )
    chains = [
        *MODEL.arms.values(),
        *MODEL.eyes.values(),
        Chain(links, random_rigid(rng), random_rigid(rng)),
    ]
    local = np.array([0.03, -0.02, 0.05])
    for chain in chains:
        for _ in range(5):
            q = {j: rng.uniform(-np.pi, np.pi) for j in chain.joints}
            pose = chain.pose(q)
            expected = [chain.base]
            for link in chain.links:
                theta = link.offset + sum(c * q[j] for j, c in link.coupling.items())
                expected.append(expected[-1] @ dh_transform(theta, link.d, link.a, link.alpha))
            np.testing.assert_allclose(pose.frames, np.array(expected), atol=1e-14)
            end = expected[-1] @ chain.end
            np.testing.assert_allclose(pose.end, end, atol=1e-14)
            np.testing.assert_allclose(
                pose.point(local), end[:3, :3] @ local + end[:3, 3], atol=1e-14
            )


#: px/rad, absolute (not relative to the Jacobian's size, so that it can fail). Entries reach
#: ~3600 px/rad with the marker 0.1 m from an eye; over 50 random poses, central differences
#: (h = 1e-6 rad) and the analytic Jacobian differed by at most 4e-7 px/rad.
PIXEL_JACOBIAN_TOLERANCE = 1e-6


@pytest.mark.parametrize(
    "chain", ["arm right", "arm left", "eye left", "eye right"], ids=lambda name: name
)
def test_points_of_every_intermediate_frame_and_their_jacobians(chain):
    """A point fixed in frame k (k = 0…N, not only the end): its position moves only with the
    joints of links before k, as ∂p/∂q of ``point_jacobian(frame=k)`` (central differences)."""
    kind, side = chain.split()
    chain_model = (MODEL.arms if kind == "arm" else MODEL.eyes)[side]
    outside = "head/eyes_vergence" if kind == "arm" else "right_arm/elbow"  # not in the chain
    joints = [*chain_model.joints, outside]
    local = np.array([0.03, -0.02, 0.05])  # m, off every axis so that each lever is non-zero
    rng = np.random.default_rng(4)
    for _ in range(5):
        q = random_pose(rng)
        pose = chain_model.pose(q)
        for k in range(len(chain_model.links) + 1):
            p = pose.point(local, frame=k)
            expected = pose.frames[k][:3, :3] @ local + pose.frames[k][:3, 3]
            np.testing.assert_allclose(p, expected, atol=1e-15)
            jac = pose.point_jacobian(p, joints, frame=k)
            num = numeric_jacobian(lambda x, k=k: chain_model.pose(x).point(local, k), q, joints)
            assert np.abs(jac - num).max() <= 1e-6, k
            moving = {j for link in chain_model.links[:k] for j in link.coupling}
            for column, j in enumerate(joints):
                if j not in moving:
                    assert np.all(jac[:, column] == 0.0) and np.abs(num[:, column]).max() < 1e-9
        assert np.abs(jac).max() > 0.01  # the last frame's point does move


@pytest.mark.parametrize("arm", ["right", "left"])
def test_marker_jacobian_matches_finite_differences(arm):
    rng = np.random.default_rng(1)
    joints = [
        "torso/torso_yaw",
        "torso/torso_roll",
        "torso/torso_pitch",
        *arm_joint_ids(arm),
        "head/neck_pitch",
    ]  # a joint outside the chain must give a zero column
    for _ in range(20):
        q = random_pose(rng)
        _, jac = MODEL.marker_jacobian(arm, q, joints)
        num = numeric_jacobian(lambda x: MODEL.marker_position(arm, x), q, joints)
        assert np.abs(jac - num).max() <= 1e-6
        assert np.all(jac[:, -1] == 0.0)


@pytest.mark.parametrize("eye", ["left", "right"])
def test_pixel_jacobian_of_marker_matches_finite_differences(eye):
    """Both the hand and the eye move; torso joints move both."""
    rng = np.random.default_rng(2)
    joints = [
        "torso/torso_yaw",
        "torso/torso_pitch",
        "right_arm/shoulder_roll",
        "right_arm/shoulder_yaw",
        "right_arm/elbow",
        "head/neck_pitch",
        "head/neck_yaw",
        "head/eyes_tilt",
        "head/eyes_version",
        "head/eyes_vergence",
    ]
    checked = 0
    while checked < 20:
        q = random_pose(rng)
        p, p_jac = MODEL.marker_jacobian("right", q, joints)
        if MODEL.to_camera(eye, q, p)[2] < 0.1:
            continue  # behind or too close to the camera: projection undefined
        pixel, jac = MODEL.pixel_jacobian(eye, ICUB_SIM_CAMERA, q, p, joints, p_jac)
        assert pixel == pytest.approx(MODEL.pixel(eye, ICUB_SIM_CAMERA, q, p))

        def project_marker(x):
            return MODEL.pixel(eye, ICUB_SIM_CAMERA, x, MODEL.marker_position("right", x))

        num = numeric_jacobian(project_marker, q, joints)
        assert np.abs(jac - num).max() <= PIXEL_JACOBIAN_TOLERANCE
        checked += 1


def test_pixel_jacobian_of_world_point_matches_finite_differences():
    rng = np.random.default_rng(3)
    joints = ["head/neck_pitch", "head/neck_yaw", "head/eyes_tilt", "torso/torso_yaw"]
    point = np.array([-0.35, 0.05, 0.1])
    q = rad(SEED_POSE)
    for _ in range(10):
        q = {k: v + rng.normal(0, 0.05) for k, v in rad(SEED_POSE).items()}
        _, jac = MODEL.pixel_jacobian("left", ICUB_SIM_CAMERA, q, point, joints)
        num = numeric_jacobian(lambda x: MODEL.pixel("left", ICUB_SIM_CAMERA, x, point), q, joints)
        assert np.abs(jac - num).max() <= PIXEL_JACOBIAN_TOLERANCE
