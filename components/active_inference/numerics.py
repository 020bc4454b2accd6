"""Generic numerics of the generative models: pseudo-inverse, limit-aware pull, Jacobians.

Pure numpy, no I/O, nothing of the free energy itself: the arm and head models
(:mod:`.arm_model`, :mod:`.head_model`) turn a task-space pull into joint velocities with
these, and differentiate their attractors numerically.

- :func:`pseudo_inverse`: J⁺ = V Σ⁺ Uᵀ from the SVD J = U Σ Vᵀ, with singular values below an
  absolute cutoff (m/rad or px/rad) treated as zero.
- :func:`resolved_pull`: the joint velocities q̇ = J⁺ v (rad/s) for a task-space velocity v
  (m/s or px/s), with the joints that a belief limit blocks taken out of J.
- :func:`central_difference`: the Jacobian ∂fn/∂μ ≈ (fn(μ + h eᵢ) − fn(μ − h eᵢ)) / 2h column
  by column, h = :data:`FD_STEP` (rad); the error is O(h²).
- :func:`scale_to_limit`: a velocity scaled down as a whole, v · min(1, L / maxᵢ |vᵢ|), so its
  direction is kept and no entry exceeds L.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: Central-difference step for Jacobians of f (rad).
FD_STEP = 1e-5


def pseudo_inverse(jacobian: np.ndarray, cutoff: float) -> np.ndarray:
    """Moore–Penrose pseudo-inverse by SVD, J⁺ = V Σ⁺ Uᵀ, zeroing singular values < ``cutoff``.

    ``cutoff`` is absolute, in the Jacobian's units (m/rad or px/rad): near a singularity
    the ill-conditioned directions get no motion instead of an unbounded one.
    """
    u, s, vt = np.linalg.svd(jacobian, full_matrices=False)
    inverse = np.divide(1.0, s, out=np.zeros_like(s), where=s >= cutoff)
    return (vt.T * inverse) @ u.T


def resolved_pull(
    jacobian: np.ndarray,
    pull: np.ndarray,
    mu: np.ndarray,
    limits: tuple[np.ndarray, np.ndarray] | None,
    cutoff: float,
) -> np.ndarray:
    """Joint velocities J⁺·pull (rad/s) for a task-space velocity ``pull``, respecting limits.

    A joint whose belief sits at a limit while the result would push it further out gets no
    share (its column of J is zeroed and J⁺ recomputed), so the other joints take over
    instead of the pull being lost against the limit.
    """
    velocity = pseudo_inverse(jacobian, cutoff) @ pull
    if limits is None:
        return velocity
    lo, hi = limits
    free = np.ones(mu.size, dtype=bool)
    for _ in range(mu.size):
        blocked = free & (((mu <= lo) & (velocity < 0.0)) | ((mu >= hi) & (velocity > 0.0)))
        if not blocked.any():
            break
        free &= ~blocked
        velocity = pseudo_inverse(jacobian * free, cutoff) @ pull
        velocity[~free] = 0.0  # exactly: rounding must not nudge a blocked joint outwards
    return velocity


def central_difference(fn: Callable[[np.ndarray], np.ndarray], mu: np.ndarray) -> np.ndarray:
    """∂fn/∂μ (m × n) by central differences with step :data:`FD_STEP`."""
    mu = np.asarray(mu, dtype=float)
    columns = []
    for i in range(mu.size):
        step = np.zeros_like(mu)
        step[i] = FD_STEP
        columns.append((fn(mu + step) - fn(mu - step)) / (2.0 * FD_STEP))
    return np.column_stack(columns)


def scale_to_limit(velocity: np.ndarray, limit: float | None) -> np.ndarray:
    """``velocity`` scaled down as a whole (direction kept) so that no entry exceeds ``limit``."""
    peak = float(np.max(np.abs(velocity), initial=0.0))
    if limit is None or peak <= limit:
        return velocity
    return velocity * (limit / peak)
