"""The arm's learned visual offset: the model's own estimate of how far its body is off.

Pure numpy, no I/O. The nominal forward model g(μ) (the marker of the nominal body, in m or
px) differs from the real body by a bias b(q) (link lengths, encoder zeros, the marker, the
camera mount). Without a term for it the descent settles where the encoders and vision
share that bias: with s_v = g(s_p) + b and J = ∂g/∂μ, ∂F/∂μ = 0 and f = 0 (the predicted
hand on ρ) give, to first order,

    s_v − ρ = (I + Σ_p/Σ_v J Jᵀ)⁻¹ b

a steady offset of the seen hand from the target, largest along J's small singular values
(far targets, a stretched arm: 7 px of a 17 px bias at σ_min = 49 px/rad, Σ_p 1, Σ_v 2000).

The model learns b as an offset b̂ of its visual prediction, g_v(μ) = g(μ) + b̂, which
enters both F's visual term and the attractor A = ρ₄ (ρ − g_v(μ)). Descending F,

    ∂F/∂b̂ = −(s_v − g_v(μ)) / Σ_v        b̂ ← b̂ − dt k_b ∂F/∂b̂,  k_b = Σ_v / τ_b

that is b̂ ← b̂ + dt e_v / τ_b with e_v = s_v − g_v(μ) the visual prediction error and τ_b (s)
the time it takes to learn a step in the bias. At rest e_v = 0, so ∂F/∂μ = 0 leaves
μ = s_p (the belief agrees with both senses) and f = 0 puts g(μ) + b̂ = s_v on ρ: the
seen hand ends on the target, whatever b. b̂ keeps its value while the hand is unseen (the
model still knows its bias) and is no more than ``limit`` in size (m or px): a wrong
detection held for long cannot teach it an arbitrary one.
"""

from __future__ import annotations

import numpy as np


def learned_offset(
    offset: np.ndarray, visual_error: np.ndarray | None, dt: float, time: float, limit: float
) -> np.ndarray:
    """b̂ after one step of dt (s) on the visual prediction error e_v (None: the hand unseen,
    b̂ kept), learning time τ_b = ``time`` (s), the result scaled down to at most ``limit``
    in norm (its direction kept)."""
    if visual_error is None:
        return offset
    new = offset + (dt / time) * visual_error
    size = float(np.linalg.norm(new))
    return new if size <= limit else new * (limit / size)
