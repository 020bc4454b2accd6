"""The simulated body: MuJoCo model vs DH tables, discrepancy, rendering (no bus)."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import mujoco
import numpy as np
import pytest

from kinematics import ICubModel, nominal_model
from kinematics.camera import ICUB_SIM_CAMERA, PinholeCamera
from robot_sim import discrepancy, mjcf
from robot_sim.discrepancy import PRESETS, Discrepancy
from robot_sim.layout import JointLayout
from robot_sim.poses import REACHING_RANGES_DEG, SEED_START_POSE_DEG, radians

#: The seed authors' HSV thresholds of the hand marker (OpenCV units).
MARKER_HSV = ((15, 101, 144), (34, 231, 255))


def random_hinge_pose(
    mj: mujoco.MjModel, layout: JointLayout, rng: np.random.Generator
) -> np.ndarray:
    """Motor angles whose hinge angles are uniform within every hinge's limits."""
    hinges = rng.uniform(layout.hinge_lower, layout.hinge_upper)
    return layout.decoupling @ hinges


def body_model(name: str, seed: int = 0) -> ICubModel:
    return replace(PRESETS[name], seed=seed).apply(nominal_model())


@pytest.mark.parametrize("preset", ["none", "small", "real-robot"])
def test_mujoco_fk_equals_dh_fk(preset):
    body = body_model(preset, seed=7)
    mj = mjcf.build_model(body)
    data = mujoco.MjData(mj)
    layout = JointLayout(mj, body)
    rng = np.random.default_rng(0)
    markers = {arm: mj.geom(name).id for arm, name in mjcf.MARKERS.items()}
    palms = {arm: mj.body(name).id for arm, name in mjcf.PALMS.items()}
    worst = 0.0
    for _ in range(100):
        motor = random_hinge_pose(mj, layout, rng)
        layout.set_positions(data, motor)
        mujoco.mj_kinematics(mj, data)
        mujoco.mj_camlight(mj, data)
        q = layout.as_mapping(motor)
        for arm in ("right", "left"):
            palm = body.palm_pose(arm, q)
            worst = max(
                worst,
                np.abs(data.geom_xpos[markers[arm]] - body.marker_position(arm, q)).max(),
                np.abs(data.xpos[palms[arm]] - palm[:3, 3]).max(),
                np.abs(data.xmat[palms[arm]].reshape(3, 3) - palm[:3, :3]).max(),
            )
        for eye, name in mjcf.CAMERAS.items():
            cam = mj.camera(name).id
            pose = body.camera_pose(eye, q)
            # MuJoCo cameras look along −z with +y up: the iKin camera frame is that · Rx(π).
            rotation = data.cam_xmat[cam].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
            worst = max(
                worst,
                np.abs(data.cam_xpos[cam] - pose[:3, 3]).max(),
                np.abs(rotation - pose[:3, :3]).max(),
            )
    assert worst <= 1e-9


def test_hinge_ranges_are_the_link_limits_and_names_are_joint_ids():
    body = nominal_model()
    mj = mjcf.build_model(body)
    links = {link.name: link for chain in body.arms.values() for link in chain.links}
    links.update({link.name: link for link in body.eyes["left"].links[:7]})
    for j in range(mj.njnt):
        name = mj.joint(j).name
        if name in mjcf.EYE_PANS.values():
            link = body.eyes["left" if "left" in name else "right"].links[7]
        else:
            link = links[name]
        np.testing.assert_allclose(mj.jnt_range[j], (link.min_angle, link.max_angle))
    assert mj.nu == mj.njnt == 23


def test_camera_intrinsics_match_the_icub_simulator():
    assert mjcf.CameraSpec().pinhole == ICUB_SIM_CAMERA
    assert ICUB_SIM_CAMERA.fx == pytest.approx(257.34, abs=0.01)
    big = mjcf.CameraSpec.named("640x480").pinhole
    assert (big.fx, big.cx, big.cy) == (pytest.approx(514.681, abs=1e-3), 320.0, 240.0)
    mj = mjcf.build_model(nominal_model(), mjcf.CameraSpec.named("640x480"))
    assert mj.cam_fovy[mj.camera(mjcf.CAMERAS["left"]).id] == pytest.approx(50.0)
    with pytest.raises(ValueError, match="800x600"):
        mjcf.CameraSpec.named("800x600")


def test_no_light_casts_shadows():
    """Shadows cost 2.5× the render time (the headlight never casts any)."""
    mj = mjcf.build_model(nominal_model())
    assert mj.nlight >= 1
    assert not mj.light_castshadow.any()
    assert mj.vis.quality.shadowsize == 0


def test_eye_pans_follow_version_and_vergence():
    body = nominal_model()
    mj = mjcf.build_model(body)
    layout = JointLayout(mj, body)
    data = mujoco.MjData(mj)
    layout.set_pose(mj, data, {"head/eyes_version": 0.2, "head/eyes_vergence": 0.3})
    pan = {eye: data.qpos[mj.joint(name).qposadr[0]] for eye, name in mjcf.EYE_PANS.items()}
    assert pan["left"] == pytest.approx(0.2 + 0.15)
    assert pan["right"] == pytest.approx(0.2 - 0.15)
    motor = layout.as_mapping(layout.positions(data))
    assert motor["head/eyes_version"] == pytest.approx(0.2)
    assert motor["head/eyes_vergence"] == pytest.approx(0.3)


# --- discrepancy ---------------------------------------------------------------------------


def test_discrepancy_shares_the_shared_links():
    nominal = nominal_model()
    body = body_model("real-robot", seed=3)
    chains = [*body.arms.values(), *body.eyes.values()]
    for chain in chains:
        assert chain.links[:2] == body.arms["right"].links[:2]
    assert body.eyes["left"].links[:6] == body.eyes["right"].links[:6]
    # Link 6 holds half the baseline: both eyes move by the same error, the baseline stays.
    d6 = {eye: body.eyes[eye].links[6].d - nominal.eyes[eye].links[6].d for eye in body.eyes}
    assert d6["left"] == pytest.approx(d6["right"], abs=1e-15) and d6["left"] != 0.0
    # The torso_yaw encoder error is one number, in every chain that hangs from the joint.
    yaw_errors = {
        round(chain.links[2].offset - ref.links[2].offset, 15)
        for chain, ref in zip(chains, [*nominal.arms.values(), *nominal.eyes.values()], strict=True)
    }
    assert len(yaw_errors) == 1 and next(iter(yaw_errors)) != 0.0
    # The version error turns both pans; the vergence zero is calibrated (no relative error).
    pan_error = {
        eye: body.eyes[eye].links[7].offset - nominal.eyes[eye].links[7].offset
        for eye in ("left", "right")
    }
    assert pan_error["left"] == pytest.approx(pan_error["right"], abs=1e-15)
    assert pan_error["left"] != 0.0
    # Zero lengths stay zero (structure), non-zero ones move.
    for got, ref in zip(body.arms["right"].links, nominal.arms["right"].links, strict=True):
        assert (got.a == 0.0) == (ref.a == 0.0) and (got.d == 0.0) == (ref.d == 0.0)
    assert body.arms["right"].links[5].d != nominal.arms["right"].links[5].d


def test_discrepancy_keeps_the_stereo_pair_calibrated():
    """The eyes' relative pose errs only by the small per-eye ``stereo_rotation``."""
    q = radians(SEED_START_POSE_DEG)
    for seed in range(5):
        body = body_model("real-robot", seed=seed)
        nominal = nominal_model()
        relative = {
            name: np.linalg.inv(m.camera_pose("left", q)) @ m.camera_pose("right", q)
            for name, m in (("body", body), ("nominal", nominal))
        }
        baseline = np.linalg.norm(relative["body"][:3, 3]) - np.linalg.norm(
            relative["nominal"][:3, 3]
        )
        assert abs(baseline) < 1e-4
        turn = relative["body"][:3, :3] @ relative["nominal"][:3, :3].T
        angle = np.degrees(np.arccos(np.clip((np.trace(turn) - 1) / 2, -1, 1)))
        assert 0.0 < angle < 0.3  # σ 0.05° per eye and axis


def test_discrepancy_is_seeded_and_zero_by_default():
    nominal = nominal_model()
    assert Discrepancy().apply(nominal) is nominal
    a, b, c = (body_model("small", s) for s in (1, 1, 2))
    q = radians(SEED_START_POSE_DEG)
    assert np.array_equal(a.marker_position("right", q), b.marker_position("right", q))
    assert not np.array_equal(a.marker_position("right", q), c.marker_position("right", q))
    assert not np.array_equal(a.camera_mount["left"], nominal.camera_mount["left"])


def test_preset_hand_errors_are_as_documented():
    small = discrepancy.hand_error(PRESETS["small"], samples=300)
    real = discrepancy.hand_error(PRESETS["real-robot"], samples=300)
    assert 0.002 < small[0] < 0.006
    assert 0.010 < real[0] < 0.020  # the iCub's 1–2 cm at the hand


def test_discrepancy_toml_and_errors(tmp_path):
    path = tmp_path / "body.toml"
    path.write_text(
        '[discrepancy]\npreset = "small"\nlink_length_mm = 4.0\njoint_offset_deg = 2\nseed = 9\n'
    )
    loaded = discrepancy.load(str(path))
    assert loaded.link_length == pytest.approx(0.004)
    assert loaded.joint_offset == pytest.approx(math.radians(2.0))
    assert loaded.marker_offset == PRESETS["small"].marker_offset
    assert loaded.seed == 9
    assert discrepancy.load(str(path), seed=4).seed == 4
    assert discrepancy.load("real-robot") == PRESETS["real-robot"]
    path.write_text("link_lenght_mm = 4.0\n")
    with pytest.raises(ValueError, match="link_lenght_mm"):
        discrepancy.load(str(path))
    path.write_text("link_length_mm = -1.0\n")
    with pytest.raises(ValueError, match="link_length"):
        discrepancy.load(str(path))
    with pytest.raises(ValueError, match="huge"):
        discrepancy.load("huge")


# --- rendering -----------------------------------------------------------------------------


class EyeRenderer:
    """Renders both eyes of a model at a pose, in colour or as geom-id segmentation."""

    def __init__(self, body: ICubModel) -> None:
        self.body = body
        self.mj = mjcf.build_model(body)
        self.data = mujoco.MjData(self.mj)
        self.layout = JointLayout(self.mj, body)
        self.renderer = mujoco.Renderer(self.mj, 240, 320)
        self.camera: PinholeCamera = mjcf.CameraSpec().pinhole

    def pose(self, q: dict[str, float], object_at=(5.0, 5.0, 5.0)) -> None:
        self.layout.set_positions(self.data, self.layout.motor_vector(q))
        self.data.mocap_pos[self.mj.body(mjcf.OBJECT_BODY).mocapid[0]] = object_at
        mujoco.mj_forward(self.mj, self.data)

    def render(self, eye: str, hide_body: bool = False, segment: bool = False) -> np.ndarray:
        option = mujoco.MjvOption()
        if hide_body:
            option.geomgroup[mjcf.BODY_GROUP] = 0
        if segment:
            self.renderer.enable_segmentation_rendering()
        self.renderer.update_scene(self.data, camera=mjcf.CAMERAS[eye], scene_option=option)
        image = self.renderer.render()
        self.renderer.disable_segmentation_rendering()
        return image[:, :, 0] if segment else image

    def close(self) -> None:
        self.renderer.close()


@pytest.fixture(scope="module")
def eyes():
    r = EyeRenderer(nominal_model())
    yield r
    r.close()


def yellow_mask(image: np.ndarray) -> np.ndarray:
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    return cv2.inRange(hsv, np.array(MARKER_HSV[0]), np.array(MARKER_HSV[1])) > 0


def test_right_marker_is_yellow_where_kinematics_projects_it_at_the_start_pose(eyes):
    q = radians(SEED_START_POSE_DEG)
    eyes.pose(q)
    marker = nominal_model().marker_position("right", q)
    np.testing.assert_allclose(marker, (-0.3256, 0.1005, 0.0506), atol=1e-4)
    expected_uv = {"left": (165.5, 122.2), "right": (114.4, 122.2)}
    for eye in ("left", "right"):
        u, v = nominal_model().pixel(eye, eyes.camera, q, marker)
        assert (u, v) == pytest.approx(expected_uv[eye], abs=0.1)
        # Pixel (i, j) covers [i, i+1) × [j, j+1) of K's continuous coordinates.
        col, row = math.floor(u), math.floor(v)
        yellow = yellow_mask(eyes.render(eye))
        assert yellow[row - 3 : row + 4, col - 3 : col + 4].all()
        # The marker's image is centred on the projection and as large as the sphere's.
        marker_id = eyes.mj.geom(mjcf.MARKERS["right"]).id
        rows, cols = np.nonzero(eyes.render(eye, segment=True) == marker_id)
        assert (cols.mean() + 0.5, rows.mean() + 0.5) == pytest.approx((u, v), abs=0.15)
        depth = nominal_model().to_camera(eye, q, marker)[2]
        radius_px = eyes.camera.fx * mjcf.MARKER_RADIUS / depth
        assert len(rows) == pytest.approx(math.pi * radius_px**2, rel=0.1)
        # Most of it (all but the shaded rim) passes the authors' yellow thresholds.
        assert np.count_nonzero(yellow) > 0.6 * len(rows)


def mirrored(q: dict[str, float]) -> dict[str, float]:
    """The mirror image of a pose through the sagittal plane: the right arm's angles on the
    left arm (the iCub's arms are mirror chains), yaws and rolls of torso and neck negated."""
    flipped = {"torso/torso_yaw", "torso/torso_roll", "head/neck_yaw", "head/neck_roll"}
    out = {j: -x if j in flipped else x for j, x in q.items() if not j.startswith("right_arm/")}
    arm = {
        j.replace("right_arm/", "left_arm/"): x for j, x in q.items() if j.startswith("right_arm/")
    }
    return out | arm


def test_left_marker_is_magenta_where_kinematics_projects_it_in_the_mirrored_start_pose(eyes):
    """The seed's start pose mirrored: the head looks at the left hand. Its marker renders
    magenta (H 150–155 of OpenCV's 180) where the kinematics projects it: no pixel of it is in
    the yellow marker's window, so vision cannot take one hand for the other."""
    q = mirrored(radians(SEED_START_POSE_DEG))
    eyes.pose(q)
    marker = nominal_model().marker_position("left", q)
    np.testing.assert_allclose(marker, (-0.3256, -0.1005, 0.0506), atol=1e-4)
    marker_id = eyes.mj.geom(mjcf.MARKERS["left"]).id
    for eye in ("left", "right"):
        u, v = nominal_model().pixel(eye, eyes.camera, q, marker)
        hsv = cv2.cvtColor(eyes.render(eye), cv2.COLOR_RGB2HSV)
        rows, cols = np.nonzero(eyes.render(eye, segment=True) == marker_id)
        assert (cols.mean() + 0.5, rows.mean() + 0.5) == pytest.approx((u, v), abs=0.15)
        depth = nominal_model().to_camera(eye, q, marker)[2]
        assert len(rows) == pytest.approx(
            math.pi * (eyes.camera.fx * mjcf.MARKER_RADIUS / depth) ** 2, rel=0.1
        )
        hue, saturation = hsv[rows, cols, 0], hsv[rows, cols, 1]
        assert hue.min() >= 148 and hue.max() <= 157, (eye, hue.min(), hue.max())
        assert saturation.min() >= 180, eye
        assert not (yellow_mask(eyes.render(eye))[rows, cols]).any(), eye


def test_arm_links_never_hide_the_marker_over_reaching_poses(eyes):
    """Over the seed's reaching joints and head poses that see the marker, no pixel of the
    marker's image belongs to the robot's body (a partly hidden marker biases stereo)."""
    nominal = nominal_model()
    rng = np.random.default_rng(5)
    marker_id = eyes.mj.geom(mjcf.MARKERS["right"]).id
    views = 0
    while views < 60:
        q = radians(SEED_START_POSE_DEG)
        q.update(
            {j: math.radians(rng.uniform(lo, hi)) for j, (lo, hi) in REACHING_RANGES_DEG.items()}
        )
        p = nominal.marker_position("right", q)
        pixels = [nominal.pixel(e, eyes.camera, q, p) for e in ("left", "right")]
        depths = [nominal.to_camera(e, q, p)[2] for e in ("left", "right")]
        if min(depths) < 0.1 or not all(20 < u < 300 and 20 < v < 220 for u, v in pixels):
            continue
        eyes.pose(q)
        for eye in ("left", "right"):
            alone = np.count_nonzero(eyes.render(eye, hide_body=True, segment=True) == marker_id)
            seen = np.count_nonzero(eyes.render(eye, segment=True) == marker_id)
            assert seen == alone > 0, f"{eye} eye, pose {q}"
            views += 1
