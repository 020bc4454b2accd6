"""One controller's descent on the free energy, ticked by simulation time.

What the arm and the head controllers share: the internal state (μ, μ′, a), set at rest on
the encoders by :meth:`Descent.reset`, and per tick the Euler step size dt (s of sim time
since the previous tick; one period T when that is not in (0, 5T], e.g. after a pause or a
robot restart) and one step of :func:`.free_energy.euler_step` on the gradients of F for the
tick's sensation and prediction.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from components.active_inference.free_energy import (
    Errors,
    Prediction,
    Sensation,
    State,
    StepLimits,
    Variances,
    errors,
    euler_step,
    free_energy,
    gradients,
)
from components.active_inference.params import CommonParams, retuned, runtime_parameters
from components.active_inference.precisions import SensorPrecisions
from protocols.services import Parameter

#: Longest gap between ticks (in periods) still integrated as it is.
MAX_GAP_PERIODS = 5.0


@dataclass(frozen=True)
class Step:
    """One tick's outcome: the new state, F at the tick's state, and its prediction errors."""

    state: State
    free_energy: float
    errors: Errors

    def belief_vectors(self, encoders: np.ndarray) -> dict[str, np.ndarray | None]:
        """The tick's fields of a :class:`protocols.messages.Belief`: the new μ, μ′ and a, the
        encoders s_p (rad) and every prediction error of F, so that F can be rebuilt from it."""
        return {
            "mu": self.state.mu,
            "mu_dot": self.state.mu_dot,
            "action": self.state.action,
            "encoders": encoders,
            "error_proprio": self.errors.proprio,
            "error_dynamics": self.errors.dynamics,
            "error_visual": self.errors.visual,
            "error_velocity": self.errors.velocity,
        }


class Descent:
    """The state (μ, μ′, a) and its Euler steps; ``state`` is None until the first reset."""

    def __init__(
        self,
        period: float,
        variances: Variances,
        mu_dot_gain: float,
        action_gain: np.ndarray,
        limits: StepLimits,
    ) -> None:
        self.period = period
        self.variances = variances
        self.mu_dot_gain = mu_dot_gain
        self.action_gain = action_gain
        self.limits = limits
        self.state: State | None = None
        self._last_t = 0.0
        #: Learned variances (``learn_precisions``), which then replace ``variances`` in F.
        self.learned: SensorPrecisions | None = None

    @classmethod
    def from_params(cls, params: CommonParams, limits: StepLimits) -> Descent:
        """The descent the parameters set: period T, the variances, k_μ′ and k_a; ``limits``."""
        return cls(params.period, params.variances(), params.mu_dot_gain, params.gains(), limits)

    def retune(self, params: CommonParams) -> None:
        """Step with the variances, k_μ′ and k_a of ``params`` from now on (the period and the
        limits stay those it was built with)."""
        self.variances = params.variances()
        self.mu_dot_gain = params.mu_dot_gain
        self.action_gain = params.gains()

    def reset(self, t: float, encoders: np.ndarray) -> None:
        """Belief at rest at the encoders (rad), clipped into the belief limits."""
        self.state = State.at(np.clip(encoders, self.limits.mu_min, self.limits.mu_max))
        self._last_t = t

    def tick(self, t: float) -> float:
        """The step size dt (s) of the tick at sim time ``t``."""
        dt = t - self._last_t
        self._last_t = t
        return dt if 0.0 < dt <= MAX_GAP_PERIODS * self.period else self.period

    def step(self, sensation: Sensation, prediction: Prediction, dt: float) -> Step:
        """One Euler step from the current state (which becomes the returned one)."""
        state = self.state
        if state is None:
            raise RuntimeError("Descent.step before reset")
        variances = self.current_variances()
        e = errors(state, sensation, prediction)
        grads = gradients(e, prediction, variances, self.period)
        new = euler_step(state, grads, dt, self.mu_dot_gain, self.action_gain, self.limits)
        self.state = new
        return Step(new, free_energy(e, variances), e)

    def current_variances(self) -> Variances:
        """The variances of F now: the parameters', or the learned ones."""
        return self.variances if self.learned is None else self.learned.variances(self.variances)


class RuntimeParameters:
    """The runtime parameters (:mod:`components.control.parameters`) of a controller built of
    ``params``, a ``descent`` on them and a ``model`` with an ``attractor_gain``: the arm's
    and the head's."""

    params: Any
    descent: Descent
    model: Any

    def parameters(self) -> list[Parameter]:
        return runtime_parameters(self.params)

    def set_parameter(self, name: str, value: float) -> None:
        self.params = retuned(self.params, name, value)
        self.descent.retune(self.params)
        if self.descent.learned is not None:
            self.descent.learned.retune(self.params)
        self.model = dataclasses.replace(self.model, attractor_gain=self.params.attractor_gain)
