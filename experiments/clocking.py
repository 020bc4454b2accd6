"""How a run kept time, from its record: ticks per sim second, skipped pairs, the digest.

In lockstep every controller ticks once per period (50 per sim second at T = 20 ms) and
vision observes every image pair; in realtime a loaded machine makes them miss some. These
figures go into each experiment's results beside the clock mode and the real-time factor
the run achieved, so that two runs' numbers say how they were obtained.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import msgpack

from components.records.digest import channel_digests, record_digest
from components.records.reader import Recording
from protocols import keys


@dataclass(frozen=True)
class Pace:
    """The clock of a run as the driver saw it: sim seconds over wall seconds."""

    clock: str
    sim_s: float
    wall_s: float

    @property
    def rtf(self) -> float | None:
        return self.sim_s / self.wall_s if self.wall_s > 0 else None


def _stamps(recording: Recording, keys_wanted: list[str]) -> dict[str, list[float]]:
    """The sim times of the messages on each of ``keys_wanted``, in one pass over the record."""
    out: dict[str, list[float]] = {key: [] for key in keys_wanted}
    for message in recording.raw(keys_wanted):
        t = msgpack.unpackb(message.payload, raw=False).get("t")
        if isinstance(t, (int, float)):
            out[message.key].append(float(t))
    return out


def ticks_per_sim_s(beliefs: list[float], start: float, end: float) -> float:
    """Beliefs (their sim times) per sim second over ``[start, end)``: one per tick."""
    if end <= start:
        return 0.0
    return sum(1 for t in beliefs if start <= t < end) / (end - start)


def skipped_pairs(images: list[float], observations: list[float]) -> int:
    """Image pairs the robot published (left images' times) that vision published no
    observation of."""
    return len(set(images) - set(observations))


def clock_line(results: Mapping[str, object]) -> str:
    """The results table's last line: the clock, the pace, ticks and pairs, the digest."""
    if "clock" not in results:
        return ""
    rtf = results.get("rtf")
    ticks = ", ".join(
        f"{entry} {value['ticks_per_sim_s']:.1f}"
        for entry, value in results.items()
        if isinstance(value, dict) and "ticks_per_sim_s" in value
    )
    vision = results.get("vision")
    skipped = vision.get("skipped_pairs") if isinstance(vision, dict) else None
    return (
        f"\nclock {results['clock']}, {'-' if rtf is None else f'{rtf:.2f}'} × real time; "
        f"ticks per sim second: {ticks or '-'}; skipped image pairs: {skipped}; "
        f"digest {str(results.get('digest'))[:16]}…"
    )


def clock_results(
    record: Path, pace: Pace, controllers: Mapping[str, tuple[str, float, float]]
) -> dict[str, object]:
    """The results' timing fields: ``clock``, ``rtf``, ``digest``, vision's
    ``skipped_pairs`` and, per entry of ``controllers`` (entry → (component, start, end) in
    sim seconds), ``ticks_per_sim_s``."""
    recording = Recording(record)
    images, seen = keys.camera(keys.DEFAULT_ROBOT, "left"), keys.VISION_HAND
    beliefs = {component: keys.belief(component) for component, _, _ in controllers.values()}
    stamps = _stamps(recording, [images, seen, *beliefs.values()])
    out: dict[str, object] = {
        "clock": pace.clock,
        "rtf": pace.rtf,
        "sim_s": pace.sim_s,
        "wall_s": pace.wall_s,
        "digest": record_digest(channel_digests(recording)),
        "vision": {"skipped_pairs": skipped_pairs(stamps[images], stamps[seen])},
    }
    for entry, (component, start, end) in controllers.items():
        rate = ticks_per_sim_s(stamps[beliefs[component]], start, end)
        out[entry] = {"ticks_per_sim_s": rate}
    return out
