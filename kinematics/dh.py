"""Standard (distal) Denavit–Hartenberg links.

A link with parameters (a, d, α, θ₀) and joint angle q has the transform

    H(q) = Rz(q + θ₀) · Tz(d) · Tx(a) · Rx(α)

from the frame before the link to the frame after it. The joint rotates about the z axis of
the frame *before* the link. Lengths in metres, angles in radians.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

#: Root frame → DH frame 0, the same for every iCub v1 chain.
H0: np.ndarray = np.array(
    [[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
H0.setflags(write=False)


@dataclass(frozen=True)
class DHLink:
    """One revolute DH link.

    ``coupling`` maps motor joint ids to coefficients: the link angle is
    q_link = Σ c_j · q_j. Most links follow one motor joint with coefficient 1; the eye pan
    follows eyes_version ± eyes_vergence / 2.
    """

    a: float
    d: float
    alpha: float
    offset: float
    min_angle: float
    max_angle: float
    coupling: Mapping[str, float] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """The id of the (first) motor joint that drives this link."""
        return next(iter(self.coupling))

    def fixed_transform(self) -> np.ndarray:
        """Rz(θ₀) · Tz(d) · Tx(a) · Rx(α): the part of H that does not depend on q."""
        return dh_transform(self.offset, self.d, self.a, self.alpha)


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Rz(θ) · Tz(d) · Tx(a) · Rx(α) as a 4×4 homogeneous matrix."""
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
