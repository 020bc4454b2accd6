"""Accuracy of the vision pipeline against the simulator's ground truth, on MuJoCo renders.

Used by the unit tests and by ``benchmarks/vision_bench.py``. A *scene* is a joint
configuration and an object position such that the targets (the right hand's marker and the
object; with :data:`BOTH_HANDS` the left hand's marker too) are in both eyes' view at
0.25–0.5 m from the left eye (by default), at least ``margin`` pixels inside the images and not
touching each other in either image. Scenes are drawn by rejection sampling with the nominal
kinematics (cheap); whether the robot's own links hide part of a target is then measured on
the rendered segmentation (:meth:`TruthRenderer.visible_fraction`), since that is a property
of the simulator's geometry.

Errors: the pixel error is the distance between the detected centroid and the projection of
the true centre (``kinematics`` at the true joints: with zero discrepancy the simulator's
cameras are the nominal ones); the 3-D error is the distance between the triangulated point
and the true centre (MuJoCo's own body and geom positions, not the DH model).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations

import mujoco
import numpy as np

from kinematics import ICubModel, PinholeCamera
from protocols.messages import Image, Observation
from robot_sim import mjcf
from robot_sim.layout import JointLayout

_DEG = np.pi / 180.0

#: Sampling boxes (deg) of the joints that move in a sweep: the right arm in front of the
#: robot (the seed's workspace) and the head looking down at it.
ARM_BOX_DEG: dict[str, tuple[float, float]] = {
    "torso/torso_yaw": (-20.0, 10.0),
    "right_arm/shoulder_pitch": (-60.0, -15.0),
    "right_arm/shoulder_roll": (15.0, 60.0),
    "right_arm/shoulder_yaw": (-10.0, 40.0),
    "right_arm/elbow": (40.0, 95.0),
    "right_arm/wrist_prosup": (0.0, 45.0),
    "right_arm/wrist_pitch": (-20.0, 0.0),
    "right_arm/wrist_yaw": (-10.0, 10.0),
}
HEAD_BOX_DEG: dict[str, tuple[float, float]] = {
    "head/neck_pitch": (-35.0, 0.0),
    "head/neck_roll": (-10.0, 10.0),
    "head/neck_yaw": (-45.0, 10.0),
    "head/eyes_tilt": (-20.0, 5.0),
    "head/eyes_version": (-15.0, 15.0),
    "head/eyes_vergence": (0.0, 15.0),
}
#: Per arm whose marker is a target, the box its joints are drawn from (the others stay at 0).
RIGHT_ARM_BOXES_DEG = {"right": ARM_BOX_DEG}
#: The target name of each arm's marker.
MARKER_TARGETS = {"right": "hand", "left": "hand_left"}


def _mirrored(box_deg: Mapping[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
    """The right arm's joints of a box on the left arm: the iCub's left arm chain is the right
    one's mirror image through the sagittal plane, at the same joint angles."""
    prefix = "right_arm/"
    return {
        "left_arm/" + j.removeprefix(prefix): b for j, b in box_deg.items() if j.startswith(prefix)
    }


_INWARD_ARM_BOX_DEG = ARM_BOX_DEG | {
    "right_arm/shoulder_roll": (15.0, 35.0),
    "right_arm/shoulder_yaw": (15.0, 40.0),
    "right_arm/elbow": (60.0, 95.0),
}
#: :func:`sample_scene` constraints of scenes with both hands in view (about 3 % of the draws
#: put both markers in view, 0.2 % with the one-arm boxes): each hand nearer the midline
#: (less shoulder roll, more shoulder yaw and elbow), the left arm the right one's mirror, the
#: neck yaw symmetric, and from 0.2 m (the hands are then nearer the eyes).
BOTH_HANDS: dict = {
    "arm_boxes_deg": {"right": _INWARD_ARM_BOX_DEG, "left": _mirrored(_INWARD_ARM_BOX_DEG)},
    "head_box_deg": HEAD_BOX_DEG | {"head/neck_yaw": (-15.0, 15.0)},
    "depth": (0.2, 0.5),
}


def sample_box(rng: np.random.Generator, box_deg: Mapping[str, tuple[float, float]]):
    """Uniform joint angles (rad) inside a box given in degrees."""
    return {j: float(rng.uniform(lo, hi)) * _DEG for j, (lo, hi) in box_deg.items()}


@dataclass(frozen=True)
class Scene:
    """All joint angles (rad) and the object's root-frame centre (m)."""

    q: dict[str, float]
    object_position: np.ndarray


def in_view(
    model: ICubModel,
    camera: PinholeCamera,
    q: Mapping[str, float],
    point: np.ndarray,
    radius: float,
    margin: float,
    depth: tuple[float, float],
) -> bool:
    """Whether a ball of ``radius`` (m) at ``point`` is ``margin`` px inside both images, its
    centre ``depth`` (m, along the optical axis) in front of the left eye."""
    z = model.to_camera("left", q, point)[2]
    if not depth[0] <= z <= depth[1]:
        return False
    pad = margin + camera.fx * radius / z
    for eye in ("left", "right"):
        u, v = model.pixel(eye, camera, q, point)
        if not (pad <= u <= camera.width - pad and pad <= v <= camera.height - pad):
            return False
    return True


def sample_scene(
    rng: np.random.Generator,
    model: ICubModel,
    camera: PinholeCamera,
    margin: float = 20.0,
    depth: tuple[float, float] = (0.25, 0.5),
    head_box_deg: Mapping[str, tuple[float, float]] = HEAD_BOX_DEG,
    arm_boxes_deg: Mapping[str, Mapping[str, tuple[float, float]]] = RIGHT_ARM_BOXES_DEG,
    tries: int = 10_000,
) -> Scene:
    """A random scene with its targets in view (see the module docstring): the marker of each
    arm of ``arm_boxes_deg`` (its joints drawn from its box) and the object."""
    for _ in range(tries):
        q: dict[str, float] = {}
        for box in arm_boxes_deg.values():
            q |= sample_box(rng, box)
        q |= sample_box(rng, head_box_deg)
        markers = [model.marker_position(arm, q) for arm in arm_boxes_deg]
        if not all(
            in_view(model, camera, q, m, mjcf.MARKER_RADIUS, margin, depth) for m in markers
        ):
            continue
        pose = model.camera_pose("left", q)
        local = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.15, 0.15), 1.0])
        obj = pose[:3, :3] @ (local * rng.uniform(*depth)) + pose[:3, 3]
        if not in_view(model, camera, q, obj, mjcf.OBJECT_RADIUS, margin, depth):
            continue
        balls = [(m, mjcf.MARKER_RADIUS) for m in markers] + [(obj, mjcf.OBJECT_RADIUS)]
        if all(_apart(model, camera, q, a, b, margin) for a, b in combinations(balls, 2)):
            return Scene(q, obj)
    raise RuntimeError(f"no scene with all targets in view in {tries} tries")


def _apart(
    model: ICubModel,
    camera: PinholeCamera,
    q: Mapping[str, float],
    a: tuple[np.ndarray, float],
    b: tuple[np.ndarray, float],
    margin: float,
) -> bool:
    """Whether two balls (centre, radius) are more than ``margin`` px apart in both images
    (their image radii taken at their depths from the left eye)."""
    sizes = sum(camera.fx * r / model.to_camera("left", q, p)[2] for p, r in (a, b))
    return all(
        np.linalg.norm(model.pixel(e, camera, q, a[0]) - model.pixel(e, camera, q, b[0]))
        > margin + sizes
        for e in ("left", "right")
    )


class TruthRenderer:
    """The simulator's MuJoCo model with a renderer: poses it, renders Image messages, and
    reads the true target centres. Call :meth:`close` (it holds a GL context)."""

    def __init__(self, model: ICubModel, camera: mjcf.CameraSpec | None = None) -> None:
        self.spec = camera or mjcf.CameraSpec()
        self.model = mjcf.build_model(model, self.spec)
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, self.spec.height, self.spec.width)
        self.layout = JointLayout(self.model, model)
        #: target name → (geom id, radius m)
        self._targets = {
            name: (self.model.geom(mjcf.MARKERS[arm]).id, mjcf.MARKER_RADIUS)
            for arm, name in MARKER_TARGETS.items()
        } | {"object": (self.model.geom(mjcf.OBJECT_GEOM).id, mjcf.OBJECT_RADIUS)}
        self._object_mocap = int(self.model.body(mjcf.OBJECT_BODY).mocapid[0])

    def close(self) -> None:
        self.renderer.close()

    def pose(self, scene: Scene) -> None:
        """Put the robot at ``scene.q`` (at rest) and the object at its position."""
        self.data.mocap_pos[self._object_mocap] = scene.object_position
        self.layout.set_pose(self.model, self.data, scene.q)

    def truth(self) -> dict[str, np.ndarray]:
        """True centres (root frame = MuJoCo world, m) of the targets: ``hand`` (the right
        marker), ``hand_left`` (the left marker) and ``object``."""
        return {name: self.data.geom_xpos[gid].copy() for name, (gid, _) in self._targets.items()}

    def images(self, t: float = 0.0, seq: int = 0) -> dict[str, Image]:
        """Both eyes' renders as Image messages (rgb8, row 0 at the top, K attached)."""
        K = self.spec.pinhole.matrix.flatten().tolist()
        out = {}
        for eye, name in mjcf.CAMERAS.items():
            self.renderer.update_scene(self.data, camera=name)
            rgb = self.renderer.render()
            out[eye] = Image(
                t=t,
                seq=seq,
                frame_id=name,
                width=self.spec.width,
                height=self.spec.height,
                encoding="rgb8",
                data=rgb.tobytes(),
                K=K,
            )
        return out

    def visible_fraction(
        self,
        camera: PinholeCamera,
        q: Mapping[str, float],
        model: ICubModel,
        names: Sequence[str] = ("hand", "object"),
    ):
        """Per target of ``names`` and eye: the fraction of its silhouette not covered by
        another geom in the segmentation render; below 1 something hides part of it.

        The silhouette is the true one (pixels whose ray passes within the ball's angular
        radius of its true centre), shrunk by :data:`EDGE_PX` so that the pixels the
        tessellated render puts on either side of the edge do not count; so 1.0 exactly when
        no link, hand or other target is in front of it.
        """
        truth = self.truth()
        rays = pixel_rays(camera)
        out: dict[str, dict[str, float]] = {name: {} for name in names}
        self.renderer.enable_segmentation_rendering()
        try:
            for eye, cam_name in mjcf.CAMERAS.items():
                self.renderer.update_scene(self.data, camera=cam_name)
                seg = self.renderer.render()
                is_geom = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
                for name in names:
                    gid, radius = self._targets[name]
                    centre = model.to_camera(eye, q, truth[name])
                    distance = np.linalg.norm(centre)
                    inner = np.arcsin(radius / distance) - EDGE_PX / camera.fx
                    inside = rays @ (centre / distance) > np.cos(max(inner, 0.0))
                    covered = inside & is_geom & (seg[..., 0] != gid)
                    out[name][eye] = 1.0 - np.count_nonzero(covered) / max(
                        np.count_nonzero(inside), 1
                    )
        finally:
            self.renderer.disable_segmentation_rendering()
        return out


#: How far inside a ball's true edge (px) :meth:`TruthRenderer.visible_fraction` looks.
EDGE_PX = 1.5


def pixel_rays(camera: PinholeCamera) -> np.ndarray:
    """(height, width, 3) unit rays (camera frame) through the pixel centres (j + ½, i + ½)."""
    u = (np.arange(camera.width) + 0.5 - camera.cx) / camera.fx
    v = (np.arange(camera.height) + 0.5 - camera.cy) / camera.fy
    rays = np.stack(np.broadcast_arrays(u[None, :], v[:, None], 1.0), axis=-1)
    return rays / np.linalg.norm(rays, axis=-1, keepdims=True)


def sample_clear_scene(
    rng: np.random.Generator,
    renderer: TruthRenderer,
    model: ICubModel,
    min_fraction: float = 1.0,
    **constraints,
) -> tuple[Scene, int]:
    """A scene whose targets nothing hides (segmentation: :meth:`TruthRenderer.visible_fraction`
    ≥ ``min_fraction`` in both eyes), posed in ``renderer``, and how many sampled scenes were
    rejected for a hidden target on the way (``constraints`` go to :func:`sample_scene`)."""
    camera = renderer.spec.pinhole
    arms = constraints.get("arm_boxes_deg", RIGHT_ARM_BOXES_DEG)
    names = [MARKER_TARGETS[arm] for arm in arms] + ["object"]
    rejected = 0
    while True:
        scene = sample_scene(rng, model, camera, **constraints)
        renderer.pose(scene)
        fractions = renderer.visible_fraction(camera, scene.q, model, names)
        if min(min(eyes.values()) for eyes in fractions.values()) >= min_fraction:
            return scene, rejected
        rejected += 1


@dataclass(frozen=True)
class TargetError:
    """One target's errors in one scene: 3-D (m; None without xyz) and pixel (px; None when
    that eye did not see it) against the truth."""

    xyz: float | None
    pixel: dict[str, float | None]


def errors(
    observations: Mapping[str, Observation],
    truth: Mapping[str, np.ndarray],
    model: ICubModel,
    camera: PinholeCamera,
    q: Mapping[str, float],
) -> dict[str, TargetError]:
    """Per target, the errors of its Observation against the true centre, with ``q`` the
    true joint angles (the truth's pixel is its projection through the nominal cameras)."""
    out = {}
    for name, obs in observations.items():
        pixel: dict[str, float | None] = {}
        for eye, det in (("left", obs.left), ("right", obs.right)):
            expected = model.pixel(eye, camera, q, truth[name])
            pixel[eye] = (
                float(np.hypot(det.u - expected[0], det.v - expected[1])) if det.visible else None
            )
        xyz = None if obs.xyz is None else float(np.linalg.norm(np.array(obs.xyz) - truth[name]))
        out[name] = TargetError(xyz, pixel)
    return out
