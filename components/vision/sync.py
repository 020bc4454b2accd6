"""Pairing the two eyes' images by their render time (pure, no I/O).

The robot server renders both eyes at the same simulation instant and stamps both images
with that sim time ``t``; ``t`` (not the arrival order, nor ``seq``, whose counters may be per
camera) is what pairs them. Images can arrive out of order, late or not at all: a pair is
complete when both eyes have an image of the same ``t``; anything older than the last
complete pair is stale and dropped (a newer view of the world already went out). The eye
poses are then computed from the head and torso encoders at ``t``, read from
:class:`components.history.JointHistory`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np

from protocols.messages import Image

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
