"""Stereo triangulation of a target into the root frame (pure: numpy and OpenCV geometry).

Each eye's projection matrix maps homogeneous root-frame points to homogeneous pixels,

    P = K · [Rᵀ | −Rᵀ·o]        (3×4)

with K the intrinsics carried in the Image message and (R, o) the camera's root-frame pose
from the nominal kinematics at the encoder values (:meth:`kinematics.ICubModel.camera_pose`;
the iKin eye frame has z forward, x = u, y = v, as OpenCV's camera frame). The service does
not know the simulator's discrepancy: its 3-D estimate carries the model error, as on the
real robot. ``cv2.triangulatePoints`` solves the two views (linear DLT); the result is checked
by its reprojection error in both images and by lying in front of both cameras, so that two
detections that cannot be the same point (a different blob in each eye) give no 3-D point.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from kinematics import ICubModel, PinholeCamera


def projection_matrix(camera: PinholeCamera, camera_pose: np.ndarray) -> np.ndarray:
    """The 3×4 matrix K·[Rᵀ | −Rᵀ·o] of a camera at root-frame pose ``camera_pose`` (4×4)."""
    rotation = camera_pose[:3, :3].T
    translation = -rotation @ camera_pose[:3, 3]
    return camera.matrix @ np.concatenate((rotation, translation[:, None]), axis=1)


@dataclass(frozen=True)
class StereoView:
    """Both eyes' projection matrices and root-frame origins (m) at one head/torso
    configuration."""

    left: np.ndarray
    right: np.ndarray
    left_origin: np.ndarray
    right_origin: np.ndarray

    @classmethod
    def at(
        cls,
        model: ICubModel,
        q: Mapping[str, float],
        left_camera: PinholeCamera,
        right_camera: PinholeCamera,
    ) -> StereoView:
        """The view of ``model``'s eyes at joint angles ``q`` (rad)."""
        left, right = model.camera_pose("left", q), model.camera_pose("right", q)
        return cls(
            projection_matrix(left_camera, left),
            projection_matrix(right_camera, right),
            left[:3, 3],
            right[:3, 3],
        )


@dataclass(frozen=True)
class Triangulation:
    """A root-frame point (m), its worst reprojection error (px), and whether it is usable."""

    xyz: np.ndarray
    reprojection_px: float
    in_front: bool


def reproject(P: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, float]:
    """(pixel, depth) of a root-frame point under projection matrix P (depth up to K's scale)."""
    h = P @ np.append(xyz, 1.0)
    return h[:2] / h[2], float(h[2])


def triangulate(view: StereoView, left_px: np.ndarray, right_px: np.ndarray) -> Triangulation:
    """The root-frame point seen at ``left_px`` and ``right_px`` (pixels, (u, v) each)."""
    homogeneous = cv2.triangulatePoints(
        view.left,
        view.right,
        np.asarray(left_px, dtype=float).reshape(2, 1),
        np.asarray(right_px, dtype=float).reshape(2, 1),
    )[:, 0]
    if abs(homogeneous[3]) < 1e-12 * np.linalg.norm(homogeneous):  # parallel rays: at infinity
        return Triangulation(np.full(3, np.nan), float("inf"), False)
    xyz = homogeneous[:3] / homogeneous[3]
    errors, depths = [], []
    for P, seen in ((view.left, left_px), (view.right, right_px)):
        px, depth = reproject(P, xyz)
        errors.append(float(np.linalg.norm(px - np.asarray(seen, dtype=float))))
        depths.append(depth)
    return Triangulation(xyz, max(errors), min(depths) > 0.0)
