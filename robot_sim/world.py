"""What the robot's world holds besides the robot: the object's motion and the hand markers.

The object follows a path in sim time: a static point, or waypoints p₀…pₙ at times
τ₀ < … < τₙ (s, relative to the sim time t₀ at which the path was set), linearly interpolated,

    p(t) = p_k + (p_{k+1} − p_k)·(t − t₀ − τ_k)/(τ_{k+1} − τ_k)   for τ_k ≤ t − t₀ ≤ τ_{k+1},

held at p₀ before τ₀ and at pₙ after τₙ. The markers are offsets in each palm frame (m).
Pure: the server applies these to MuJoCo.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from protocols.codec import ProtocolError

#: Bounds that catch unit mistakes (mm for m) rather than limit experiments.
MAX_OBJECT_DISTANCE = 5.0  # m from the root
MAX_MARKER_OFFSET = 0.5  # m from the palm origin


@dataclass(frozen=True)
class ObjectPath:
    """Waypoints (n × 3, m) at times (n, s after ``start``)."""

    waypoints: np.ndarray
    times: np.ndarray
    start: float = 0.0

    @classmethod
    def static(cls, position: Sequence[float]) -> ObjectPath:
        return cls.moving([position], [0.0], 0.0)

    @classmethod
    def moving(
        cls, waypoints: Sequence[Sequence[float]], times: Sequence[float], start: float
    ) -> ObjectPath:
        """A validated path; raises ProtocolError naming what is wrong."""
        points = np.asarray(waypoints, dtype=float)
        stamps = np.asarray(times, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise ProtocolError("waypoints: expected a non-empty list of 3-vectors")
        if stamps.shape != (len(points),):
            raise ProtocolError(f"times: expected {len(points)} times, one per waypoint")
        if not (np.all(np.isfinite(points)) and np.all(np.isfinite(stamps))):
            raise ProtocolError("waypoints/times: not finite")
        if np.any(stamps < 0.0) or np.any(np.diff(stamps) <= 0.0):
            raise ProtocolError("times: expected non-negative, strictly increasing times")
        far = np.linalg.norm(points, axis=1) > MAX_OBJECT_DISTANCE
        if np.any(far):
            raise ProtocolError(
                f"waypoints[{int(np.argmax(far))}]: farther than {MAX_OBJECT_DISTANCE} m "
                "from the root (units are m)"
            )
        return cls(points, stamps, float(start))

    def settled(self, t: float) -> bool:
        """Whether the object stays where it is from sim time ``t`` on."""
        return len(self.times) == 1 or t - self.start >= self.times[-1]

    def position(self, t: float) -> np.ndarray:
        """The object's centre (m, root frame) at sim time ``t``."""
        if len(self.times) == 1:
            return self.waypoints[0].copy()
        s = t - self.start
        return np.array([np.interp(s, self.times, self.waypoints[:, k]) for k in range(3)])


@dataclass
class World:
    """The object path and the marker offsets, with the initial values to reset to."""

    initial_object: np.ndarray
    initial_markers: Mapping[str, tuple[float, float, float]]
    path: ObjectPath = field(init=False)
    markers: dict[str, tuple[float, float, float]] = field(init=False)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.path = ObjectPath.static(self.initial_object)
        self.markers = dict(self.initial_markers)

    def set_object(self, position: Sequence[float]) -> None:
        self.path = ObjectPath.moving([position], [0.0], 0.0)

    def set_object_path(
        self, waypoints: Sequence[Sequence[float]], times: Sequence[float], now: float
    ) -> None:
        self.path = ObjectPath.moving(waypoints, times, now)

    def set_marker_offset(self, arm: str, offset: Sequence[float]) -> None:
        if arm not in self.markers:
            raise ProtocolError(f"arm: {arm!r} is not one of {', '.join(sorted(self.markers))}")
        if len(offset) != 3 or np.linalg.norm(offset) > MAX_MARKER_OFFSET:
            raise ProtocolError(
                f"offset: expected 3 numbers within {MAX_MARKER_OFFSET} m of the palm (m)"
            )
        self.markers[arm] = (float(offset[0]), float(offset[1]), float(offset[2]))
