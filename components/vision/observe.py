"""From an image pair and the encoders at its time to one Observation per target (pure).

Per eye: detect each target (:mod:`components.vision.detection`); if the image carries lens
distortion coefficients, move the centroid to where an ideal pinhole would have seen it
(``cv2.undistortPoints`` with the image's own K as the new camera matrix); for a ball, move
it from the silhouette's centre to the projection of the ball's centre
(:mod:`components.vision.sphere`), so that every published pixel is the projection
u = fx·X/Z + cx of the target's centre. Then, when both eyes see the target whole (not
clipped by an image border nor partly hidden: ``clipped`` is false) and the head/torso
encoders at the image time are known,
triangulate it into the root frame (:mod:`components.vision.stereo`); ``xyz`` stays None
otherwise, and also when the two rays do not meet within ``max_reprojection_px``.

For a ball, the two eyes must also agree on its size: each eye's silhouette gives the sine of
the ball's angular radius (:func:`~components.vision.sphere.ball_view`), and times the distance
from that eye to the triangulated centre, the ball's radius R. A ball partly hidden in one
eye only looks smaller there: when |ln(R_left / R_right)| exceeds the target's
``max_size_mismatch`` there is no ``xyz``, and the eye that sees the smaller ball is marked
``clipped``. Whole balls agree within 0.018 over 1600 simulator poses (the marker; the object
0.008); the one partly hidden object whose silhouettes passed
:func:`~components.vision.detection.is_whole` in those poses had 0.027 (and 10 mm of error).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np

from components.vision.detection import Blob, TargetColour, detect_all, is_whole
from components.vision.sphere import ball_view
from components.vision.stereo import StereoView, triangulate
from components.vision.sync import ImagePair
from kinematics import ICubModel, PinholeCamera
from protocols.codec import ProtocolError
from protocols.messages import EyeDetection, Image, Observation

#: Distortion vector lengths OpenCV takes: (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [τx τy]]]]).
DISTORTION_LENGTHS = (0, 4, 5, 8, 12, 14)


#: The least focal length (px) a K may give: real cameras have hundreds; below this the
#: intrinsics are garbage, and the ball's maths on them (area / (fx·fy)) would underflow.
MIN_FOCAL_PX = 1e-3


def camera_of(image: Image) -> PinholeCamera:
    """The pinhole intrinsics an Image was taken with; ProtocolError if K is not one, or if
    its distortion D has a length OpenCV cannot use. Checked once per distinct (size, K, D):
    a camera sends the same ones with every image, and each image is checked twice (on
    arrival and when its pair is processed)."""
    D = None if image.D is None else tuple(image.D)
    return _camera(image.width, image.height, tuple(image.K), D)


@functools.lru_cache(maxsize=16)
def _camera(
    width: int, height: int, K: tuple[float, ...], D: tuple[float, ...] | None
) -> PinholeCamera:
    """:func:`camera_of` of an image's size, K and D (refusals are not cached)."""
    k = np.asarray(K).reshape(3, 3)
    fx, fy = k[0, 0], k[1, 1]
    focal = fx >= MIN_FOCAL_PX and fy >= MIN_FOCAL_PX
    if not focal or np.any(k[[0, 1, 2, 2], [1, 0, 0, 1]] != 0) or k[2, 2] != 1:
        raise ProtocolError(f"K: not a pinhole intrinsics matrix: {list(K)}")
    if D is not None and len(D) not in DISTORTION_LENGTHS:
        raise ProtocolError(f"D: {len(D)} coefficients, expected 4, 5, 8, 12 or 14")
    return PinholeCamera.from_matrix(width, height, K)


def ideal_pixel(image: Image, camera: PinholeCamera, u: float, v: float) -> tuple[float, float]:
    """Where the ideal pinhole sees the point imaged at (u, v) through the image's distortion."""
    if not image.D or not any(image.D):
        return u, v
    point = np.array([[[u, v]]], dtype=float)
    ideal = cv2.undistortPoints(point, camera.matrix, np.asarray(image.D), P=camera.matrix)
    return float(ideal[0, 0, 0]), float(ideal[0, 0, 1])


@dataclass(frozen=True)
class Seen:
    """One target in one pair: the message to publish, the raw blobs (for debug drawing) and,
    for a triangulated ball, |ln(R_left / R_right)| (see the module docstring)."""

    observation: Observation
    blobs: Mapping[str, Blob | None]
    size_mismatch: float | None = None


class Observer:
    """Turns image pairs into Observations of each target, numbering them per target."""

    def __init__(
        self,
        model: ICubModel,
        targets: Sequence[TargetColour],
        max_reprojection_px: float = 6.0,
    ) -> None:
        self.model = model
        self.targets = tuple(targets)
        self.max_reprojection_px = max_reprojection_px
        self._seq = {target.name: 0 for target in self.targets}
        #: pairs whose two rays missed each other by more than max_reprojection_px
        self.rays_missed = 0
        #: pairs of a ball whose two eyes saw different sizes (partly hidden in one)
        self.size_mismatches = 0

    def observe(self, pair: ImagePair, q: Mapping[str, float] | None) -> dict[str, Seen]:
        """One Seen per target name. ``q``: head and torso angles (rad) at ``pair.t``, or None
        when they are not known (then no 3-D point). Raises ProtocolError for a bad K."""
        eyes = {"left": pair.left, "right": pair.right}
        detections: dict[str, dict[str, EyeView]] = {}
        cameras: dict[str, PinholeCamera] = {}
        for eye, image in eyes.items():
            if image is None:
                continue
            cameras[eye] = camera_of(image)
            blobs = detect_all(image.array(), self.targets)
            detections[eye] = {
                target.name: self._eye_detection(image, cameras[eye], target, blob)
                for target, blob in zip(self.targets, blobs, strict=True)
            }
        view = None
        if q is not None and len(cameras) == 2:
            view = StereoView.at(self.model, q, cameras["left"], cameras["right"])
        out: dict[str, Seen] = {}
        for target in self.targets:
            seen = {eye: detections[eye][target.name] for eye in detections}
            left = seen["left"]
            right = seen.get("right", EyeView(EyeDetection(visible=False), None, None))
            a, b, xyz, mismatch = self._stereo(view, target, left, right)
            observation = Observation(
                t=pair.t, seq=self._seq[target.name], left=a, right=b, xyz=xyz
            )
            self._seq[target.name] += 1
            blobs = {eye: s.blob for eye, s in seen.items()}
            out[target.name] = Seen(observation, blobs, mismatch)
        return out

    @staticmethod
    def _eye_detection(
        image: Image, camera: PinholeCamera, target: TargetColour, blob: Blob | None
    ) -> EyeView:
        if blob is None:
            return EyeView(EyeDetection(visible=False), None, None)
        u, v = ideal_pixel(image, camera, blob.u, blob.v)
        whole = is_whole(blob, target)
        sin_alpha = None
        if target.ball and whole:  # a partial blob's area says nothing of the ball's size
            ball = ball_view(camera, u, v, blob.area)
            u, v, sin_alpha = ball.u, ball.v, ball.sin_alpha
        if not (math.isfinite(u) and math.isfinite(v)):  # K or D far from any real camera
            raise ProtocolError(
                f"K, D: the blob at ({blob.u:.1f}, {blob.v:.1f}) px maps to {u}, {v}"
            )
        detection = EyeDetection(visible=True, u=u, v=v, radius=blob.radius, clipped=not whole)
        return EyeView(detection, blob, sin_alpha)

    def _stereo(
        self, view: StereoView | None, target: TargetColour, left: EyeView, right: EyeView
    ) -> tuple[EyeDetection, EyeDetection, list[float] | None, float | None]:
        """Both eyes' detections, as published, the target's root-frame point or None, and
        the size mismatch when it was measured."""
        a, b = left.detection, right.detection
        if view is None or not all(d.visible and not d.clipped for d in (a, b)):
            return a, b, None, None
        result = triangulate(view, np.array([a.u, a.v]), np.array([b.u, b.v]))
        if not result.in_front or result.reprojection_px > self.max_reprojection_px:
            self.rays_missed += 1
            return a, b, None, None
        if left.sin_alpha is None or right.sin_alpha is None:  # not a ball
            return a, b, result.xyz.tolist(), None
        radius_left = left.sin_alpha * np.linalg.norm(result.xyz - view.left_origin)
        radius_right = right.sin_alpha * np.linalg.norm(result.xyz - view.right_origin)
        log_ratio = float(np.log(radius_left / radius_right))
        if abs(log_ratio) <= target.max_size_mismatch:
            return a, b, result.xyz.tolist(), abs(log_ratio)
        self.size_mismatches += 1
        if log_ratio < 0:  # the left eye sees the smaller ball: partly hidden there
            return replace(a, clipped=True), b, None, abs(log_ratio)
        return a, replace(b, clipped=True), None, abs(log_ratio)


@dataclass(frozen=True)
class EyeView:
    """One target in one eye: the detection to publish, the blob, and for a whole ball the
    sine of its angular radius."""

    detection: EyeDetection
    blob: Blob | None
    sin_alpha: float | None
