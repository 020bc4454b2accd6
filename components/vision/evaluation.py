"""Accuracy of the vision pipeline against the simulator's ground truth, on MuJoCo renders.

Used by the unit tests and by ``benchmarks/vision_bench.py``. A *scene* is a joint
configuration and an object position such that both targets are in both eyes' view at
0.25–0.5 m from the left eye, at least ``margin`` pixels inside the images and not touching
each other in either image. Scenes are drawn by rejection sampling with the nominal
kinematics (cheap); whether the robot's own links hide part of a target is then measured on
the rendered segmentation (:meth:`TruthRenderer.visible_fraction`), since that is a property
of the simulator's geometry.

Errors: the pixel error is the distance between the detected centroid and the projection of
the true centre (``kinematics`` at the true joints: with zero discrepancy the simulator's
cameras are the nominal ones); the 3-D error is the distance between the triangulated point
and the true centre (MuJoCo's own body and geom positions, not the DH model).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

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
    tries: int = 10_000,
) -> Scene:
    """A random scene with both targets in view (see the module docstring)."""
    for _ in range(tries):
        q = sample_box(rng, ARM_BOX_DEG) | sample_box(rng, head_box_deg)
        marker = model.marker_position("right", q)
        if not in_view(model, camera, q, marker, mjcf.MARKER_RADIUS, margin, depth):
            continue
        pose = model.camera_pose("left", q)
        local = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.15, 0.15), 1.0])
        obj = pose[:3, :3] @ (local * rng.uniform(*depth)) + pose[:3, 3]
        if not in_view(model, camera, q, obj, mjcf.OBJECT_RADIUS, margin, depth):
            continue
        sizes = sum(
            camera.fx * r / model.to_camera("left", q, p)[2]
            for p, r in ((marker, mjcf.MARKER_RADIUS), (obj, mjcf.OBJECT_RADIUS))
        )
        apart = all(
            np.linalg.norm(model.pixel(e, camera, q, obj) - model.pixel(e, camera, q, marker))
            > margin + sizes
            for e in ("left", "right")
        )
        if apart:
            return Scene(q, obj)
    raise RuntimeError(f"no scene with both targets in view in {tries} tries")


class TruthRenderer:
    """The simulator's MuJoCo model with a renderer: poses it, renders Image messages, and
    reads the true target centres. Call :meth:`close` (it holds a GL context)."""

    def __init__(self, model: ICubModel, camera: mjcf.CameraSpec | None = None) -> None:
        self.spec = camera or mjcf.CameraSpec()
        self.model = mjcf.build_model(model, self.spec)
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, self.spec.height, self.spec.width)
        self.layout = JointLayout(self.model, model)
        self._marker = self.model.geom(mjcf.MARKERS["right"]).id
        self._object = self.model.geom(mjcf.OBJECT_GEOM).id
        self._object_mocap = int(self.model.body(mjcf.OBJECT_BODY).mocapid[0])

    def close(self) -> None:
        self.renderer.close()

    def pose(self, scene: Scene) -> None:
        """Put the robot at ``scene.q`` (at rest) and the object at its position."""
        self.data.mocap_pos[self._object_mocap] = scene.object_position
        self.layout.set_pose(self.model, self.data, scene.q)

    def truth(self) -> dict[str, np.ndarray]:
        """True centres (root frame = MuJoCo world, m) of the right marker and the object."""
        return {
            "hand": self.data.geom_xpos[self._marker].copy(),
            "object": self.data.geom_xpos[self._object].copy(),
        }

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

    def visible_fraction(self, camera: PinholeCamera, q: Mapping[str, float], model: ICubModel):
        """Per target and eye: visible pixels of its geom over the pixels of the disc it would
        cover alone (from its true centre and radius); below ~0.95 something hides it."""
        radii = {"hand": mjcf.MARKER_RADIUS, "object": mjcf.OBJECT_RADIUS}
        ids = {"hand": self._marker, "object": self._object}
        truth = self.truth()
        out: dict[str, dict[str, float]] = {name: {} for name in ids}
        self.renderer.enable_segmentation_rendering()
        try:
            for eye, cam_name in mjcf.CAMERAS.items():
                self.renderer.update_scene(self.data, camera=cam_name)
                seg = self.renderer.render()
                is_geom = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
                for name, gid in ids.items():
                    z = model.to_camera(eye, q, truth[name])[2]
                    disc = np.pi * (camera.fx * radii[name] / z) ** 2
                    out[name][eye] = float(np.count_nonzero(is_geom & (seg[..., 0] == gid)) / disc)
        finally:
            self.renderer.disable_segmentation_rendering()
        return out


def sample_clear_scene(
    rng: np.random.Generator,
    renderer: TruthRenderer,
    model: ICubModel,
    min_fraction: float = 0.95,
    **constraints,
) -> tuple[Scene, int]:
    """A scene whose targets no link hides (segmentation), posed in ``renderer``, and how many
    sampled scenes were rejected for a hidden target on the way (``constraints`` go to
    :func:`sample_scene`)."""
    camera = renderer.spec.pinhole
    rejected = 0
    while True:
        scene = sample_scene(rng, model, camera, **constraints)
        renderer.pose(scene)
        fractions = renderer.visible_fraction(camera, scene.q, model)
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
