"""The iCub v1 chains (as iKin resolves a v1.4 robot) and the whole-body model built on them.

Tables: ``shared/reference/icub-kinematics.md`` (a, d in m; α, offset and limits in degrees
there, radians here). Root frame: x backward, y to the robot's right, z up.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from kinematics.camera import PinholeCamera, project, projection_jacobian
from kinematics.chain import Chain, ChainPose
from kinematics.dh import DHLink
from kinematics.frames import (
    Frame,
    apply_inverse,
    compose,
    from_matrix,
    inverse_rotation,
    to_matrix,
)
from protocols.joints import PARTS

Arm = Literal["right", "left"]
Eye = Literal["right", "left"]

ARMS: tuple[Arm, ...] = ("right", "left")
EYES: tuple[Eye, ...] = ("left", "right")

#: Centre of the hand marker in the palm (end) frame, m: the seed's values.
RIGHT_MARKER_OFFSET = (0.00521, -0.02584, -0.03356)
LEFT_MARKER_OFFSET = (0.00521, -0.02584, 0.03356)

_PI2 = np.pi / 2
_ARM_JOINTS = PARTS["right_arm"]  # the same names on both arms


def _link(
    a: float, d: float, alpha: float, offset_deg: float, lo_deg: float, hi_deg: float, **joints
) -> DHLink:
    coupling = {k.replace("__", "/"): v for k, v in joints.items()}
    return DHLink(
        a, d, alpha, np.radians(offset_deg), np.radians(lo_deg), np.radians(hi_deg), coupling
    )


def _torso_links() -> list[DHLink]:
    return [
        _link(0.032, 0.0, _PI2, 0.0, -22.0, 84.0, torso__torso_pitch=1.0),
        _link(0.0, -0.0055, _PI2, -90.0, -39.0, 39.0, torso__torso_roll=1.0),
    ]


def _arm_chain(arm: Arm) -> Chain:
    part = f"{arm}_arm"
    if arm == "right":
        yaw = _link(-0.0233647, -0.1433, _PI2, -105.0, -59.0, 59.0, torso__torso_yaw=1.0)
        rows = [
            (0.0, -0.10774, _PI2, -90.0, -95.5, 5.0),
            (0.0, 0.0, -_PI2, -90.0, 0.0, 160.8),
            (-0.015, -0.15228, -_PI2, -105.0, -37.0, 100.0),
            (0.015, 0.0, _PI2, 0.0, 5.5, 106.0),
            (0.0, -0.1373, _PI2, -90.0, -50.0, 50.0),
            (0.0, 0.0, _PI2, 90.0, -65.0, 10.0),
            (0.0625, 0.016, 0.0, 180.0, -25.0, 25.0),
        ]
    else:
        yaw = _link(0.0233647, -0.1433, -_PI2, 105.0, -59.0, 59.0, torso__torso_yaw=1.0)
        rows = [
            (0.0, 0.10774, -_PI2, 90.0, -95.5, 5.0),
            (0.0, 0.0, _PI2, -90.0, 0.0, 160.8),
            (0.015, 0.15228, -_PI2, 75.0, -37.0, 100.0),
            (-0.015, 0.0, _PI2, 0.0, 5.5, 106.0),
            (0.0, 0.1373, _PI2, -90.0, -50.0, 50.0),
            (0.0, 0.0, _PI2, 90.0, -65.0, 10.0),
            (0.0625, -0.016, 0.0, 0.0, -25.0, 25.0),
        ]
    arm_links = [
        DHLink(a, d, al, np.radians(off), np.radians(lo), np.radians(hi), {f"{part}/{name}": 1.0})
        for (a, d, al, off, lo, hi), name in zip(rows, _ARM_JOINTS, strict=True)
    ]
    return Chain(tuple([*_torso_links(), yaw, *arm_links]))


def _eye_chain(eye: Eye) -> Chain:
    # The eye pan is version ± vergence/2: left = version + vergence/2, right = version − …/2.
    sign = 1.0 if eye == "left" else -1.0
    links = [
        *_torso_links(),
        _link(0.00231, -0.1933, -_PI2, -90.0, -59.0, 59.0, torso__torso_yaw=1.0),
        _link(0.033, 0.0, _PI2, 90.0, -40.0, 30.0, head__neck_pitch=1.0),
        _link(0.0, 0.001, -_PI2, -90.0, -70.0, 60.0, head__neck_roll=1.0),
        _link(-0.054, 0.0825, -_PI2, 90.0, -55.0, 55.0, head__neck_yaw=1.0),
        _link(
            0.0, 0.034 if eye == "right" else -0.034, -_PI2, 0.0, -35.0, 15.0, head__eyes_tilt=1.0
        ),
        _link(
            0.0,
            0.0,
            _PI2,
            -90.0,
            -50.0,
            50.0,
            head__eyes_version=1.0,
            head__eyes_vergence=0.5 * sign,
        ),
    ]
    return Chain(tuple(links))


def arm_joint_ids(arm: Arm) -> tuple[str, ...]:
    """The motor joint ids of an arm part, board order."""
    return tuple(f"{arm}_arm/{j}" for j in _ARM_JOINTS)


@dataclass(frozen=True)
class ICubModel:
    """The kinematic body: two arm chains, two eye chains, hand markers and camera mounts.

    ``camera_mount[eye]`` is an extra rigid transform from the eye's DH end frame to the camera
    frame (identity on the nominal robot; a discrepancy perturbs it).
    """

    arms: Mapping[Arm, Chain]
    eyes: Mapping[Eye, Chain]
    marker_offset: Mapping[Arm, tuple[float, float, float]]
    camera_mount: Mapping[Eye, np.ndarray] = field(
        default_factory=lambda: {"left": np.eye(4), "right": np.eye(4)}
    )
    #: ``camera_mount`` as frames, for the per-tick camera poses.
    _mounts: Mapping[Eye, Frame] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        mounts = {eye: from_matrix(mount) for eye, mount in self.camera_mount.items()}
        object.__setattr__(self, "_mounts", mounts)

    def with_marker_offset(self, arm: Arm, offset: Sequence[float]) -> ICubModel:
        """A copy with one hand marker moved (palm frame, m)."""
        offsets = dict(self.marker_offset)
        offsets[arm] = (float(offset[0]), float(offset[1]), float(offset[2]))
        return replace(self, marker_offset=offsets)

    # --- hands -----------------------------------------------------------------------------

    def palm_pose(self, arm: Arm, q: Mapping[str, float]) -> np.ndarray:
        """Root-frame pose (4×4) of the palm (the arm chain's end frame)."""
        return self.arms[arm].pose(q).end

    def marker_position(self, arm: Arm, q: Mapping[str, float]) -> np.ndarray:
        """Root-frame centre of the hand marker (m): the seed's g_v in 3-D."""
        return self.arms[arm].pose(q).point(self.marker_offset[arm])

    def marker_jacobian(
        self, arm: Arm, q: Mapping[str, float], joints: Sequence[str]
    ) -> tuple[np.ndarray, np.ndarray]:
        """(g_v, ∂g_v/∂q): the marker's root-frame position (m) and its 3×n Jacobian (m/rad)."""
        pose = self.arms[arm].pose(q)
        p = pose.point(self.marker_offset[arm])
        return p, pose.point_jacobian(p, joints)

    # --- eyes ------------------------------------------------------------------------------

    def camera_pose(self, eye: Eye, q: Mapping[str, float]) -> np.ndarray:
        """Root-frame pose (4×4) of an eye camera frame (z forward, x = u, y = v)."""
        return to_matrix(self._camera(eye, self.eyes[eye].pose(q)))

    def to_camera(self, eye: Eye, q: Mapping[str, float], p_root: Sequence[float]) -> np.ndarray:
        """A root-frame point (m) expressed in the eye camera frame (m)."""
        camera = self._camera(eye, self.eyes[eye].pose(q))
        return np.array(apply_inverse(camera, *map(float, p_root)))

    def _camera(self, eye: Eye, eye_pose: ChainPose) -> Frame:
        """The camera frame of an eye whose chain is at ``eye_pose``, in the root frame."""
        return compose(eye_pose.end_frame, self._mounts[eye])

    def pixel(
        self, eye: Eye, camera: PinholeCamera, q: Mapping[str, float], p_root: Sequence[float]
    ) -> np.ndarray:
        """Pixel (u, v) where a root-frame point appears in an eye's image."""
        return project(camera, self.to_camera(eye, q, p_root))

    def pixel_jacobian(
        self,
        eye: Eye,
        camera: PinholeCamera,
        q: Mapping[str, float],
        p_root: Sequence[float],
        joints: Sequence[str],
        point_jacobian: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(pixel, ∂pixel/∂q) of a root-frame point seen by an eye (2×n, px/rad).

        The point moves with the joints by ``point_jacobian`` (3×n; zero for a point fixed in
        the world); the camera moves with its own chain. With R, o the camera's root pose,
        ∂P/∂q_j = Rᵀ (∂p/∂q_j − ∂p_rigid/∂q_j), where p_rigid is p carried along by the camera.
        """
        eye_pose = self.eyes[eye].pose(q)
        frame = self._camera(eye, eye_pose)
        p_cam = apply_inverse(frame, *map(float, p_root))
        carried = eye_pose.point_jacobian(p_root, joints)
        relative = -carried if point_jacobian is None else point_jacobian - carried
        d_pixel = projection_jacobian(camera, p_cam).dot(inverse_rotation(frame)).dot(relative)
        return project(camera, p_cam), d_pixel


def nominal_model() -> ICubModel:
    """The iCub v1 model as the controllers and the vision service know it."""
    return ICubModel(
        arms={"right": _arm_chain("right"), "left": _arm_chain("left")},
        eyes={"left": _eye_chain("left"), "right": _eye_chain("right")},
        marker_offset={"right": RIGHT_MARKER_OFFSET, "left": LEFT_MARKER_OFFSET},
    )
