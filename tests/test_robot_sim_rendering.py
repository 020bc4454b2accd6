"""The eyes' renderer draws MuJoCo's own images, pixel for pixel (no bus)."""

from __future__ import annotations

import math
from dataclasses import replace

import mujoco
import numpy as np
import pytest

from kinematics import ICubModel, nominal_model
from robot_sim import mjcf
from robot_sim.discrepancy import PRESETS
from robot_sim.layout import JointLayout
from robot_sim.poses import REACHING_RANGES_DEG, SEED_START_POSE_DEG, radians
from robot_sim.rendering import EyeRenderer, flat_sky


class BothRenderers:
    """One model, its data, MuJoCo's renderer and the eyes' renderer."""

    def __init__(self, model: mujoco.MjModel, body: ICubModel, camera: mjcf.CameraSpec) -> None:
        self.model, self.body = model, body
        self.data = mujoco.MjData(model)
        self.layout = JointLayout(model, body)
        self.reference = mujoco.Renderer(model, camera.height, camera.width)
        self.eyes = EyeRenderer(model, camera.width, camera.height)
        self._object = int(model.body(mjcf.OBJECT_BODY).mocapid[0])

    def pose(self, motor: np.ndarray, object_at: np.ndarray) -> None:
        self.layout.set_positions(self.data, motor)
        self.data.mocap_pos[self._object] = object_at
        mujoco.mj_forward(self.model, self.data)

    def both(self, eye: str) -> tuple[np.ndarray, np.ndarray]:
        self.reference.update_scene(self.data, camera=mjcf.CAMERAS[eye])
        return self.reference.render(), self.eyes.render(self.data, eye).copy()

    def close(self) -> None:
        self.eyes.close()
        self.reference.close()


def renderers(body: ICubModel | None = None, camera: mjcf.CameraSpec | None = None):
    body = body or nominal_model()
    camera = camera or mjcf.CameraSpec()
    return BothRenderers(mjcf.build_model(body, camera), body, camera)


def random_poses(r: BothRenderers, n: int, seed: int):
    """(motor angles, object position): every other one uniform over every hinge's range,
    the rest reaching poses with the head around the hand, the object near it."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        if k % 2:
            motor = r.layout.decoupling @ rng.uniform(r.layout.hinge_lower, r.layout.hinge_upper)
        else:
            q = radians(SEED_START_POSE_DEG)
            q.update(
                {j: math.radians(rng.uniform(*span)) for j, span in REACHING_RANGES_DEG.items()}
            )
            motor = r.layout.motor_vector(q)
        yield motor, np.array([-0.30, 0.05, 0.10]) + rng.uniform(-0.15, 0.15, 3)


def assert_same_images(r: BothRenderers, poses) -> list[int]:
    """Every pose's images equal in both eyes; returns the geoms the eyes' renderer drew."""
    drawn = []
    for i, (motor, object_at) in enumerate(poses):
        r.pose(motor, object_at)
        for eye in mjcf.CAMERAS:
            reference, image = r.both(eye)
            differing = np.count_nonzero((reference != image).any(axis=2))
            assert differing == 0, f"pose {i}, {eye} eye: {differing} pixels differ"
            drawn.append(r.eyes.drawn)
    return drawn


@pytest.fixture(scope="module")
def nominal():
    r = renderers()
    yield r
    r.close()


def test_the_images_are_mujocos_own_over_random_poses_drawing_a_fraction_of_the_geoms(nominal):
    drawn = assert_same_images(nominal, random_poses(nominal, 120, seed=0))
    nominal.reference.update_scene(nominal.data, camera=mjcf.CAMERAS["left"])
    every = nominal.reference.scene.ngeom
    assert nominal.eyes.fills_sky
    assert max(drawn) < every  # geoms are left out in every view
    assert np.median(drawn) < every / 2


def test_at_the_start_pose_the_hand_marker_and_object_are_drawn_and_the_skull_is_not(nominal):
    start = nominal.layout.motor_vector(radians(SEED_START_POSE_DEG))
    assert_same_images(nominal, [(start, np.array([-0.30, 0.04, 0.10]))])
    for eye in mjcf.CAMERAS:
        camera = nominal.model.camera(mjcf.CAMERAS[eye]).id
        outside = nominal.eyes._outside(nominal.data, camera)
        names = {nominal.model.geom(g).name for g in np.flatnonzero(~outside)}
        assert {"floor", "right_hand", "right_marker", "object"} <= names
        assert "left_marker" not in names  # the left hand hangs beside the body
        skull = nominal.model.body_geomadr[nominal.model.body("head/eyes_tilt").id]
        assert outside[skull]


def test_the_sky_is_the_skybox_texture_and_fills_the_background(nominal):
    expected = tuple(round(255 * c) for c in mjcf.BACKGROUND_RGB)
    assert flat_sky(nominal.model) == expected
    look_up = nominal.layout.motor_vector({"head/neck_pitch": math.radians(25.0)})
    nominal.pose(look_up, np.array([5.0, 5.0, 5.0]))
    reference, image = nominal.both("left")
    sky = (image == expected).all(axis=2)
    assert sky.mean() > 0.2
    assert np.array_equal(reference, image)


def test_a_hidden_marker_stays_hidden(nominal):
    marker = nominal.model.geom(mjcf.MARKERS["right"]).id
    start = nominal.layout.motor_vector(radians(SEED_START_POSE_DEG))
    nominal.model.geom_group[marker] = mjcf.HIDDEN_GROUP
    try:
        assert_same_images(nominal, [(start, np.array([-0.30, 0.04, 0.10]))])
        nominal.pose(start, np.array([-0.30, 0.04, 0.10]))
        nominal.eyes.render(nominal.data, "left")
        assert nominal.model.geom_group[marker] == mjcf.HIDDEN_GROUP  # restored after culling
    finally:
        nominal.model.geom_group[marker] = mjcf.TARGET_GROUP


@pytest.mark.parametrize("size", ["640x480"])
def test_the_images_are_mujocos_own_at_another_size_and_body(size):
    body = replace(PRESETS["real-robot"], seed=4).apply(nominal_model())
    r = renderers(body, mjcf.CameraSpec.named(size))
    try:
        assert_same_images(r, random_poses(r, 20, seed=1))
    finally:
        r.close()


def dark_or_transparent(colour: tuple[float, float, float, float]) -> BothRenderers:
    body = nominal_model()
    camera = mjcf.CameraSpec()
    model = mjcf.build_model(body, camera)
    model.geom_rgba[model.geom(mjcf.OBJECT_GEOM).id] = colour
    return BothRenderers(model, body, camera)


@pytest.mark.parametrize("colour", [(0.1, 0.0, 0.9, 1.0), (0.1, 0.6, 0.9, 0.5)])
def test_with_a_geom_that_can_be_black_or_let_the_sky_through_the_skybox_is_drawn(colour):
    r = dark_or_transparent(colour)
    try:
        assert not r.eyes.fills_sky
        assert_same_images(r, random_poses(r, 10, seed=2))
    finally:
        r.close()


def test_with_a_shadow_casting_light_every_geom_is_drawn():
    body, camera = nominal_model(), mjcf.CameraSpec()
    model = mjcf.build_model(body, camera)
    as_built = EyeRenderer(model, camera.width, camera.height)
    assert as_built.culls  # the model as it is
    as_built.close()
    model.light_castshadow[:] = 1  # a geom behind the eye could now shadow what it sees
    model.vis.quality.shadowsize = max(model.vis.quality.shadowsize, 1024)
    r = BothRenderers(model, body, camera)
    try:
        assert not r.eyes.culls
        r.pose(r.layout.motor_vector({}), np.array([-0.30, 0.05, 0.10]))
        r.eyes.render(r.data, "left")
        r.reference.update_scene(r.data, camera=mjcf.CAMERAS["left"])
        assert r.eyes.drawn == r.reference.scene.ngeom
    finally:
        r.close()


def test_seen_from_below_the_floor_is_drawn_with_the_skybox_behind_it(nominal):
    floor = nominal.model.geom("floor").id
    saved = nominal.model.geom_pos[floor].copy()
    nominal.model.geom_pos[floor] = (0.0, 0.0, 1.0)  # above the head: seen from behind
    try:
        look_up = nominal.layout.motor_vector({"head/neck_pitch": math.radians(25.0)})
        assert_same_images(nominal, [(look_up, np.array([5.0, 5.0, 5.0]))])
        camera = nominal.model.camera(mjcf.CAMERAS["left"]).id
        assert nominal.eyes._behind_a_plane(nominal.data, camera)
    finally:
        nominal.model.geom_pos[floor] = saved
