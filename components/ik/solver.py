"""Inverse kinematics of the hand marker on the nominal model (the paper's iKin baseline).

For a root-frame target x (m), find joint angles q of some joints of one arm's chain (the
others held at their encoders) within box limits that minimise

    E(q) = ½ |g(q) − x|² + ½ λ |q − q₀|²          ∇E = Jᵀ (g(q) − x) + λ (q − q₀)

with g the marker's forward kinematics of :func:`kinematics.nominal_model`, J = ∂g/∂q, q₀ the
start (the current encoders) and λ (m²/rad²) a small weight that picks, among the many
solutions of a redundant arm, one near the start, as iKin does by starting from the current
pose. λ = 1e-6 shifts the optimum by about λ |Δq| / σ_min(J)² ≈ 10 µm. scipy's SLSQP does
the work; when the start cannot reach within ``tolerance`` (a local minimum, a joint stuck at
a limit), a few deterministic restarts from spread starts keep the best.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.optimize import minimize

from kinematics import ICubModel, nominal_model


@dataclass(frozen=True)
class IkSolution:
    joints: tuple[str, ...]
    q: np.ndarray  #: rad, per joint
    residual: float  #: |g(q) − x| (m)
    solve_time: float  #: wall-clock seconds
    starts: int  #: optimiser runs used

    def as_dict(self) -> dict[str, float]:
        return dict(zip(self.joints, (float(x) for x in self.q), strict=True))


@dataclass(frozen=True)
class IkSolver:
    arm: Literal["right", "left"]
    joints: tuple[str, ...]
    lower: np.ndarray  #: rad
    upper: np.ndarray  #: rad
    body: ICubModel = field(default_factory=nominal_model)
    regularisation: float = 1e-6  #: λ (m²/rad²)
    tolerance: float = 1e-4  #: m: a start that ends within this needs no restart
    restarts: int = 4

    def marker(self, q: np.ndarray, encoders: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """(g(q), ∂g/∂q) with the solved joints at ``q`` and the rest at ``encoders``."""
        config = dict(encoders)
        config.update(zip(self.joints, (float(x) for x in q), strict=True))
        return self.body.marker_jacobian(self.arm, config, self.joints)

    def solve(self, target: Sequence[float], encoders: Mapping[str, float]) -> IkSolution:
        """The joint angles that bring the marker closest to ``target`` (root frame, m)."""
        start_time = time.perf_counter()
        x = np.asarray(target, dtype=float)
        q0 = np.clip([encoders.get(j, 0.0) for j in self.joints], self.lower, self.upper)
        best_q, best_residual, runs = q0, np.inf, 0
        for start in self._starts(q0):
            runs += 1
            q = self._minimise(x, start, q0, encoders)
            residual = float(np.linalg.norm(self.marker(q, encoders)[0] - x))
            if residual < best_residual:
                best_q, best_residual = q, residual
            if best_residual <= self.tolerance:
                break
        return IkSolution(
            self.joints, best_q, best_residual, time.perf_counter() - start_time, runs
        )

    def _starts(self, q0: np.ndarray) -> list[np.ndarray]:
        rng = np.random.default_rng(0)
        spread = [rng.uniform(self.lower, self.upper) for _ in range(self.restarts)]
        return [q0, 0.5 * (self.lower + self.upper), *spread]

    def _minimise(
        self, x: np.ndarray, start: np.ndarray, q0: np.ndarray, encoders: Mapping[str, float]
    ) -> np.ndarray:
        lam = self.regularisation

        def energy(q: np.ndarray) -> tuple[float, np.ndarray]:
            g, jac = self.marker(q, encoders)
            error, step = g - x, q - q0
            value = 0.5 * float(error @ error) + 0.5 * lam * float(step @ step)
            return value, jac.T @ error + lam * step

        result = minimize(
            energy,
            start,
            jac=True,
            method="SLSQP",
            bounds=list(zip(self.lower, self.upper, strict=True)),
            options={"ftol": 1e-16, "maxiter": 200},
        )
        return np.clip(result.x, self.lower, self.upper)
