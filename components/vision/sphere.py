"""Where a ball's centre projects, from the centroid and area of its image (pure numpy).

A ball seen off the optical axis does not image as a disc centred on the projection of its
centre: its silhouette is an ellipse stretched away from the principal point, and the
ellipse's centre lies farther out than the centre's projection. For the object (25 mm) at
0.3 m, 90 px off-centre, the shift is about 0.75 px, most of the pixel error of a plain
centroid. In normalised image coordinates (x = (u − cx)/fx, y = (v − cy)/fy), with θ the angle
between the optical axis and the ray to the centre and α the ball's angular radius
(sin α = R / distance), the ellipse's centre is at distance

    ρ = sin 2θ / (cos 2α + cos 2θ)

from the principal point, along the direction of the centre's projection at tan θ, and its
area is

    A = π sin²α cos α / (cos²θ − sin²α)^{3/2}.

Given a measured centroid (ρ and its direction) and area A, this module solves both for θ
and α by alternating the two closed forms (t = tan θ from ρ given α; sin²α from A given θ),
which converges in a few rounds because α is small, and returns the pixel at tan θ and sin α.
No ball radius is needed: the apparent size carries it. Conversely, sin α times the distance
from the eye to the centre is the ball's radius, which both eyes must agree on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from kinematics import PinholeCamera


@dataclass(frozen=True)
class BallView:
    """Where a ball's centre projects (px) and the sine of its angular radius, R / distance."""

    u: float
    v: float
    sin_alpha: float


def ball_view(
    camera: PinholeCamera, u: float, v: float, area_px: float, rounds: int = 4
) -> BallView:
    """The ball seen with silhouette centroid (u, v) and area (px²), both in the ideal pinhole
    image of ``camera``: its centre's pixel and angular radius (:class:`BallView`).

    Scalar maths on Python floats (a few µs; numpy's per-call overhead was most of the cost):
    the same IEEE operations in the same order, numpy's hypot, which ``math.hypot`` does not
    always match to the last bit, and numpy's NaN and inf for a negative root or a division by
    zero (the camera's figures may be numpy's or Python's floats)."""
    x, y = (u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy
    rho = float(np.hypot(x, y))
    area = area_px / (camera.fx * camera.fy)
    if area <= 0.0:
        return BallView(u, v, 0.0)
    t = rho
    sin2_alpha = area / math.pi  # on the axis: A = π tan²α ≈ π sin²α
    for _ in range(rounds):
        # θ from ρ given α: ρ = 2t / (2cos²α − 2sin²α·t²), solved for t without cancellation
        a, b = 2.0 * (1.0 - sin2_alpha), 2.0 * sin2_alpha
        t = rho * a / (1.0 + _sqrt(1.0 + rho * rho * a * b))
        # α from A given θ: sin²α = (A/π)(cos²θ − sin²α)^{3/2} / cos α, a contraction
        cos2_theta = 1.0 / (1.0 + t * t)
        for _ in range(3):
            gap = max(cos2_theta - sin2_alpha, 1e-12)
            sin2_alpha = _divide(area / math.pi * gap**1.5, _sqrt(1.0 - sin2_alpha))
    scale = t / rho if rho > 0.0 else 1.0
    return BallView(
        float(camera.fx * (x * scale) + camera.cx),
        float(camera.fy * (y * scale) + camera.cy),
        _sqrt(sin2_alpha),
    )


def _divide(a: float, b: float) -> float:
    """a / b, and ±inf or NaN for b = 0 as numpy's."""
    if b != 0.0:
        return a / b
    return math.copysign(math.inf, a) if a != 0.0 else math.nan


def _sqrt(x: float) -> float:
    """√x, and NaN below 0 as numpy's: figures no ball could give (a ball wider than the
    view, say) come out NaN, which the observation's checks refuse, instead of raising."""
    return math.sqrt(x) if x >= 0.0 else math.nan
