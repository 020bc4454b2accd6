"""The arm's generative model: the visual forward model g_v(μ) and the reaching attractor f(μ, ρ).

Belief μ over some joints of one arm's chain (by default torso_yaw, shoulder_roll,
shoulder_yaw, elbow); every other joint of the chain enters the forward model from its
encoder. g_v is the hand marker of the nominal body model (:func:`kinematics.nominal_model`):

- ``"3d"``: the marker's root-frame position (m), J = ∂g_v/∂μ (m/rad), as stereo sees it;
- ``"2d"``: the marker's left-eye pixel (px) at the head and torso encoders,
  J = ∂pixel/∂μ (px/rad), which also carries the camera when μ moves it (torso_yaw).

The controller may add a learned offset b̂ to g_v (:mod:`.visual_offset`): the real body's
bias as the model has learned it, in F's visual term and in the attractor alike; J is the
nominal one (b̂ does not depend on μ). The attractor pulls the predicted hand towards the
causal variable ρ (the object, in the same space) at gain ρ₄ (1/s):

    A(μ, ρ) = ρ₄ (ρ − g_v(μ))        f(μ, ρ) = J⁺(μ) A(μ, ρ)     (rad/s)

with J⁺ the SVD pseudo-inverse, respecting the belief limits
(:func:`~components.active_inference.numerics.resolved_pull`) and scaled down as a whole
to at most ``speed_limit`` per joint: far from the target ρ₄ (ρ − g_v) asks for speeds the
body cannot make, and the −I term would then drag the belief far ahead of the body (into
the wild part of the 2-D projection). Its Jacobian ∂f/∂μ, when
asked for, is the central difference of f: it includes the derivative of J⁺, which the
closed form −ρ₄ J⁺J (exact only where A = 0) leaves out.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from components.active_inference.free_energy import Prediction
from components.active_inference.numerics import (
    central_difference,
    resolved_pull,
    scale_to_limit,
)
from kinematics import ICubModel, PinholeCamera, nominal_model
from kinematics.camera import ICUB_SIM_CAMERA

Space = Literal["3d", "2d"]


@dataclass(frozen=True)
class ArmModel:
    """g_v and f for one arm; ``joints`` are the belief's joint ids, in belief order."""

    arm: Literal["right", "left"]
    joints: tuple[str, ...]
    space: Space = "3d"
    attractor_gain: float = 1.0
    pinv_cutoff: float = 1e-4
    #: Belief limits (rad, per joint) the attractor respects; None: no limits.
    limits: tuple[np.ndarray, np.ndarray] | None = None
    #: Largest joint speed f may ask for (rad/s), direction kept; None: unbounded.
    speed_limit: float | None = None
    body: ICubModel = field(default_factory=nominal_model)
    camera: PinholeCamera = ICUB_SIM_CAMERA
    eye: Literal["left", "right"] = "left"

    @property
    def visual_size(self) -> int:
        """Dimension of the visual feature: 3 (m) or 2 (px)."""
        return 3 if self.space == "3d" else 2

    def configuration(self, mu: np.ndarray, encoders: Mapping[str, float]) -> dict[str, float]:
        """Encoders (rad) with the belief's joints replaced by μ."""
        q = dict(encoders)
        q.update(zip(self.joints, mu.tolist(), strict=True))
        return q

    def hand(self, mu: np.ndarray, encoders: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """(g_v(μ), ∂g_v/∂μ): the predicted hand marker and its Jacobian in ``space``."""
        q = self.configuration(mu, encoders)
        p, dp = self.body.marker_jacobian(self.arm, q, self.joints)
        if self.space == "3d":
            return p, dp
        return self.body.pixel_jacobian(self.eye, self.camera, q, p, self.joints, dp)

    def g_v(self, mu: np.ndarray, encoders: Mapping[str, float]) -> np.ndarray:
        """g_v(μ) alone, without the Jacobian :meth:`hand` also computes."""
        q = self.configuration(mu, encoders)
        p = self.body.marker_position(self.arm, q)
        return p if self.space == "3d" else self.body.pixel(self.eye, self.camera, q, p)

    def attractor(
        self,
        mu: np.ndarray,
        encoders: Mapping[str, float],
        rho: Sequence[float],
        offset: np.ndarray | float = 0.0,
    ) -> np.ndarray:
        """f(μ, ρ) = J⁺(μ) ρ₄ (ρ − g_v(μ)) (rad/s), g_v the nominal hand plus ``offset``."""
        mu = np.asarray(mu, dtype=float)
        g, jac = self.hand(mu, encoders)
        return self._attractor(mu, g + offset, jac, rho)

    def _attractor(
        self, mu: np.ndarray, g: np.ndarray, jac: np.ndarray, rho: Sequence[float]
    ) -> np.ndarray:
        pull = self.attractor_gain * (np.asarray(rho, dtype=float) - g)
        velocity = resolved_pull(jac, pull, mu, self.limits, self.pinv_cutoff)
        return scale_to_limit(velocity, self.speed_limit)

    def predict(
        self,
        mu: np.ndarray,
        encoders: Mapping[str, float],
        rho: Sequence[float] | None,
        exact_attractor_gradient: bool,
        offset: np.ndarray | float = 0.0,
    ) -> Prediction:
        """Everything F needs at μ, g_v the nominal hand plus the learned ``offset`` (m or px,
        :mod:`.visual_offset`). Without a target (ρ None) there is no pull: f = 0."""
        mu = np.asarray(mu, dtype=float)
        g, jac = self.hand(mu, encoders)
        g = g + offset
        n = mu.size
        if rho is None:
            df = np.zeros((n, n)) if exact_attractor_gradient else None
            return Prediction(np.zeros(n), g, jac, df)
        f = self._attractor(mu, g, jac, rho)
        df = None
        if exact_attractor_gradient:
            df = central_difference(lambda m: self.attractor(m, encoders, rho, offset), mu)
        return Prediction(f, g, jac, df)
