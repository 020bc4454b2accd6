"""Rigid frames as Python floats, for the kinematics the controllers evaluate every tick.

A :data:`Frame` is the 12 floats (x₀, x₁, x₂, y₀, y₁, y₂, z₀, z₁, z₂, o₀, o₁, o₂): the unit
axes x, y, z and the origin o (m) of a frame in its parent frame, i.e. the homogeneous
transform [x y z o; 0 0 0 1]. Composing and applying such transforms is a few dozen flops.
Kept on floats from a chain's frames to a camera's pixel, the per-tick kinematics spends no
numpy call (about a microsecond each, most of the cost at this size) on a 3-vector or a
4×4 product; numpy comes in for the results (points, Jacobians) the models use.
"""

from __future__ import annotations

import numpy as np

Frame = tuple[float, ...]


def from_matrix(matrix: np.ndarray) -> Frame:
    """A 4×4 homogeneous transform as a :data:`Frame`."""
    return tuple(matrix[:3].T.ravel().tolist())


def to_matrix(frame: Frame) -> np.ndarray:
    """A :data:`Frame` as a 4×4 homogeneous transform."""
    x0, x1, x2, y0, y1, y2, z0, z1, z2, o0, o1, o2 = frame
    rows = (x0, y0, z0, o0, x1, y1, z1, o1, x2, y2, z2, o2, 0.0, 0.0, 0.0, 1.0)
    return np.array(rows).reshape(4, 4)  # flat: a third cheaper than nested lists


def inverse_rotation(frame: Frame) -> np.ndarray:
    """Rᵀ (3×3), the rotation from the parent frame into ``frame``: its rows are x, y, z."""
    return np.array(frame[:9]).reshape(3, 3)


def apply(frame: Frame, l0: float, l1: float, l2: float) -> tuple[float, float, float]:
    """The parent-frame position of the point (l0, l1, l2) given in ``frame``: o + R l."""
    x0, x1, x2, y0, y1, y2, z0, z1, z2, o0, o1, o2 = frame
    return (
        o0 + x0 * l0 + y0 * l1 + z0 * l2,
        o1 + x1 * l0 + y1 * l1 + z1 * l2,
        o2 + x2 * l0 + y2 * l1 + z2 * l2,
    )


def apply_inverse(frame: Frame, p0: float, p1: float, p2: float) -> tuple[float, float, float]:
    """The point (p0, p1, p2) of the parent frame given in ``frame``: Rᵀ (p − o)."""
    x0, x1, x2, y0, y1, y2, z0, z1, z2, o0, o1, o2 = frame
    r0, r1, r2 = p0 - o0, p1 - o1, p2 - o2
    return (
        x0 * r0 + x1 * r1 + x2 * r2,
        y0 * r0 + y1 * r1 + y2 * r2,
        z0 * r0 + z1 * r1 + z2 * r2,
    )


def compose(a: Frame, b: Frame) -> Frame:
    """a · b: the frame ``b``, given in frame ``a``, in a's parent frame."""
    bx0, bx1, bx2, by0, by1, by2, bz0, bz1, bz2, bo0, bo1, bo2 = b
    return (
        *_rotate(a, bx0, bx1, bx2),
        *_rotate(a, by0, by1, by2),
        *_rotate(a, bz0, bz1, bz2),
        *apply(a, bo0, bo1, bo2),
    )


def _rotate(frame: Frame, v0: float, v1: float, v2: float) -> tuple[float, float, float]:
    """R v: a direction given in ``frame``, in the parent frame."""
    x0, x1, x2, y0, y1, y2, z0, z1, z2 = frame[:9]
    return (
        x0 * v0 + y0 * v1 + z0 * v2,
        x1 * v0 + y1 * v1 + z1 * v2,
        x2 * v0 + y2 * v1 + z2 * v2,
    )
