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
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from components.vision.detection import Blob, TargetColour, detect, is_whole, to_hsv
from components.vision.sphere import ball_centre_pixel
from components.vision.stereo import StereoView, triangulate
from components.vision.sync import ImagePair
from kinematics import ICubModel, PinholeCamera
from protocols.codec import ProtocolError
from protocols.messages import EyeDetection, Image, Observation

#: Distortion vector lengths OpenCV takes: (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [τx τy]]]]).
DISTORTION_LENGTHS = (0, 4, 5, 8, 12, 14)


def camera_of(image: Image) -> PinholeCamera:
    """The pinhole intrinsics an Image was taken with; ProtocolError if K is not one, or if
    its distortion D has a length OpenCV cannot use."""
    k = np.asarray(image.K).reshape(3, 3)
    fx, fy = k[0, 0], k[1, 1]
    if not (fx > 0 and fy > 0) or np.any(k[[0, 1, 2, 2], [1, 0, 0, 1]] != 0) or k[2, 2] != 1:
        raise ProtocolError(f"K: not a pinhole intrinsics matrix: {image.K}")
    if image.D is not None and len(image.D) not in DISTORTION_LENGTHS:
        raise ProtocolError(f"D: {len(image.D)} coefficients, expected 4, 5, 8, 12 or 14")
    return PinholeCamera.from_matrix(image.width, image.height, image.K)


def ideal_pixel(image: Image, camera: PinholeCamera, u: float, v: float) -> tuple[float, float]:
    """Where the ideal pinhole sees the point imaged at (u, v) through the image's distortion."""
    if not image.D or not any(image.D):
        return u, v
    point = np.array([[[u, v]]], dtype=float)
    ideal = cv2.undistortPoints(point, camera.matrix, np.asarray(image.D), P=camera.matrix)
    return float(ideal[0, 0, 0]), float(ideal[0, 0, 1])


@dataclass(frozen=True)
class Seen:
    """One target in one pair: the message to publish and the raw blobs (for debug drawing)."""

    observation: Observation
    blobs: Mapping[str, Blob | None]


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

    def observe(self, pair: ImagePair, q: Mapping[str, float] | None) -> dict[str, Seen]:
        """One Seen per target name. ``q``: head and torso angles (rad) at ``pair.t``, or None
        when they are not known (then no 3-D point). Raises ProtocolError for a bad K."""
        eyes = {"left": pair.left, "right": pair.right}
        detections: dict[str, dict[str, tuple[EyeDetection, Blob | None]]] = {}
        cameras: dict[str, PinholeCamera] = {}
        for eye, image in eyes.items():
            if image is None:
                continue
            cameras[eye] = camera_of(image)
            hsv = to_hsv(image.array())
            detections[eye] = {
                target.name: self._eye_detection(image, cameras[eye], target, detect(hsv, target))
                for target in self.targets
            }
        view = None
        if q is not None and len(cameras) == 2:
            view = StereoView.at(self.model, q, cameras["left"], cameras["right"])
        out: dict[str, Seen] = {}
        for target in self.targets:
            seen = {eye: detections[eye][target.name] for eye in detections}
            left = seen["left"][0]
            right = seen["right"][0] if "right" in seen else EyeDetection(visible=False)
            xyz = self._xyz(view, left, right)
            observation = Observation(
                t=pair.t, seq=self._seq[target.name], left=left, right=right, xyz=xyz
            )
            self._seq[target.name] += 1
            out[target.name] = Seen(observation, {eye: s[1] for eye, s in seen.items()})
        return out

    @staticmethod
    def _eye_detection(
        image: Image, camera: PinholeCamera, target: TargetColour, blob: Blob | None
    ) -> tuple[EyeDetection, Blob | None]:
        if blob is None:
            return EyeDetection(visible=False), None
        u, v = ideal_pixel(image, camera, blob.u, blob.v)
        whole = is_whole(blob, target)
        if target.ball and whole:  # a partial blob's area says nothing of the ball's size
            u, v = ball_centre_pixel(camera, u, v, blob.area)
        if not (np.isfinite(u) and np.isfinite(v)):  # K or D far from any real camera
            raise ProtocolError(
                f"K, D: the blob at ({blob.u:.1f}, {blob.v:.1f}) px maps to {u}, {v}"
            )
        return EyeDetection(visible=True, u=u, v=v, radius=blob.radius, clipped=not whole), blob

    def _xyz(
        self, view: StereoView | None, left: EyeDetection, right: EyeDetection
    ) -> list[float] | None:
        both_whole = all(d.visible and not d.clipped for d in (left, right))
        if view is None or not both_whole:
            return None
        result = triangulate(view, np.array([left.u, left.v]), np.array([right.u, right.v]))
        if not result.in_front or result.reprojection_px > self.max_reprojection_px:
            self.rays_missed += 1
            return None
        return result.xyz.tolist()
