"""What an experiment sees of a running robot while it drives it: the latest of each stream.

The experiment's own decisions (has the hand reached? is it time for the next trial?) are
taken on sim time from these; the metrics it reports are computed afterwards from the record.

In lockstep (a :class:`~protocols.lockstep.Hold`) the watcher holds the world at each sim time
it waits for, so that the experiment acts at exactly that instant, with what the
controllers would see then: observations older than the clock's observation latency.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from protocols import keys
from protocols.bus import Bus
from protocols.lockstep import Hold, LatestVisible
from protocols.messages import JointState, Observation, Touch, WorldTruth


@dataclass
class Latest:
    """The newest sample of every stream an experiment watches (None until one arrives)."""

    t: float = -1.0  # sim time of the newest joint state (s)
    hand: Observation | None = None
    object: Observation | None = None
    truth: WorldTruth | None = None
    touch: bool = False


class Watcher:
    """Keeps :class:`Latest` up to date from the bus."""

    def __init__(self, bus: Bus, robot: str = keys.DEFAULT_ROBOT, hold: Hold | None = None) -> None:
        self.latest = Latest()
        self.hold = hold
        latency = None
        if hold is not None and hold.member.model is not None:
            latency = hold.member.model.observation_latency
        self._hands: LatestVisible[Observation] = LatestVisible(latency)
        self._objects: LatestVisible[Observation] = LatestVisible(latency)
        self._lock = threading.Lock()
        self._tick = threading.Condition(self._lock)
        bus.subscribe(keys.state(robot, "torso"), JointState, self._on_state)
        bus.subscribe(keys.VISION_HAND, Observation, self._on_hand)
        bus.subscribe(keys.VISION_OBJECT, Observation, self._on_object)
        bus.subscribe(keys.world_truth(robot), WorldTruth, self._on_truth)
        bus.subscribe(keys.skin(robot, "right_hand"), Touch, self._on_touch)

    def _on_state(self, _key: str, msg: JointState) -> None:
        with self._tick:
            self.latest.t = msg.t
            self._tick.notify_all()

    def _on_hand(self, _key: str, msg: Observation) -> None:
        with self._lock:
            self._hands.add(msg)

    def _on_object(self, _key: str, msg: Observation) -> None:
        with self._lock:
            self._objects.add(msg)

    def _on_truth(self, _key: str, msg: WorldTruth) -> None:
        with self._lock:
            self.latest.truth = msg

    def _on_touch(self, _key: str, msg: Touch) -> None:
        with self._lock:
            self.latest.touch = msg.contact

    @property
    def t(self) -> float:
        """Now: the instant held in lockstep, else the newest joint state's time."""
        if self.hold is not None and self.hold.t is not None:
            return self.hold.t
        with self._lock:
            return self.latest.t

    def snapshot(self) -> Latest:
        now = self.t
        with self._lock:
            return Latest(
                t=now,
                hand=self._hands.at(now),
                object=self._objects.at(now),
                truth=self.latest.truth,
                touch=self.latest.touch,
            )

    def wait_sim(self, until_t: float, wall_timeout: float = 120.0) -> float:
        """Block until sim time reaches ``until_t``; returns it. Raises TimeoutError."""
        if self.hold is not None:
            return self.hold.advance_to(until_t, wall_timeout)
        deadline = time.monotonic() + wall_timeout
        with self._tick:
            while self.latest.t < until_t:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(
                        f"sim time stuck at {self.latest.t:.3f} s (waiting for {until_t:.3f} s)"
                    )
                self._tick.wait(min(left, 1.0))
            return self.latest.t

    def wait_until(
        self,
        done: Callable[[Latest], bool],
        sim_timeout: float,
        every: float = 0.02,
        on_tick: Callable[[float], None] | None = None,
    ) -> bool:
        """Step through sim time every ``every`` s until ``done(latest)`` or ``sim_timeout``
        sim seconds pass; ``on_tick(t)`` runs at each step. Returns whether ``done`` held."""
        start = self.wait_sim(0.0)
        t = start
        while t - start < sim_timeout:
            t = self.wait_sim(t + every)
            if on_tick is not None:
                on_tick(t)
            if done(self.snapshot()):
                return True
        return False


def seen_error(latest: Latest, target: np.ndarray) -> float | None:
    """Distance (m) of the stereo-seen hand from a 3-D target, None while unseen."""
    if latest.hand is None or latest.hand.xyz is None:
        return None
    return float(np.linalg.norm(np.asarray(latest.hand.xyz) - target))
