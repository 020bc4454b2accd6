"""The ball-centre correction against silhouettes traced ray by ray (pure)."""

from __future__ import annotations

import dataclasses

import numpy as np

from components.vision.sphere import BallView, ball_view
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


def random_balls(n: int):
    """Balls (camera-frame centre, radius m) across the field of view at 0.2–0.6 m."""
    rng = np.random.default_rng(0)
    for _ in range(n):
        z = rng.uniform(0.2, 0.6)
        centre = np.array([rng.uniform(-0.4, 0.4) * z, rng.uniform(-0.3, 0.3) * z, z])
        yield centre, rng.uniform(0.008, 0.03)


def test_the_centre_projection_and_angular_radius_are_recovered_from_centroid_and_area():
    worst_before, worst_after, worst_sin_alpha = 0.0, 0.0, 0.0
    for centre, radius in random_balls(200):
        u, v, area = traced_silhouette(centre, radius)
        truth = project(CAMERA, centre)
        ball = ball_view(CAMERA, u, v, area)
        worst_before = max(worst_before, float(np.hypot(u - truth[0], v - truth[1])))
        worst_after = max(worst_after, float(np.hypot(ball.u - truth[0], ball.v - truth[1])))
        sin_alpha = radius / np.linalg.norm(centre)
        worst_sin_alpha = max(worst_sin_alpha, abs(ball.sin_alpha / sin_alpha - 1.0))
    assert worst_before > 0.5  # the plain centroid is off by more than half a pixel
    assert worst_after < 1e-3
    assert worst_sin_alpha < 1e-4


def test_on_the_axis_nothing_moves():
    u, v, area = traced_silhouette(np.array([0.0, 0.0, 0.3]), 0.02)
    ball = ball_view(CAMERA, u, v, area)
    assert np.allclose((ball.u, ball.v), (CAMERA.cx, CAMERA.cy), atol=1e-6)
    assert np.isclose(ball.sin_alpha, 0.02 / 0.3, rtol=1e-4)
    assert ball_view(CAMERA, 10.0, 20.0, 0.0) == BallView(10.0, 20.0, 0.0)


def test_figures_no_ball_could_give_come_out_nan_not_an_exception():
    """A camera of absurd focal length (a decodable Image may carry any K) makes the ball's
    area larger than the whole view: its figures are NaN, as numpy's were, and the caller's
    checks refuse them; nothing raises."""
    absurd = dataclasses.replace(ICUB_SIM_CAMERA, fx=1e-150, fy=1e-150)
    seen = ball_view(absurd, 200.0, 100.0, 50.0)
    assert np.isnan(seen.sin_alpha)


def test_a_ball_as_wide_as_the_view_gives_nan_on_python_floats_too():
    """sin²α reaching exactly 1 (a focal length near 1 px) divides by √0: inf then NaN, as
    numpy gave, with the camera's figures as Python floats, not an exception."""
    f = 0.7978845608028654
    camera = dataclasses.replace(ICUB_SIM_CAMERA, fx=f, fy=f, cx=160.0, cy=120.0)
    assert type(camera.fx) is float
    assert np.isnan(ball_view(camera, 160.0, 120.0, 2.0).sin_alpha)
