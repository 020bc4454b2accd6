"""Metrics of a run, computed from its record alone (``aicub metrics FILE`` recomputes them).

A run's record holds :class:`~protocols.messages.ExperimentEvent` marks: each trial is the
stretch between its ``trial_start`` and ``trial_end``, with its condition and target. Within
a trial, the hand error is measured two ways:

- **seen**: the stereo-seen marker s_v (``vision/hand`` xyz, m) or its left-eye pixel (px)
  against the target — the paper's measure, what the robot itself can know;
- **true**: the simulator's ground-truth marker centre (``world/truth``) against a 3-D target —
  what the paper could not measure on the real robot.

Definitions (per trial): *reached* when the seen error comes within ``threshold`` (0.5 cm in
3-D, 5 px in 2-D); *time* from the trial start to that moment (s, sim time); *error* the RMS
of the seen error over the trial's last ``window`` seconds (the settled error); *path length*
of the seen hand over the trial (m or px).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from components.analysis.series import Run
from protocols import keys


@dataclass(frozen=True)
class Trial:
    """One trial's marks: ``[t_start, t_end]`` sim seconds towards ``target``."""

    experiment: str
    index: int
    condition: str
    space: str
    target: np.ndarray
    t_start: float
    t_end: float
    detail: str = ""


def trials(run: Run) -> list[Trial]:
    """Every completed trial of the run, in record order (a trial without an end is left out:
    the run was cut short during it)."""
    if run.events is None:
        return []
    out, open_marks = [], {}
    for mark in run.events.marks:
        slot = (mark.experiment, mark.trial, mark.condition)
        if mark.kind == "trial_start":
            open_marks[slot] = mark
        elif mark.kind == "trial_end" and slot in open_marks:
            start = open_marks.pop(slot)
            target = np.asarray(start.target if start.target is not None else [], dtype=float)
            out.append(
                Trial(
                    start.experiment,
                    start.trial,
                    start.condition,
                    start.space or "3d",
                    target,
                    start.t,
                    mark.t,
                    start.detail,
                )
            )
    return out


@dataclass(frozen=True)
class ErrorTrace:
    """Hand-to-target distance over one trial: seen (always) and true (3-D only), sim time."""

    t: np.ndarray
    seen: np.ndarray  # m or px; NaN while the hand is unseen
    t_true: np.ndarray
    true: np.ndarray  # m
    seen_path: np.ndarray  # (N, 2 or 3) seen hand positions (m or px)


def error_trace(run: Run, trial: Trial, hand_key: str = keys.VISION_HAND) -> ErrorTrace:
    obs = run.observations.get(hand_key)
    if obs is None:
        raise ValueError(f"the record has no {hand_key} observations")
    inside = (obs.t >= trial.t_start) & (obs.t <= trial.t_end)
    seen = obs.xyz[inside] if trial.space == "3d" else obs.left[inside, :2]
    err = np.linalg.norm(seen - trial.target, axis=1)
    t_true, true = np.empty(0), np.empty(0)
    if trial.space == "3d" and run.truth is not None:
        arm = "left" if hand_key == keys.VISION_HAND_LEFT else "right"
        in_truth = (run.truth.t >= trial.t_start) & (run.truth.t <= trial.t_end)
        t_true = run.truth.t[in_truth]
        true = np.linalg.norm(run.truth.hand(arm)[in_truth] - trial.target, axis=1)
    return ErrorTrace(obs.t[inside], err, t_true, true, seen)


def _rms_tail(t: np.ndarray, values: np.ndarray, t_end: float, window: float) -> float | None:
    tail = values[(t >= t_end - window) & np.isfinite(values)]
    return float(np.sqrt(np.mean(tail**2))) if len(tail) else None


def _path_length(points: np.ndarray) -> float:
    finite = points[np.all(np.isfinite(points), axis=1)]
    return float(np.linalg.norm(np.diff(finite, axis=0), axis=1).sum()) if len(finite) > 1 else 0.0


def reach_metrics(
    trace: ErrorTrace, trial: Trial, threshold: float, window: float = 1.0
) -> dict[str, float | bool | None]:
    """The per-trial figures of the module docstring (units of the trial's space)."""
    within = np.flatnonzero(trace.seen <= threshold)
    reached_at = float(trace.t[within[0]] - trial.t_start) if len(within) else None
    return {
        "reached": reached_at is not None,
        "time_s": reached_at,
        "error": _rms_tail(trace.t, trace.seen, trial.t_end, window),
        "true_error": _rms_tail(trace.t_true, trace.true, trial.t_end, window),
        "path_length": _path_length(trace.seen_path),
        "duration_s": trial.t_end - trial.t_start,
    }


def mean_sd(values: list[float | None]) -> tuple[float | None, float | None]:
    """Mean and sample standard deviation of the values that exist."""
    have = [v for v in values if v is not None]
    if not have:
        return None, None
    return float(np.mean(have)), float(np.std(have, ddof=1)) if len(have) > 1 else 0.0
