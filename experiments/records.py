"""The records of an experiment: one run per folder, and what the run says about itself.

An experiment made of several deployments (one per modality, one per noise level …) leaves
one run folder per deployment, each with its ``record.mcap`` (or, with the recorder's
rotation, ``record_000.mcap``, ``record_001.mcap`` … in that folder). Sim time starts again in
every run, so the files of different folders must not be read as one run: :func:`load_runs`
groups the given files by folder and loads each group as one :class:`Run`.

Each run's ``start`` mark (``experiments/<name>/events``) carries the run's settings as JSON
in its ``detail`` (seed, discrepancy, encoder noise, the condition's parameters), so that the
results can be recomputed from the records alone.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from components.analysis.series import Run, load_run
from components.records.reader import Recording
from protocols.messages import Touch


def run_files(paths: str | Path | Sequence[str | Path]) -> list[list[Path]]:
    """The files of ``paths`` grouped by folder (one run each), folders in first-seen order."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    groups: dict[Path, list[Path]] = {}
    for path in map(Path, paths):
        groups.setdefault(path.resolve().parent, []).append(path)
    return [sorted(files) for files in groups.values()]


def load_runs(paths: str | Path | Sequence[str | Path]) -> list[Run]:
    """One :class:`Run` per folder of ``paths`` (files in one folder are one rotated run)."""
    return [load_run(files) for files in run_files(paths)]


def touches(files: Sequence[Path], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(t, contact) of the Touch messages on ``key`` (a palm's skin) in one run's files."""
    t, contact = [], []
    for path in files:
        for m in Recording(path).messages([key]):
            if isinstance(m.message, Touch):
                t.append(m.message.t)
                contact.append(m.message.contact)
    return np.asarray(t, dtype=float), np.asarray(contact, dtype=bool)


def run_settings(run: Run, experiment: str) -> dict[str, Any]:
    """The JSON ``detail`` of the run's first ``start`` mark of ``experiment`` ({} if none)."""
    starts = marks(run, experiment, "start")
    return detail(starts[0]) if starts else {}


def marks(run: Run, experiment: str, kind: str) -> list:
    """The run's ExperimentEvent marks of ``experiment`` and ``kind``, in record order."""
    if run.events is None:
        return []
    return [m for m in run.events.marks if m.experiment == experiment and m.kind == kind]


def detail(mark: Any) -> dict[str, Any]:
    """A mark's JSON ``detail`` as a dict ({} when empty or not JSON)."""
    try:
        value = json.loads(mark.detail) if mark.detail else {}
    except json.JSONDecodeError:
        return {}
    return value if isinstance(value, dict) else {}


def new_experiment_dir(out: Path, base: str) -> Path:
    """A new folder ``out/base`` (``base-2``, ``base-3`` … if taken) for an experiment's runs."""
    folder, n = out / base, 1
    while folder.exists():
        n += 1
        folder = out / f"{base}-{n}"
    folder.mkdir(parents=True)
    return folder
