"""Variances learned online by descent on the free energy, and sensor faults flagged from them.

Pure numpy, no I/O. A *channel* is one sensory term's share of F with its own variance Σ:
one encoder (``encoder:<joint id>``, Σ_p,ᵢ in rad², one component) or the seen hand
(``vision``, Σ_v in m² or px², 3 or 2 components). Each tick a channel is *present* (its
error e, of n components, is in F), *missing while expected* (no observation although the
model predicts one: the hand in view but not seen), or *missing* (nothing expected either:
the hand out of view).

**Learning.** F_Σ = F + ½ ln Σ per component (:mod:`.free_energy`) has ∂F_Σ/∂Σ =
½ (n/Σ − |e|²/Σ²). The descent is in λ = ln Σ, which keeps Σ positive and makes the rate
scale-free (the same κ for rad², m² and px²), preconditioned by the inverse Fisher
information of λ, n/2 (a natural gradient: each channel then moves at the same pace whatever
its n):

    λ̇ = −κ (2/n) ∂F_Σ/∂λ = κ (m/Σ − 1),     m = the filtered mean square |e|²/n

with κ (1/s) the rate. Σ settles where m = Σ. The squared error is low-passed first,
m ← m + (dt/τ)(|e|²/n − m) with time constant τ (s), because one sample of |e|²/Σ is a χ²
draw (for n = 1 its standard deviation is √2 times its mean, and one outlier of 20 σ would
multiply Σ by e^(κ·400·dt)): the descent is then on F averaged over the last τ, not on one
tick's noise. Σ stays within [Σ_min, Σ_max], both parameters (ratios to the configured Σ):
below Σ_v's configured value explicit Euler goes unstable (σ_max(J)²·T/Σ_v > 2), and below
Σ_p's a biased model wins over vision: with both variances free the equilibrium of a model
biased by b is where J² Σ_p = Σ_v, half of b left in the seen error.

**What a missing observation does.** It carries no information about the sensor, so F has no
term to descend: a channel *missing* (the hand out of view, as the model predicts) keeps its
Σ. A channel *missing while expected*, or one flagged faulty, is treated as carrying no
information either, and its precision relaxes towards its floor at the learning rate:
λ̇ = +κ (Σ grows tenfold in ln 10/κ, 0.46 s at κ = 5 /s) up to Σ_max. That is how a dark
eye's or a stuck encoder's term fades out of F gradually, without a switch.

**Fault flags.** A channel's evidence of failure at a tick is: missing while expected, or its
filtered mean square m beyond ``ratio`` × its baseline (the baseline: m low-passed over
``baseline_s``, frozen while there is evidence or a flag, and never below the channel's
``floor``, the mean square of a sound sensor's residual at worst, so a clean reach's
transients do not count). A residual is the disagreement of a sensor and the belief, so it
is evidence against the sensor only while a channel of another modality is sound and holds
the belief (every encoder flagged: a large visual error is the belief's, not vision's; found
in the noise experiment, where vision was flagged too and both modalities locked out).
A counter integrates it: +dt with evidence, −dt without, within
[0, hold]; the flag rises when it reaches ``hold`` (s) and falls when it is back at 0. The
module knows nothing of what was injected: it sees errors, presence and its own Σ.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np

from components.active_inference.free_energy import Errors, Variances
from components.active_inference.params import CommonParams


class Presence(Enum):
    """A channel's status at one tick."""

    PRESENT = "present"
    MISSING = "missing"  #: no observation, and none expected
    EXPECTED = "expected"  #: no observation although the model expected one


@dataclass(frozen=True)
class LearningRates:
    """κ (1/s), the descent rate of ln Σ; τ (s), the squared error's low-pass time constant."""

    rate: float
    filter_s: float

    def __post_init__(self) -> None:
        for name in ("rate", "filter_s"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be positive and finite, got {getattr(self, name)}")


@dataclass(frozen=True)
class FaultRule:
    """Evidence beyond ``ratio`` × the baseline mean square for ``hold`` s raises a flag; the
    baseline is low-passed over ``baseline_s``."""

    ratio: float
    hold: float
    baseline_s: float

    def __post_init__(self) -> None:
        for name in ("ratio", "hold", "baseline_s"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be positive and finite, got {getattr(self, name)}")


class Hysteresis:
    """Flags that rise after ``hold`` s of evidence and fall after as long without, one per
    channel: a counter +dt with evidence, −dt without, within [0, hold]."""

    def __init__(self, size: int) -> None:
        self.count = np.zeros(size)
        self.flagged = np.zeros(size, dtype=bool)

    def update(self, evidence: np.ndarray, dt: float, hold: float) -> np.ndarray:
        """The flags after a tick of ``dt`` s with ``evidence`` (bool per channel)."""
        self.count = np.clip(self.count + np.where(evidence, dt, -dt), 0.0, hold)
        self.flagged = np.where(self.flagged, self.count > 0.0, self.count >= hold)
        return self.flagged


class ChannelPrecisions:
    """Learned variances and fault flags of channels of one modality (same n, same unit).

    ``names`` name the channels; ``start`` is each one's configured Σ, ``low`` and ``high``
    its bounds, ``floor`` the least baseline mean square of its fault rule (Σ's unit).
    """

    def __init__(
        self,
        names: Sequence[str],
        components: int,
        start: np.ndarray,
        low: np.ndarray,
        high: np.ndarray,
        floor: float,
    ) -> None:
        self.names = tuple(names)
        self.components = components
        size = len(self.names)
        self.start = np.broadcast_to(np.asarray(start, dtype=float), (size,)).copy()
        self.low = np.broadcast_to(np.asarray(low, dtype=float), (size,)).copy()
        self.high = np.broadcast_to(np.asarray(high, dtype=float), (size,)).copy()
        if not np.all((self.low > 0) & (self.low <= self.start) & (self.start <= self.high)):
            raise ValueError(
                f"{self.names}: bounds {self.low.tolist()}..{self.high.tolist()} must be "
                f"positive and hold the start {self.start.tolist()}"
            )
        self.floor = floor
        self.log_variance = np.log(self.start)
        self.mean_square = np.zeros(size)
        self.baseline = np.zeros(size)
        self.flags = Hysteresis(size)

    @property
    def variance(self) -> np.ndarray:
        """Σ per channel."""
        return np.exp(self.log_variance)

    @property
    def flagged(self) -> list[str]:
        return [n for n, f in zip(self.names, self.flags.flagged, strict=True) if f]

    def rebound(self, start: np.ndarray, low: np.ndarray, high: np.ndarray) -> None:
        """New configured Σ and bounds (a runtime parameter change): Σ restarts from ``start``."""
        replacement = ChannelPrecisions(self.names, self.components, start, low, high, self.floor)
        self.start, self.low, self.high = replacement.start, replacement.low, replacement.high
        self.log_variance = replacement.log_variance

    def update(
        self,
        squared_errors: np.ndarray,
        presence: Sequence[Presence],
        dt: float,
        rates: LearningRates,
        rule: FaultRule,
        grounded: bool = True,
    ) -> np.ndarray:
        """One tick of ``dt`` s: ``squared_errors`` |e|² per channel (read where present);
        returns the new Σ per channel. Without ``grounded`` (no other modality's channel is
        sound) a large residual is no evidence: it is the belief's, which nothing sound holds."""
        present = np.array([p is Presence.PRESENT for p in presence])
        expected = np.array([p is Presence.EXPECTED for p in presence])
        sample = np.where(present, squared_errors, 0.0) / self.components
        alpha = min(1.0, dt / rates.filter_s)
        self.mean_square = np.where(
            present, self.mean_square + alpha * (sample - self.mean_square), self.mean_square
        )
        bound = rule.ratio * np.maximum(self.baseline, self.floor)
        evidence = expected | (present & grounded & (self.mean_square > bound))
        was_flagged = self.flags.flagged.copy()
        flagged = self.flags.update(evidence, dt, rule.hold)
        calm = present & ~evidence & ~was_flagged & ~flagged
        beta = min(1.0, dt / rule.baseline_s)
        self.baseline = np.where(
            calm, self.baseline + beta * (self.mean_square - self.baseline), self.baseline
        )
        variance = self.variance
        rise = expected | flagged  # no information: the precision relaxes to its floor
        descent = rates.rate * (self.mean_square / variance - 1.0)
        step = np.where(rise, rates.rate, np.where(present, descent, 0.0))
        self.log_variance = np.clip(
            self.log_variance + dt * step, np.log(self.low), np.log(self.high)
        )
        return self.variance


def presence_of(observed: bool, expected: bool) -> Presence:
    """A channel's :class:`Presence` from whether it was observed and whether it was expected."""
    if observed:
        return Presence.PRESENT
    return Presence.EXPECTED if expected else Presence.MISSING


#: The eyes, as named in fault flags (``eye:<eye>``).
EYES = ("left", "right")


class SensorPrecisions:
    """A controller's learned variances and fault flags: Σ_p per belief joint (channels
    ``encoder:<joint id>``), Σ_v of the seen hand (``vision``) when the model has a visual term,
    and the eyes (``eye:left``, ``eye:right``), flagged when one misses the hand that the
    model expects in its view while the other sees it (they have no term in F of their own:
    in 3-D the stereo point needs both, in 2-D only the left eye is read)."""

    def __init__(self, params: CommonParams, joints: Sequence[str], visual: bool) -> None:
        self.params = params
        base = params.variances()
        low, high = params.sigma_min_ratio, params.sigma_max_ratio
        sigma_p = np.full(len(joints), base.proprio)
        floor_p = np.radians(params.fault_floor_deg) ** 2
        self.encoders = ChannelPrecisions(
            [f"encoder:{j}" for j in joints], 1, sigma_p, low * sigma_p, high * sigma_p, floor_p
        )
        self.vision = None
        if visual:
            size = 3 if params.space == "3d" else 2
            sigma_v = np.array([base.visual])
            floor_v = params.visual_fault_floor()  # type: ignore[attr-defined]: an arm's
            self.vision = ChannelPrecisions(
                ["vision"], size, sigma_v, low * sigma_v, high * sigma_v, floor_v
            )
        self.eyes = Hysteresis(len(EYES))

    def retune(self, params: CommonParams) -> None:
        """New parameters at runtime: Σ restarts from the configured values where they, or
        the bounds, changed (rates and rules are read at each update)."""
        old, self.params = self.params, params
        before, after = old.variances(), params.variances()
        ratios = ("sigma_min_ratio", "sigma_max_ratio")
        rebounded = any(getattr(old, n) != getattr(params, n) for n in ratios)
        low, high = params.sigma_min_ratio, params.sigma_max_ratio
        if rebounded or before.proprio != after.proprio:
            sigma_p = np.full(len(self.encoders.names), after.proprio)
            self.encoders.rebound(sigma_p, low * sigma_p, high * sigma_p)
        self.encoders.floor = np.radians(params.fault_floor_deg) ** 2
        if self.vision is not None:
            if rebounded or before.visual != after.visual:
                sigma_v = np.array([after.visual])
                self.vision.rebound(sigma_v, low * sigma_v, high * sigma_v)
            self.vision.floor = params.visual_fault_floor()  # type: ignore[attr-defined]

    def variances(self, base: Variances) -> Variances:
        """``base`` with the learned Σ_p (per joint) and Σ_v."""
        visual = base.visual if self.vision is None else float(self.vision.variance[0])
        return Variances(self.encoders.variance, visual, base.dynamics, base.velocity)

    def update(
        self,
        e: Errors,
        hand_expected: bool,
        eyes_missing: Sequence[bool],
        dt: float,
    ) -> None:
        """One tick's errors ``e`` (the encoders' error None: their term is off, nothing
        learned), whether the model expected the hand seen (its visual term), and for each
        of :data:`EYES` whether it missed the hand the model expects in its view while the
        other eye saw it."""
        rates = LearningRates(self.params.precision_rate, self.params.precision_filter_s)
        rule = FaultRule(
            self.params.fault_ratio, self.params.fault_hold_s, self.params.fault_baseline_s
        )
        # Without a visual term the encoders hold the belief for one another.
        if self.vision is None:
            vision_sound = not np.all(self.encoders.flags.flagged)
        else:
            vision_sound = not self.vision.flags.flagged[0]
        if e.proprio is not None:
            presence = [Presence.PRESENT] * len(self.encoders.names)
            self.encoders.update(e.proprio**2, presence, dt, rates, rule, grounded=vision_sound)
        if self.vision is not None:
            seen = e.visual is not None
            squared = np.array([float(e.visual.dot(e.visual)) if seen else 0.0])
            encoders_sound = e.proprio is not None and not np.all(self.encoders.flags.flagged)
            presence = [presence_of(seen, hand_expected)]
            self.vision.update(squared, presence, dt, rates, rule, grounded=encoders_sound)
        self.eyes.update(np.asarray(eyes_missing, dtype=bool), dt, rule.hold)

    @property
    def faults(self) -> list[str]:
        """The channels flagged now, encoders first, then the hand, then the eyes."""
        eyes = [f"eye:{eye}" for eye, f in zip(EYES, self.eyes.flagged, strict=True) if f]
        hand = [] if self.vision is None else self.vision.flagged
        return [*self.encoders.flagged, *hand, *eyes]

    def belief_fields(self) -> dict[str, list[float] | list[str] | None]:
        """The Belief's ``sigma_proprio`` (rad² per joint), ``sigma_visual`` ([Σ_v]) and
        ``faults``."""
        return {
            "sigma_proprio": self.encoders.variance.tolist(),
            "sigma_visual": None if self.vision is None else self.vision.variance.tolist(),
            "faults": self.faults,
        }
