"""The vision pipeline on images MuJoCo renders of the simulator's robot (no bus).

Truth is MuJoCo's own: the marker geom's and the object's world positions (the root frame),
and for pixels the projection of those through the nominal cameras (zero discrepancy).
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from components.history import JointHistory
from components.vision.detection import (
    AUTHORS_HAND,
    AUTHORS_OBJECT,
    SIM_HAND,
    SIM_HAND_LEFT,
    SIM_OBJECT,
    colour_mask,
    detect,
    detect_all,
    is_whole,
    to_hsv,
)
from components.vision.observe import Observer
from components.vision.sync import ImagePair
from kinematics import nominal_model
from kinematics.camera import ICUB_SIM_CAMERA
from protocols.joints import PARTS
from protocols.messages import JointState
from robot_sim.mjcf import CameraSpec
from support.evaluation import (
    BOTH_HANDS,
    Scene,
    TruthRenderer,
    errors,
    sample_clear_scene,
    sample_scene,
)

MODEL = nominal_model()


@pytest.fixture(scope="module")
def renderer():
    r = TruthRenderer(MODEL)
    yield r
    r.close()


def observe(renderer: TruthRenderer, scene: Scene, q_vision=None, targets=(SIM_HAND, SIM_OBJECT)):
    renderer.pose(scene)
    images = renderer.images()
    observer = Observer(MODEL, targets)
    seen = observer.observe(ImagePair(0.0, images["left"], images["right"]), q_vision or scene.q)
    return {name: s.observation for name, s in seen.items()}, renderer.truth()


def assert_sweep_meets_the_accuracy_figures(renderer: TruthRenderer, scenes: int, seed: int):
    """``scenes`` clear poses: every target triangulated, 3-D error median ≤ 3 mm and p95
    ≤ 6 mm, pixel error median ≤ 1 px (against the projection through the renderer's own
    intrinsics, which the Images carry)."""
    rng = np.random.default_rng(seed)
    camera = renderer.spec.pinhole
    errors_3d: dict[str, list[float]] = {"hand": [], "object": []}
    errors_px: dict[str, list[float]] = {"hand": [], "object": []}
    for _ in range(scenes):
        scene, _ = sample_clear_scene(rng, renderer, MODEL)
        observations, truth = observe(renderer, scene)
        for name, error in errors(observations, truth, MODEL, camera, scene.q).items():
            assert error.xyz is not None, f"{name}: no 3-D point"
            errors_3d[name].append(error.xyz)
            errors_px[name] += error.pixel.values()
    for name in ("hand", "object"):
        e3, px = np.array(errors_3d[name]), np.array(errors_px[name])
        assert np.median(e3) <= 3e-3 and np.percentile(e3, 95) <= 6e-3, (name, e3)
        assert np.median(px) <= 1.0, (name, px)


def test_sweep_of_poses_meets_the_accuracy_figures(renderer):
    assert_sweep_meets_the_accuracy_figures(renderer, 30, seed=11)


def test_the_windowed_search_finds_exactly_the_full_image_blobs_on_renders(renderer):
    """On renders of every kind of scene (targets whole, partly hidden by links or one
    another, cut by the image border or out of view; both hands in view), at both camera
    sizes: :func:`detect_all` gives the full-image pipeline's blobs, bit for bit, for the
    simulator's targets and the authors' thresholds."""
    targets = (SIM_HAND, SIM_HAND_LEFT, SIM_OBJECT, AUTHORS_HAND, AUTHORS_OBJECT)
    rng = np.random.default_rng(17)
    camera = renderer.spec.pinhole
    scenes = [sample_scene(rng, MODEL, camera, margin=-30.0) for _ in range(24)]
    scenes += [sample_clear_scene(rng, renderer, MODEL, **BOTH_HANDS)[0] for _ in range(4)]
    big = TruthRenderer(MODEL, CameraSpec.named("640x480"))
    seen = clipped = 0
    try:
        for scene in scenes:
            for r in (renderer, big):
                r.pose(scene)
                for image in r.images().values():
                    rgb = image.array()
                    expected = [detect(to_hsv(rgb), target) for target in targets]
                    assert detect_all(rgb, targets) == expected
                    seen += sum(blob is not None for blob in expected)
                    clipped += sum(blob is not None and blob.clipped for blob in expected)
    finally:
        big.close()
    assert seen > 300 and clipped > 10


def test_at_640x480_the_intrinsics_come_from_the_images():
    """The same figures with both eyes rendering 640×480 (f and the principal point twice the
    default's): the pipeline takes K from each Image, not from the simulator's default."""
    renderer = TruthRenderer(MODEL, CameraSpec.named("640x480"))
    try:
        assert renderer.images()["left"].K[0] == pytest.approx(2 * ICUB_SIM_CAMERA.fx)
        assert_sweep_meets_the_accuracy_figures(renderer, 10, seed=12)
    finally:
        renderer.close()


def test_both_hands_in_view_each_marker_is_reported_on_its_own_target(renderer):
    """Both arms reach in front of the eyes with the object: ``hand`` (vision/hand) is the right
    marker and ``hand_left`` (vision/hand_left) the left one, against the projections of
    MuJoCo's marker positions. In most scenes the left marker is nearer the eyes (its blob the
    larger): had it the right one's colour, ``hand`` would then be the left marker."""
    rng = np.random.default_rng(3)
    camera = renderer.spec.pinhole
    names = ("hand", "hand_left", "object")
    errors_3d: dict[str, list[float]] = {name: [] for name in names}
    left_nearer = 0
    for _ in range(8):
        scene, _ = sample_clear_scene(rng, renderer, MODEL, **BOTH_HANDS)
        observations, truth = observe(
            renderer, scene, targets=(SIM_HAND, SIM_HAND_LEFT, SIM_OBJECT)
        )
        depth = {n: MODEL.to_camera("left", scene.q, truth[n])[2] for n in ("hand", "hand_left")}
        left_nearer += depth["hand_left"] < depth["hand"]
        for name, error in errors(observations, truth, MODEL, camera, scene.q).items():
            assert None not in error.pixel.values(), (name, "not seen")
            assert max(error.pixel.values()) <= 0.5, (name, error)
            errors_3d[name].append(error.xyz)
    assert left_nearer >= 3
    for name in names:
        e3 = np.array(errors_3d[name])
        assert np.median(e3) <= 3e-3 and e3.max() <= 6e-3, (name, e3)


def behind_the_marker(renderer: TruthRenderer, sideways: float) -> Scene:
    """A clear scene with the object moved 6 cm behind the hand marker on the left eye's ray,
    then ``sideways`` (m) along the eye's x axis."""
    rng = np.random.default_rng(5)
    scene, _ = sample_clear_scene(rng, renderer, MODEL, margin=40.0)
    marker = renderer.truth()["hand"]
    pose = MODEL.camera_pose("left", scene.q)
    ray = (marker - pose[:3, 3]) / np.linalg.norm(marker - pose[:3, 3])
    return Scene(scene.q, marker + 0.06 * ray + sideways * pose[:3, 0])


def test_an_object_partly_hidden_behind_the_marker_gives_no_xyz(renderer):
    """The object 6 cm behind the hand marker on the left eye's ray: the marker hides a
    third of it, its blobs are not whole (``clipped``), no 3-D point; slid sideways out of
    the marker's shadow it is whole again and triangulated."""
    for sideways, hidden in ((0.01, True), (0.045, False)):
        scene = behind_the_marker(renderer, sideways)
        obj = scene.object_position
        renderer.pose(Scene(scene.q, obj))
        fractions = renderer.visible_fraction(renderer.spec.pinhole, scene.q, MODEL)
        assert (min(fractions["object"].values()) < 0.8) == hidden
        observations, truth = observe(renderer, Scene(scene.q, obj))
        seen = observations["object"]
        assert seen.left.visible and seen.right.visible
        assert seen.left.clipped == hidden and seen.right.clipped == hidden
        if hidden:
            assert seen.xyz is None
        else:
            assert np.linalg.norm(np.array(seen.xyz) - truth["object"]) < 3e-3
        hand = observations["hand"]
        assert np.linalg.norm(np.array(hand.xyz) - truth["hand"]) < 3e-3


def test_an_object_a_tenth_hidden_behind_the_marker_gives_no_biased_xyz(renderer):
    """Between the two cases above, the marker hides a tenth of the object in the left eye:
    the blob still fills its enclosing circle (fill > 0.75), but its centroid is ~1 px off,
    which put the 3-D point 15 mm off before the silhouette and size checks."""
    scene = behind_the_marker(renderer, 0.03)
    renderer.pose(scene)
    fractions = renderer.visible_fraction(renderer.spec.pinhole, scene.q, MODEL)
    assert 0.85 <= min(fractions["object"].values()) <= 0.91, fractions
    observations, truth = observe(renderer, scene)
    seen = observations["object"]
    assert seen.left.visible and seen.right.visible
    if seen.xyz is not None:
        assert np.linalg.norm(np.array(seen.xyz) - truth["object"]) <= 6e-3
    hand = observations["hand"]
    assert np.linalg.norm(np.array(hand.xyz) - truth["hand"]) < 3e-3


def test_a_ball_smaller_in_one_eye_gives_no_xyz_and_that_eye_is_clipped(renderer):
    """The object's rim (one pixel) painted grey in the right image: a round, centred blob,
    whole by its silhouette, but 1 px smaller in radius than the left eye's view of the same
    ball implies at the triangulated distance (|ln(R_l/R_r)| > 0.025)."""
    scene, _ = sample_clear_scene(np.random.default_rng(13), renderer, MODEL, margin=40.0)
    images = renderer.images()
    observer = Observer(MODEL, [SIM_OBJECT])
    whole = observer.observe(ImagePair(0.0, images["left"], images["right"]), scene.q)["object"]
    assert whole.observation.xyz is not None and whole.size_mismatch < 0.01
    rgb = images["right"].array().copy()
    mask = colour_mask(to_hsv(rgb), SIM_OBJECT.ranges)
    rgb[(mask > 0) & (cv2.erode(mask, np.ones((3, 3), np.uint8)) == 0)] = (128, 128, 128)
    right = replace(images["right"], data=rgb.tobytes())
    smaller = observer.observe(ImagePair(0.0, images["left"], right), scene.q)["object"]
    blob = smaller.blobs["right"]
    assert is_whole(blob, SIM_OBJECT), blob  # the silhouette alone cannot tell
    assert smaller.size_mismatch > 0.025 and smaller.observation.xyz is None
    assert smaller.observation.right.clipped and not smaller.observation.left.clipped
    assert observer.size_mismatches == 1


def u_extent(camera, centre: np.ndarray, radius: float) -> tuple[float, float]:
    """The image columns between which a ball (camera frame, m) appears: its tangent planes
    through the camera's y axis, at azimuths φ ± asin(R / √(X² + Z²))."""
    x, _, z = centre
    azimuth, half = np.arctan2(x, z), np.arcsin(radius / np.hypot(x, z))
    return tuple(camera.cx + camera.fx * np.tan(azimuth + s * half) for s in (-1.0, 1.0))


def test_targets_leaving_an_image_are_not_visible_and_have_no_xyz(renderer):
    """Slide the object to the robot's left, 0.25 m ahead of the left eye: it leaves the right
    image first (that eye looks from 68 mm further right, parallel: no vergence), then the left
    one."""
    rng = np.random.default_rng(5)
    camera = renderer.spec.pinhole
    q = sample_scene(rng, MODEL, camera).q | {"head/eyes_vergence": 0.0}
    scene = Scene(q, np.zeros(3))
    pose = MODEL.camera_pose("left", scene.q)
    seen_cases = set()
    for x in np.arange(-0.03, -0.25, -0.004):
        obj = pose[:3, :3] @ np.array([x, 0.0, 0.25]) + pose[:3, 3]
        observations, _ = observe(renderer, Scene(scene.q, obj))
        obs = observations["object"]
        for eye, det in (("left", obs.left), ("right", obs.right)):
            lo, hi = u_extent(camera, MODEL.to_camera(eye, scene.q, obj), 0.025)
            if lo > 2.0:
                case = "inside"
                assert det.visible and not det.clipped
            elif hi < -1.0:
                case = "gone"
                assert not det.visible and det.u is None
            elif lo < -1.0 and hi > 4.0:
                case = "partly"
                assert not det.visible or det.clipped
            else:
                continue  # within a pixel of the border: either answer is right
            seen_cases.add(case)
            if case != "inside":
                assert obs.xyz is None
        if obs.left.visible and not obs.left.clipped and not obs.right.visible:
            seen_cases.add("left eye only")
    assert seen_cases == {"inside", "partly", "gone", "left eye only"}


def test_head_moving_at_10_deg_per_s_uses_the_encoders_at_image_time(renderer):
    """An image taken at t = 1/30 s while the neck yaws at 10 deg/s, processed when states
    up to t = 0.1 s have arrived (every 10 ms, none at t): the history gives the pose at t;
    the latest state would put the target 0.67° off."""
    rng = np.random.default_rng(8)
    scene = sample_scene(rng, MODEL, renderer.spec.pinhole, margin=40.0)
    speed = np.radians(10.0)
    t_image = 1.0 / 30.0

    def q_at(t: float) -> dict[str, float]:
        return scene.q | {"head/neck_yaw": scene.q["head/neck_yaw"] + speed * (t - t_image)}

    history = JointHistory(["torso", "head"])
    for t in np.arange(0.0, 0.105, 0.01):
        q = q_at(t)
        for part in ("torso", "head"):
            names = list(PARTS[part])
            position = [q.get(f"{part}/{n}", 0.0) for n in names]
            velocity = [speed if f"{part}/{n}" == "head/neck_yaw" else 0.0 for n in names]
            history.add(part, JointState(t, 0, names, position, velocity))
    now = Scene(q_at(t_image), scene.object_position)
    at_image_time, truth = observe(renderer, now, history.at(t_image))
    with_latest, _ = observe(renderer, now, q_at(0.1))
    for name in ("hand", "object"):
        good = np.linalg.norm(np.array(at_image_time[name].xyz) - truth[name])
        late = np.linalg.norm(np.array(with_latest[name].xyz) - truth[name])
        assert good <= 1.5e-3, name
        assert late > 2e-3, name
