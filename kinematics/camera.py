"""Pinhole cameras in the iKin eye frame: z forward (optical axis), x = image u, y = image v.

A point P = (X, Y, Z) in the camera frame projects to u = fx·X/Z + cx, v = fy·Y/Z + cy
(pixels). No distortion: the simulator renders an ideal pinhole.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics of an ideal pinhole camera (pixels)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fovy(cls, width: int, height: int, fovy_deg: float) -> PinholeCamera:
        """The camera MuJoCo renders for a vertical field of view ``fovy_deg`` (square pixels)."""
        f = 0.5 * height / np.tan(np.radians(fovy_deg) / 2.0)
        return cls(width, height, f, f, width / 2.0, height / 2.0)

    @classmethod
    def from_matrix(cls, width: int, height: int, K: Sequence[float]) -> PinholeCamera:
        """From a row-major 3×3 intrinsics matrix given as 9 floats."""
        k = np.asarray(K, dtype=float).reshape(3, 3)
        return cls(width, height, k[0, 0], k[1, 1], k[0, 2], k[1, 2])

    @property
    def matrix(self) -> np.ndarray:
        """The 3×3 intrinsics matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def centre(self) -> np.ndarray:
        """The principal point (cx, cy) in pixels."""
        return np.array([self.cx, self.cy])

    def contains(self, pixel: Sequence[float]) -> bool:
        """Whether a pixel lies inside the image."""
        u, v = pixel
        return 0.0 <= u < self.width and 0.0 <= v < self.height


#: The iCub simulator's eyes at 320×240 (``icubSimEyes.ini``): fovy 50°.
ICUB_SIM_CAMERA = PinholeCamera.from_fovy(320, 240, 50.0)


def project(camera: PinholeCamera, p_cam: Sequence[float]) -> np.ndarray:
    """Pixel (u, v) of a point given in the camera frame (m). Z must be positive."""
    x, y, z = map(float, p_cam)  # Python floats: numpy scalars' arithmetic costs more
    return np.array([camera.fx * x / z + camera.cx, camera.fy * y / z + camera.cy])


def projection_jacobian(camera: PinholeCamera, p_cam: Sequence[float]) -> np.ndarray:
    """∂(u, v)/∂P (2×3, px/m) of the projection at a camera-frame point P."""
    x, y, z = map(float, p_cam)
    return np.array(
        [
            [camera.fx / z, 0.0, -camera.fx * x / z**2],
            [0.0, camera.fy / z, -camera.fy * y / z**2],
        ]
    )
