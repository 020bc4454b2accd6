"""The Laplace-encoded variational free energy of the seed model, its gradients and one Euler step.

Pure numpy, no I/O, independent of what the joints move (arm or head): the body-specific
parts (the visual forward model g_v and the attractor f) arrive as a :class:`Prediction`.

With belief μ ∈ Rⁿ (rad), its first-order dynamics μ′ (rad/s), encoders s_p (rad), a visual
feature s_v (m or px) and the attractor dynamics f(μ, ρ) (rad/s), dropping the constant
log-determinant terms:

    F = ½ |s_p − μ|² / Σ_p + ½ |s_v − g_v(μ)|² / Σ_v + ½ |μ′ − f(μ, ρ)|² / Σ_μ

with variances Σ_p (rad², a scalar or one per joint), Σ_v (m² or px²) and Σ_μ ((rad/s)²). A
missing sensor (its term switched off, or the hand not seen) drops its term. The gradients, as
in the paper:

    ∂F/∂μ  = −(s_p − μ)/Σ_p − (∂g_v/∂μ)ᵀ (s_v − g_v)/Σ_v − (∂f/∂μ)ᵀ (μ′ − f)/Σ_μ
    ∂F/∂μ′ =  (μ′ − f)/Σ_μ
    ∂F/∂a  =  (∂s_p/∂a)ᵀ (s_p − μ)/Σ_p + (∂s_v/∂a)ᵀ (s_v − g_v)/Σ_v

Action a (rad/s) is a joint velocity held for one period T, so q_{k+1} = q_k + a·T gives
∂s_p/∂a = T·I and ∂s_v/∂a = T·∂g_v/∂μ. The authors' code replaced ∂f/∂μ by −I; a
:class:`Prediction` without ``df_dmu`` means that simplification (the attractor term of
∂F/∂μ is then (μ′ − f)/Σ_μ, not the gradient of F).

Optionally (not in the paper) the encoders' velocity s_p′ (rad/s) senses μ′: a term
½ |s_p′ − μ′|² / Σ_p′, Σ_p′ in (rad/s)². Under velocity control s_p′ = a, so ∂s_p′/∂a = I;
the term adds −(s_p′ − μ′)/Σ_p′ to ∂F/∂μ′ and (s_p′ − μ′)/Σ_p′ to ∂F/∂a, so the action
also tracks the belief's velocity, which damps the reach.

Updates (first-order Euler over dt):

    μ ← μ + dt (μ′ − ∂F/∂μ)        μ′ ← μ′ − dt k_μ′ ∂F/∂μ′        a ← a − dt k_a ∂F/∂a

k_μ′ (dimensionless) and k_a (per joint, dimensionless) scale the descent rates; the authors'
"Σ = 1 for μ̇′" with Σ_μ = 0.1 is k_μ′ = 0.1 here, which keeps one F for every gradient.

With learned variances (:mod:`.precisions`) F keeps the log-determinant terms that fixed
variances let us drop: ½ ln Σ per component of each present term,

    F_Σ = F + ½ Σᵢ ln Σ_p,ᵢ + (n_v/2) ln Σ_v + (n/2) ln Σ_μ (+ (n/2) ln Σ_p′)

(n joints, n_v = 3 or 2 visual components), so that each Σ has a finite optimum: for one
term with error e of n components and a scalar Σ (dimensionless F, Σ in its sensor's squared
unit),

    ∂F_Σ/∂Σ = ½ (n/Σ − |e|²/Σ²)        zero at Σ = |e|²/n, the error's mean square.

Per joint, ∂F_Σ/∂Σ_p,ᵢ = ½ (1/Σ_p,ᵢ − e_p,ᵢ²/Σ_p,ᵢ²). The log terms do not depend on μ, μ′ or
a, so the gradients above are those of F_Σ too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Variances:
    """Σ_p (rad²; one for every joint, or an array of one per joint), Σ_v (m² in 3-D, px² in
    2-D), Σ_μ and Σ_p′ ((rad/s)²)."""

    proprio: float | np.ndarray
    visual: float
    dynamics: float
    velocity: float = 1.0

    def __post_init__(self) -> None:
        for name in ("proprio", "visual", "dynamics", "velocity"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.size == 0 or not (np.all(np.isfinite(value)) and np.all(value > 0)):
                raise ValueError(f"variance {name} must be positive and finite, got {value}")


@dataclass(frozen=True)
class Prediction:
    """The generative model evaluated at one belief μ.

    ``g_v`` (n_v) and ``dg_v`` (n_v × n) are the visual forward model and its Jacobian, None
    when there is no visual term; ``f`` (n, rad/s) is the attractor dynamics and ``df_dmu``
    (n × n) its Jacobian, None for the authors' −I simplification.
    """

    f: np.ndarray
    g_v: np.ndarray | None = None
    dg_v: np.ndarray | None = None
    df_dmu: np.ndarray | None = None


@dataclass(frozen=True)
class Sensation:
    """Sensory input of one update (None: no such term): encoders s_p (rad), the visual
    feature s_v (m or px) and the encoders' velocity s_p′ (rad/s)."""

    s_p: np.ndarray | None
    s_v: np.ndarray | None = None
    s_p_dot: np.ndarray | None = None


@dataclass(frozen=True)
class State:
    """The internal state: belief μ (rad), its dynamics μ′ (rad/s) and the action a (rad/s)."""

    mu: np.ndarray
    mu_dot: np.ndarray
    action: np.ndarray

    @classmethod
    def at(cls, mu: np.ndarray) -> State:
        """A belief at rest at ``mu``."""
        mu = np.asarray(mu, dtype=float)
        return cls(mu.copy(), np.zeros_like(mu), np.zeros_like(mu))


@dataclass(frozen=True)
class Errors:
    """Prediction errors: s_p − μ (rad), s_v − g_v (m or px), μ′ − f and s_p′ − μ′ (rad/s)."""

    proprio: np.ndarray | None
    visual: np.ndarray | None
    dynamics: np.ndarray
    velocity: np.ndarray | None = None


@dataclass(frozen=True)
class Gradients:
    """∂F/∂μ, ∂F/∂μ′ and ∂F/∂a."""

    mu: np.ndarray
    mu_dot: np.ndarray
    action: np.ndarray


def errors(state: State, sensation: Sensation, prediction: Prediction) -> Errors:
    """The three prediction errors; a term without its sensor gives None."""
    visual = None
    if sensation.s_v is not None and prediction.g_v is not None:
        visual = sensation.s_v - prediction.g_v
    proprio = None if sensation.s_p is None else sensation.s_p - state.mu
    velocity = None if sensation.s_p_dot is None else sensation.s_p_dot - state.mu_dot
    return Errors(proprio, visual, state.mu_dot - prediction.f, velocity)


def free_energy(e: Errors, variances: Variances) -> float:
    """F (dimensionless) of the prediction errors ``e``: each present term's ½ |e|² / Σ."""
    total = 0.5 * float(e.dynamics.dot(e.dynamics)) / variances.dynamics
    if e.proprio is not None:
        if isinstance(variances.proprio, np.ndarray):  # one Σ_p per joint
            total += 0.5 * float(np.sum(e.proprio * e.proprio / variances.proprio))
        else:
            total += 0.5 * float(e.proprio.dot(e.proprio)) / variances.proprio
    if e.visual is not None:
        total += 0.5 * float(e.visual.dot(e.visual)) / variances.visual
    if e.velocity is not None:
        total += 0.5 * float(e.velocity.dot(e.velocity)) / variances.velocity
    return total


def log_variance_terms(e: Errors, variances: Variances) -> float:
    """F_Σ − F: ½ ln Σ per component of each present term (the module docstring)."""
    total = 0.5 * e.dynamics.size * np.log(variances.dynamics)
    if e.proprio is not None:
        total += 0.5 * float(np.sum(np.broadcast_to(np.log(variances.proprio), e.proprio.shape)))
    if e.visual is not None:
        total += 0.5 * e.visual.size * np.log(variances.visual)
    if e.velocity is not None:
        total += 0.5 * e.velocity.size * np.log(variances.velocity)
    return float(total)


def free_energy_with_variances(e: Errors, variances: Variances) -> float:
    """F_Σ = F + the log-variance terms: the free energy that learned variances descend."""
    return free_energy(e, variances) + log_variance_terms(e, variances)


@dataclass(frozen=True)
class VarianceGradients:
    """∂F_Σ/∂Σ of each term (None: the term is absent): per joint for Σ_p (1/rad²), and
    scalars for Σ_v (1/m² or 1/px²), Σ_μ and Σ_p′ (1/(rad/s)²)."""

    proprio: np.ndarray | None
    visual: float | None
    dynamics: float
    velocity: float | None


def variance_gradients(e: Errors, variances: Variances) -> VarianceGradients:
    """∂F_Σ/∂Σ = ½ (n/Σ − |e|²/Σ²) per term, per joint for Σ_p (the module docstring)."""

    def term(error: np.ndarray | None, variance: float) -> float | None:
        if error is None:
            return None
        return 0.5 * (error.size / variance - float(error.dot(error)) / variance**2)

    proprio = None
    if e.proprio is not None:
        sigma_p = np.broadcast_to(np.asarray(variances.proprio, dtype=float), e.proprio.shape)
        proprio = 0.5 * (1.0 / sigma_p - e.proprio**2 / sigma_p**2)
    return VarianceGradients(
        proprio,
        term(e.visual, variances.visual),
        term(e.dynamics, variances.dynamics),
        term(e.velocity, variances.velocity),
    )


def gradients(e: Errors, prediction: Prediction, variances: Variances, period: float) -> Gradients:
    """∂F/∂μ, ∂F/∂μ′, ∂F/∂a (the module docstring's equations) at the prediction errors ``e``
    of ``prediction``; ``period`` is T (s).

    The sensory terms share their weighted errors: with w = (s_p − μ)/Σ_p + Jᵀ (s_v − g_v)/Σ_v,
    ∂F/∂μ = −w − (∂f/∂μ)ᵀ (μ′ − f)/Σ_μ and ∂F/∂a = T·w (+ the velocity term).
    """
    weighted_dynamics = e.dynamics / variances.dynamics
    if prediction.df_dmu is None:
        d_mu = weighted_dynamics  # −(−I)ᵀ (μ′ − f)/Σ_μ
    else:
        d_mu = -prediction.df_dmu.T.dot(weighted_dynamics)
    sensory = None
    if e.proprio is not None:
        sensory = e.proprio / variances.proprio
    if e.visual is not None:
        weighted = prediction.dg_v.T.dot(e.visual / variances.visual)
        sensory = weighted if sensory is None else sensory + weighted
    if sensory is None:
        d_action = np.zeros_like(weighted_dynamics)
    else:
        d_mu = d_mu - sensory
        d_action = period * sensory
    d_mu_dot = weighted_dynamics
    if e.velocity is not None:
        weighted = e.velocity / variances.velocity
        d_mu_dot = d_mu_dot - weighted
        d_action = d_action + weighted
    return Gradients(d_mu, d_mu_dot, d_action)


@dataclass(frozen=True)
class StepLimits:
    """Box limits applied after each step: belief (rad), |μ′| (rad/s) and |a| (rad/s)."""

    mu_min: np.ndarray
    mu_max: np.ndarray
    mu_dot_max: float
    action_max: float


def euler_step(
    state: State,
    grads: Gradients,
    dt: float,
    mu_dot_gain: float,
    action_gain: np.ndarray,
    limits: StepLimits,
) -> State:
    """One Euler step of μ̇ = μ′ − ∂F/∂μ, μ̇′ = −k_μ′ ∂F/∂μ′, ȧ = −k_a ∂F/∂a, then the limits."""
    mu = state.mu + dt * (state.mu_dot - grads.mu)
    mu_dot = state.mu_dot - dt * mu_dot_gain * grads.mu_dot
    action = state.action - dt * action_gain * grads.action
    return State(
        _clip(mu, limits.mu_min, limits.mu_max),
        _clip(mu_dot, -limits.mu_dot_max, limits.mu_dot_max),
        _clip(action, -limits.action_max, limits.action_max),
    )


def _clip(x: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    """np.clip(x, lo, hi), which is min(max(x, lo), hi), without its Python wrapper: that costs
    more than the two ufuncs on a 4-vector."""
    return np.minimum(np.maximum(x, lo), hi)
