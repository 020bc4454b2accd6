"""Joint readings of the last second (by default) of sim time, read back at any sim time (pure).

Vision and the controllers both set an image against the joints *of the image's time*, not the
latest ones: an image arrives 30–70 ms after its render instant, and at 10 deg/s a state
10 ms late moves the gaze 0.1°, which is 0.6 mm at 0.35 m. :class:`JointHistory` keeps each
part's readings (joint id → value, rad for encoders, with velocities in rad/s where known)
over the last ``horizon`` seconds of sim time behind the part's newest, and reads them back:

- :meth:`JointHistory.at` interpolates linearly between the two readings that bracket t; just
  outside the history it extrapolates with the velocity, q(t) = q(tₛ) + q̇(tₛ)·(t − tₛ), for at
  most ``max_extrapolation`` seconds (an image usually arrives before the state of its
  instant). Vision reads the eye poses so.
- :meth:`JointHistory.nearest` gives the reading nearest to t (the earlier one of a tie) as it
  was stored. The controllers keep one reading per tick of sim time, and the nearest tick's
  reading is the one they acted on.

A part's readings may arrive in any order; one of a time already stored replaces it. A reading
more than ``restart_gap`` seconds before the part's newest, or of other joints, means the
simulation restarted: that part's history starts over. Vision's states may arrive a little out
of order (``restart_gap`` = the horizon); a controller's ticks only go back when the robot
restarted (``restart_gap`` = 0).
"""

from __future__ import annotations

import bisect
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from protocols.joints import joint_id, split_joint_id
from protocols.messages import JointState


@dataclass
class _Series:
    """One part's readings in time order: ``positions[k]`` and ``velocities[k]`` at ``times[k]``."""

    names: tuple[str, ...] = ()  #: joint ids, the order of each reading's values
    times: list[float] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)
    velocities: list[np.ndarray] = field(default_factory=list)

    def clear(self) -> None:
        self.times.clear()
        self.positions.clear()
        self.velocities.clear()


class JointHistory:
    """The last ``horizon`` seconds of some parts' joint readings, readable at any sim time.

    ``parts`` are the parts :meth:`at` and :meth:`nearest` need a reading of to answer; a part
    not among them is kept from its first reading on. ``restart_gap`` (s; None: the horizon)
    is how far before a part's newest reading one may come and still be a late one.
    """

    def __init__(
        self,
        parts: Sequence[str] = (),
        horizon: float = 1.0,
        max_extrapolation: float = 0.05,
        restart_gap: float | None = None,
    ) -> None:
        self.horizon = horizon
        self.max_extrapolation = max_extrapolation
        self.restart_gap = horizon if restart_gap is None else restart_gap
        self._series: dict[str, _Series] = {part: _Series() for part in parts}

    def add(self, part: str, state: JointState) -> None:
        """Store a JointState of ``part`` at its own time."""
        names = tuple(joint_id(part, n) for n in state.names)
        self._store(part, state.t, names, np.array(state.position), np.array(state.velocity))

    def record(self, t: float, readings: Mapping[str, float]) -> None:
        """Store ``readings`` (joint id → value, of any parts, no velocities) at sim time ``t``."""
        by_part: dict[str, list[str]] = {}
        for jid in readings:
            by_part.setdefault(split_joint_id(jid)[0], []).append(jid)
        for part, names in by_part.items():
            position = np.array([readings[j] for j in names], dtype=float)
            self._store(part, t, tuple(names), position, np.zeros_like(position))

    @property
    def latest(self) -> float | None:
        """The newest reading's sim time over every part (None: none stored)."""
        return max((s.times[-1] for s in self._series.values() if s.times), default=None)

    def at(self, t: float) -> dict[str, float] | None:
        """Joint id → value of every part at sim time ``t``, interpolated; None if a part has no
        reading within reach of ``t`` (none, or ``t`` beyond them by more than
        ``max_extrapolation``)."""
        return self._merge(lambda series: self._interpolate(series, t))

    def nearest(self, t: float) -> dict[str, float] | None:
        """Joint id → value of every part's reading nearest to sim time ``t`` (the earlier one
        of a tie); None if a part has none."""
        return self._merge(lambda series: _nearest(series, t))

    def clear(self) -> None:
        for series in self._series.values():
            series.clear()

    def _store(
        self,
        part: str,
        t: float,
        names: tuple[str, ...],
        position: np.ndarray,
        velocity: np.ndarray,
    ) -> None:
        series = self._series.setdefault(part, _Series())
        if series.names != names or (series.times and t < series.times[-1] - self.restart_gap):
            series.clear()  # other joints, or the simulation restarted
            series.names = names
        i = bisect.bisect_left(series.times, t)
        if i < len(series.times) and series.times[i] == t:
            series.positions[i], series.velocities[i] = position, velocity
        else:
            series.times.insert(i, t)
            series.positions.insert(i, position)
            series.velocities.insert(i, velocity)
        cut = bisect.bisect_left(series.times, series.times[-1] - self.horizon)
        if cut:
            del series.times[:cut], series.positions[:cut], series.velocities[:cut]

    def _merge(self, read: Callable[[_Series], np.ndarray | None]) -> dict[str, float] | None:
        if not self._series:
            return None  # nothing recorded yet
        values: dict[str, float] = {}
        for series in self._series.values():
            position = read(series)
            if position is None:
                return None
            values.update(zip(series.names, position.tolist(), strict=True))
        return values

    def _interpolate(self, series: _Series, t: float) -> np.ndarray | None:
        times = series.times
        if not times:
            return None
        i = bisect.bisect_left(times, t)
        if 0 < i < len(times):
            w = (t - times[i - 1]) / (times[i] - times[i - 1])
            return (1.0 - w) * series.positions[i - 1] + w * series.positions[i]
        if i < len(times) and times[i] == t:
            return series.positions[i]
        edge = 0 if i == 0 else -1
        if abs(t - times[edge]) > self.max_extrapolation:
            return None
        return series.positions[edge] + series.velocities[edge] * (t - times[edge])


def nearest_index(times: Sequence[float], t: float) -> int:
    """The index of the time in ``times`` (ascending, not empty) nearest to ``t``; the earlier
    one of a tie."""
    i = bisect.bisect_left(times, t)
    if i == len(times) or (i > 0 and t - times[i - 1] <= times[i] - t):
        i -= 1
    return i


def _nearest(series: _Series, t: float) -> np.ndarray | None:
    if not series.times:
        return None
    return series.positions[nearest_index(series.times, t)]
