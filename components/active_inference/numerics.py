"""Generic numerics of the generative models: pseudo-inverse, limit-aware pull, Jacobians.

Pure numpy, no I/O, nothing of the free energy itself: the arm and head models
(:mod:`.arm_model`, :mod:`.head_model`) turn a task-space pull into joint velocities with
these, and differentiate their attractors numerically.

- :func:`pseudo_inverse`: J⁺ = V Σ⁺ Uᵀ from the SVD J = U Σ Vᵀ, with singular values below an
  absolute cutoff (m/rad or px/rad) treated as zero.
- :func:`pseudo_inverse_times`: J⁺ v without the SVD where that is the same: for a wide J of
  2 or 3 rows whose singular values provably all clear the cutoff, J⁺ = Jᵀ (J Jᵀ)⁻¹ and
  (J Jᵀ)⁻¹ v is the adjugate's closed form.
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


def pseudo_inverse_times(jacobian: np.ndarray, vector: np.ndarray, cutoff: float) -> np.ndarray:
    """J⁺ v, J⁺ as :func:`pseudo_inverse` has it (singular values < ``cutoff`` zeroed).

    For a J of m = 2 or 3 rows and at least m columns with Gram matrix A = J Jᵀ: every
    eigenvalue of A is at most tr A, so λ_min(A) = σ_min(J)² ≥ det A / (tr A)^(m−1). When that
    bound proves σ_min ≥ cutoff, no singular value is cut and J⁺ v = Jᵀ A⁻¹ v, with A⁻¹ v in
    the adjugate's closed form: a few dozen flops instead of an SVD (the controllers'
    Jacobians are 3×4, 2×4 and 2×3). Going through A costs κ(J)² ε of relative precision, so
    the bound must also prove κ(J)² ≤ 1/:data:`GRAM_CONDITION` (det A ≥ GRAM_CONDITION ·
    (tr A)^m). Anything else takes the SVD.
    """
    rows, columns = jacobian.shape
    if rows in (2, 3) and rows <= columns:
        solved = _solve_gram(jacobian.dot(jacobian.T).tolist(), vector.tolist(), cutoff)
        if solved is not None:
            return jacobian.T.dot(solved)
    return pseudo_inverse(jacobian, cutoff).dot(vector)


#: The least λ_min/λ_max of J Jᵀ (1/κ(J)²) the closed form of :func:`pseudo_inverse_times`
#: accepts: its result is then within about κ² ε ≈ 2e-10 (relative) of the SVD's. The arm's
#: 3-D Jacobian has κ ≈ 3–10 over the prism; the 2-D one reaches 10⁴ near the belief limits.
GRAM_CONDITION = 1e-6


def _solve_gram(gram: list[list[float]], v: list[float], cutoff: float) -> list[float] | None:
    """A⁻¹ v for a symmetric positive semi-definite 2×2 or 3×3 A (its upper triangle is read),
    or None unless det A ≥ (tr A)^(m−1) · max(cutoff², GRAM_CONDITION · tr A) > 0."""
    floor = cutoff * cutoff
    if len(gram) == 2:
        (a, b), (_, d) = gram
        det = a * d - b * b
        trace = a + d
        if not (det > 0.0 and det >= max(floor, GRAM_CONDITION * trace) * trace):
            return None
        return [(d * v[0] - b * v[1]) / det, (a * v[1] - b * v[0]) / det]
    (a, b, c), (_, d, e), (_, _, f) = gram
    # The adjugate's entries (A symmetric, so is its adjugate).
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    det = a * c00 + b * c01 + c * c02
    trace = a + d + f
    if not (det > 0.0 and det >= max(floor, GRAM_CONDITION * trace) * trace * trace):
        return None
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    return [
        (c00 * v[0] + c01 * v[1] + c02 * v[2]) / det,
        (c01 * v[0] + c11 * v[1] + c12 * v[2]) / det,
        (c02 * v[0] + c12 * v[1] + c22 * v[2]) / det,
    ]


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
    velocity = pseudo_inverse_times(jacobian, pull, cutoff)
    if limits is None:
        return velocity
    lo, hi = limits
    at_lower, at_upper = mu <= lo, mu >= hi
    # np.count_nonzero, not ndarray.any: a third of the call cost on a 4-vector.
    if not np.count_nonzero(at_lower | at_upper):
        return velocity  # no joint at a limit (the usual case): nothing can be blocked
    free = np.ones(mu.size, dtype=bool)
    for _ in range(mu.size):
        blocked = free & ((at_lower & (velocity < 0.0)) | (at_upper & (velocity > 0.0)))
        if not np.count_nonzero(blocked):
            break
        free &= ~blocked
        velocity = pseudo_inverse_times(jacobian * free, pull, cutoff)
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
    # On Python floats: numpy's max of |v| costs several times more for a 4-vector.
    values = velocity.tolist()
    if any(x != x for x in values):
        return np.full_like(velocity, np.nan)  # NaN anywhere: all NaN, as numpy's max gave
    peak = max(map(abs, values), default=0.0)
    if limit is None or peak <= limit:
        return velocity
    return velocity * (limit / peak)
