"""What the page shows at a sim time: the scene's drawings kept by path, pure.

A :class:`Timeline` takes the drawings of :meth:`Scene.draw`'s frames (each eye's image
as a JPEG, :class:`Jpeg`) and answers :meth:`Timeline.state_at`: for a time ``t`` (s),

- ``pictures``: each image path's latest JPEG at or before ``t``;
- ``items``: each marker or polyline path's latest :class:`Points` or :class:`Strips` at or
  before ``t``, left out when an :class:`Erase` of it came later (still at or before ``t``);
- ``series``: each series path's samples with ``t - window < t_sample <= t``;
- ``events``: every note at or before ``t`` (the last ``max_events`` of them).

Each path's history is a time-sorted list searched by bisection, so scrubbing a record costs
a few look-ups per path. A live view keeps only what it can still show (``forget_before``).
Frames may arrive out of time order (a restart's clock going back): each list is kept sorted.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable
from dataclasses import dataclass, field

from components.viewer.scene import Drawing, Erase, Note, Picture, Points, Series, Strips

#: Sim seconds of series the page plots (the sliding window of its x axis).
WINDOW = 20.0


@dataclass(frozen=True)
class Jpeg:
    """An eye's image as the browser gets it."""

    path: str
    data: bytes


@dataclass(frozen=True)
class Sample:
    t: float
    values: tuple[float, ...]


@dataclass(frozen=True)
class Event:
    t: float
    path: str
    text: str


@dataclass(frozen=True)
class State:
    """What the page shows at ``t`` (see the module docstring)."""

    t: float
    pictures: dict[str, tuple[float, Jpeg]]
    items: dict[str, tuple[float, Points | Strips]]
    series: dict[str, tuple[tuple[str, ...], list[Sample]]]
    events: list[Event]


class _History:
    """One path's (t, value) in time order."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self.values: list[object] = []

    def add(self, t: float, value: object) -> None:
        at = bisect.bisect_right(self.times, t)
        self.times.insert(at, t)
        self.values.insert(at, value)

    def latest(self, t: float) -> tuple[float, object] | None:
        at = bisect.bisect_right(self.times, t)
        return None if at == 0 else (self.times[at - 1], self.values[at - 1])

    def between(self, after: float, until: float) -> list[tuple[float, object]]:
        lo = bisect.bisect_right(self.times, after)
        hi = bisect.bisect_right(self.times, until)
        return list(zip(self.times[lo:hi], self.values[lo:hi], strict=True))

    def forget_before(self, t: float, keep_latest: bool) -> None:
        at = bisect.bisect_right(self.times, t)
        if keep_latest:  # the latest at or before t is what a state at t shows
            at = max(at - 1, 0)
        del self.times[:at], self.values[:at]


@dataclass
class Timeline:
    window: float = WINDOW
    max_events: int = 500
    pictures: dict[str, _History] = field(default_factory=dict)
    items: dict[str, _History] = field(default_factory=dict)
    series: dict[str, _History] = field(default_factory=dict)
    names: dict[str, tuple[str, ...]] = field(default_factory=dict)
    events: _History = field(default_factory=_History)
    start: float | None = None
    end: float | None = None

    def add(self, t: float, drawings: Iterable[Drawing | Jpeg]) -> None:
        """Keep the drawings of a frame at ``t`` (its pictures given as :class:`Jpeg`)."""
        self.start = t if self.start is None else min(self.start, t)
        self.end = t if self.end is None else max(self.end, t)
        for drawing in drawings:
            self._add(t, drawing)

    def _add(self, t: float, drawing: Drawing | Jpeg) -> None:
        match drawing:
            case Jpeg():
                self.pictures.setdefault(drawing.path, _History()).add(t, drawing)
            case Points() | Strips() | Erase():
                self.items.setdefault(drawing.path, _History()).add(t, drawing)
            case Series():
                self.names[drawing.path] = drawing.names
                self.series.setdefault(drawing.path, _History()).add(t, drawing.values)
            case Note():
                self.events.add(t, Event(t, drawing.path, drawing.text))
            case Picture():
                raise TypeError(f"{drawing.path}: a picture is kept as its JPEG (Jpeg)")

    def state_at(self, t: float) -> State:
        pictures = {}
        for path, history in self.pictures.items():
            if (latest := history.latest(t)) is not None:
                pictures[path] = latest
        items = {}
        for path, history in self.items.items():
            latest = history.latest(t)
            if latest is not None and not isinstance(latest[1], Erase):
                items[path] = latest
        series = {}
        for path, history in self.series.items():
            samples = [Sample(s, v) for s, v in history.between(t - self.window, t)]
            if samples:
                series[path] = (self.names[path], samples)
        events = [e for _, e in self.events.between(float("-inf"), t)][-self.max_events :]
        return State(t, pictures, items, series, events)  # type: ignore[arg-type]

    def forget_before(self, t: float) -> None:
        """Drop what no state at ``t`` or later shows (a live view's memory stays bounded)."""
        for history in (*self.pictures.values(), *self.items.values()):
            history.forget_before(t, keep_latest=True)
        for history in self.series.values():
            history.forget_before(t - self.window, keep_latest=False)
        excess = len(self.events.times) - self.max_events
        if excess > 0:
            del self.events.times[:excess], self.events.values[:excess]
