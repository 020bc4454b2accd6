"""Records for the experiments' summarize() tests: real message types, the project's writer.

A test builds the messages of a run (marks, observations, beliefs, truth …) as exact,
hand-computable series and writes them with :func:`write_record`; the experiment's
``summarize`` must then find the figures the series were built to have.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path

from components.recorder.writer import RecordWriter
from protocols import keys
from protocols.messages import ExperimentEvent, EyeDetection, Message, Observation

T0 = 1_700_000_000 * 10**9  # log times on the Unix epoch, ns
UNSEEN = EyeDetection(False)


def write_record(path: Path, messages: Iterable[tuple[float, str, Message]]) -> Path:
    """Write (sim time, key, message) in time order into ``path`` (folders made)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = RecordWriter(path, {"aicub": {"aicub": "test"}})
    ordered = sorted(messages, key=lambda m: m[0])
    for n, (t, key, message) in enumerate(ordered):
        writer.write(key, T0 + round(t * 1e9) + n, message.encode())
    writer.close()
    return path


class Marks:
    """ExperimentEvent marks of one experiment, numbered in order."""

    def __init__(self, experiment: str) -> None:
        self.experiment = experiment
        self.seq = 0
        self.messages: list[tuple[float, str, Message]] = []

    def add(self, t: float, kind: str, **fields) -> None:
        self.seq += 1
        if isinstance(fields.get("detail"), dict):
            fields["detail"] = json.dumps(fields["detail"])
        self.messages.append(
            (
                t,
                keys.experiment_events(self.experiment),
                ExperimentEvent(t=t, seq=self.seq, experiment=self.experiment, kind=kind, **fields),
            )
        )


def pixel_observation(
    t: float, seq: int, uv: Sequence[float] | None, radius: float = 5.0
) -> Observation:
    """A monocular observation: the left eye sees ``uv`` (px), or nothing."""
    left = UNSEEN if uv is None else EyeDetection(True, float(uv[0]), float(uv[1]), radius)
    return Observation(t, seq, left, UNSEEN, None)
