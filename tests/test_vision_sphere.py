"""The ball-centre correction against silhouettes traced ray by ray (pure)."""

from __future__ import annotations

import numpy as np

from components.vision.sphere import ball_centre_pixel
from kinematics.camera import ICUB_SIM_CAMERA, project

CAMERA = ICUB_SIM_CAMERA


def traced_silhouette(centre: np.ndarray, radius: float, n: int = 4000):
    """Centroid (u, v) and area (px²) of the polygon where the rays tangent to a ball (camera
    frame, m) meet the image: the cone of half-angle asin(R/d) around the centre's ray."""
    d = np.linalg.norm(centre)
    axis = centre / d
    n1 = np.cross(axis, [0.0, 1.0, 0.0])
    n1 /= np.linalg.norm(n1)
    n2 = np.cross(axis, n1)
    half = np.arcsin(radius / d)
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    rays = np.cos(half) * axis[:, None] + np.sin(half) * (
        np.cos(phi) * n1[:, None] + np.sin(phi) * n2[:, None]
    )
    u = CAMERA.fx * rays[0] / rays[2] + CAMERA.cx
    v = CAMERA.fy * rays[1] / rays[2] + CAMERA.cy
    cross = u * np.roll(v, -1) - np.roll(u, -1) * v
    area = 0.5 * cross.sum()
    cu = ((u + np.roll(u, -1)) * cross).sum() / (6.0 * area)
    cv = ((v + np.roll(v, -1)) * cross).sum() / (6.0 * area)
    return cu, cv, abs(area)


def test_the_centre_projection_is_recovered_from_centroid_and_area():
    rng = np.random.default_rng(0)
    worst_before, worst_after = 0.0, 0.0
    for _ in range(200):
        z = rng.uniform(0.2, 0.6)
        centre = np.array([rng.uniform(-0.4, 0.4) * z, rng.uniform(-0.3, 0.3) * z, z])
        radius = rng.uniform(0.008, 0.03)
        u, v, area = traced_silhouette(centre, radius)
        truth = project(CAMERA, centre)
        corrected = ball_centre_pixel(CAMERA, u, v, area)
        worst_before = max(worst_before, float(np.hypot(u - truth[0], v - truth[1])))
        worst_after = max(worst_after, float(np.hypot(*(np.array(corrected) - truth))))
    assert worst_before > 0.5  # the plain centroid is off by more than half a pixel
    assert worst_after < 1e-3


def test_on_the_axis_nothing_moves():
    u, v, area = traced_silhouette(np.array([0.0, 0.0, 0.3]), 0.02)
    assert np.allclose(ball_centre_pixel(CAMERA, u, v, area), (CAMERA.cx, CAMERA.cy), atol=1e-6)
    assert ball_centre_pixel(CAMERA, 10.0, 20.0, 0.0) == (10.0, 20.0)
