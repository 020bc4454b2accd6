"""Pairing the two eyes' images and reading the encoders at the images' time (pure, no I/O).

The robot server renders both eyes at the same simulation instant and stamps both images
with that sim time ``t``; ``t`` (not the arrival order, nor ``seq``, whose counters may be per
camera) is what pairs them. Images can arrive out of order, late or not at all: a pair is
complete when both eyes have an image of the same ``t``; anything older than the last
complete pair is stale and dropped (a newer view of the world already went out).

The eye poses must be computed from the head and torso encoders *at the image time*, not the
latest ones: at 10 deg/s a state 10 ms late moves the gaze 0.1°, which is 0.6 mm at 0.35 m.
:class:`JointHistory` keeps the last second of states and interpolates linearly between the
two that bracket ``t``; just outside the history it extrapolates with the published joint
velocity, q(t) = q(tₛ) + q̇(tₛ)·(t − tₛ), for at most ``max_extrapolation`` seconds (an image
usually arrives before the state of the same instant).
"""

from __future__ import annotations

import bisect
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from protocols.messages import Image, JointState

EyeName = Literal["left", "right"]


@dataclass(frozen=True)
class ImagePair:
    """The images of one render instant ``t`` (``right`` is None in monocular mode)."""

    t: float
    left: Image
    right: Image | None


class StereoPairer:
    """Matches left and right images by sim time; drops stale and unmatched ones (counted).

    ``tolerance`` (s) is how far two stamps may differ and still be one instant; a stamp more
    than ``restart_gap`` seconds before the last pair means the simulation restarted, and the
    pairer starts over instead of dropping everything as stale.
    """

    def __init__(
        self,
        monocular: bool = False,
        tolerance: float = 1e-4,
        depth: int = 4,
        restart_gap: float = 1.0,
    ) -> None:
        self.monocular = monocular
        self.tolerance = tolerance
        self.restart_gap = restart_gap
        self._pending: dict[EyeName, deque[Image]] = {
            "left": deque(maxlen=depth),
            "right": deque(maxlen=depth),
        }
        self._last_t = -np.inf
        #: images older than the last complete pair (arrived too late)
        self.stale = 0
        #: images whose partner never came (pushed out by newer ones)
        self.unmatched = 0

    def add(self, eye: EyeName, image: Image) -> ImagePair | None:
        """Take one image; return the pair it completes, if any."""
        if image.t < self._last_t - self.restart_gap:
            self.reset()
        if image.t <= self._last_t + self.tolerance:
            self.stale += 1
            return None
        if self.monocular:
            if eye != "left":
                return None
            self._last_t = image.t
            return ImagePair(image.t, image, None)
        other: EyeName = "right" if eye == "left" else "left"
        partner = next(
            (im for im in self._pending[other] if abs(im.t - image.t) <= self.tolerance), None
        )
        if partner is None:
            pending = self._pending[eye]
            if len(pending) == pending.maxlen:
                self.unmatched += 1
            pending.append(image)
            return None
        self._pending[other].remove(partner)
        self._last_t = max(image.t, partner.t)
        for queue in self._pending.values():
            kept = [im for im in queue if im.t > self._last_t + self.tolerance]
            self.unmatched += len(queue) - len(kept)
            queue.clear()
            queue.extend(kept)
        left, right = (image, partner) if eye == "left" else (partner, image)
        return ImagePair(left.t, left, right)

    def reset(self) -> None:
        for queue in self._pending.values():
            queue.clear()
        self._last_t = -np.inf


@dataclass(frozen=True)
class _Sample:
    t: float
    position: np.ndarray
    velocity: np.ndarray


class JointHistory:
    """The last ``horizon`` seconds of several parts' JointStates, readable at any sim time."""

    def __init__(
        self, parts: Sequence[str], horizon: float = 1.0, max_extrapolation: float = 0.05
    ) -> None:
        self.horizon = horizon
        self.max_extrapolation = max_extrapolation
        self._names: dict[str, tuple[str, ...]] = {}
        self._samples: dict[str, list[_Sample]] = {part: [] for part in parts}

    def add(self, part: str, state: JointState) -> None:
        """Store a state of ``part`` (in any arrival order)."""
        samples = self._samples[part]
        names = tuple(f"{part}/{n}" for n in state.names)
        if self._names.get(part) != names or (
            samples and state.t < samples[-1].t - self.horizon
        ):  # other joints, or the simulation restarted
            samples.clear()
            self._names[part] = names
        sample = _Sample(state.t, np.array(state.position), np.array(state.velocity))
        keys = [s.t for s in samples]
        i = bisect.bisect_left(keys, state.t)
        if i < len(samples) and samples[i].t == state.t:
            samples[i] = sample
        else:
            samples.insert(i, sample)
        newest = samples[-1].t
        while samples[0].t < newest - self.horizon:
            samples.pop(0)

    def at(self, t: float) -> dict[str, float] | None:
        """Joint id → angle (rad) of every part at sim time ``t``; None if a part has no state
        within reach of ``t`` (no history, or ``t`` beyond it by more than max_extrapolation)."""
        q: dict[str, float] = {}
        for part, samples in self._samples.items():
            position = self._position_at(samples, t)
            if position is None:
                return None
            q.update(zip(self._names[part], position.tolist(), strict=True))
        return q

    def _position_at(self, samples: list[_Sample], t: float) -> np.ndarray | None:
        if not samples:
            return None
        i = bisect.bisect_left([s.t for s in samples], t)
        if 0 < i < len(samples):
            a, b = samples[i - 1], samples[i]
            w = (t - a.t) / (b.t - a.t)
            return (1.0 - w) * a.position + w * b.position
        if i < len(samples) and samples[i].t == t:
            return samples[i].position
        edge = samples[0] if i == 0 else samples[-1]
        if abs(t - edge.t) > self.max_extrapolation:
            return None
        return edge.position + edge.velocity * (t - edge.t)
