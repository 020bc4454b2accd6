"""Measures of hand paths that the experiments report (pure numpy, units of the inputs).

- :func:`resample`: a path (N, K) sampled at times t, linearly interpolated on a grid,
  held at its first and last sample outside them; unseen rows (NaN) are skipped.
- :func:`average_path`: the mean of several trials' paths at equal times since their starts
  (the paper's "averaged trajectory"); a trial that ended holds its last position.
- :func:`swings`: how many times a distance to a target grew again by more than ``amplitude``
  after having shrunk (a hysteresis count of the approach's reversals: 0 for a monotone
  approach, one per swing away for an oscillating one; smaller wiggles, such as the vision's
  sub-pixel noise, are not counted).
- :func:`jitter`: RMS distance of a path from its local straight-line fit over ``window``
  seconds, the amplitude of the shaking that noisy encoders put on the hand.
- :func:`stats`: mean, sample sd and count of the values that exist.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from experiments.metrics import mean_sd


def resample(t: np.ndarray, points: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """(len(grid), K) ``points`` at the ``grid`` times; all-NaN if no row is finite."""
    points = np.asarray(points, dtype=float)
    seen = np.all(np.isfinite(points), axis=1)
    out = np.full((len(grid), points.shape[1]), np.nan)
    if not seen.any():
        return out
    for k in range(points.shape[1]):
        out[:, k] = np.interp(grid, t[seen], points[seen, k])
    return out


def average_path(
    trials: Sequence[tuple[np.ndarray, np.ndarray]], step: float = 1.0 / 30.0
) -> tuple[np.ndarray, np.ndarray]:
    """(grid, mean path) of trials given as (t since the trial start, (N, K) points); the grid
    runs from 0 to the longest trial's end every ``step`` s."""
    trials = [(t, p) for t, p in trials if len(t)]
    if not trials:
        return np.empty(0), np.empty((0, 0))
    end = max(float(t[-1]) for t, _ in trials)
    grid = np.arange(0.0, end + 0.5 * step, step)
    paths = np.stack([resample(t, p, grid) for t, p in trials])
    with np.errstate(all="ignore"):
        mean = np.nanmean(paths, axis=0) if np.isfinite(paths).any() else paths[0]
    return grid, mean


def swings(distance: np.ndarray, amplitude: float) -> int:
    """Reversals of an approach: rises of more than ``amplitude`` above the lowest value since
    the last counted reversal (NaN samples are skipped)."""
    values = np.asarray(distance, dtype=float)
    values = values[np.isfinite(values)]
    count = 0
    approaching = True
    extreme = values[0] if len(values) else 0.0
    for value in values:
        if approaching:
            extreme = min(extreme, value)
            if value > extreme + amplitude:
                count += 1
                approaching, extreme = False, value
        else:
            extreme = max(extreme, value)
            if value < extreme - amplitude:
                approaching, extreme = True, value
    return count


def jitter(t: np.ndarray, points: np.ndarray, window: float = 0.3) -> float | None:
    """RMS distance (units of ``points``) of the seen path from its local straight-line fit
    (least squares over the samples within ``window``/2 s of each one, so that steady motion
    is not shaking); None with fewer than 3 seen samples."""
    seen = np.all(np.isfinite(points), axis=1)
    t, points = np.asarray(t)[seen], np.asarray(points)[seen]
    if len(t) < 3:
        return None
    residuals = np.empty(len(t))
    for i, ti in enumerate(t):
        near = np.abs(t - ti) <= 0.5 * window
        if near.sum() < 3:
            residuals[i] = 0.0
            continue
        dt = t[near] - ti
        design = np.column_stack([np.ones_like(dt), dt])
        coef, *_ = np.linalg.lstsq(design, points[near], rcond=None)
        residuals[i] = np.linalg.norm(points[i] - coef[0])
    return float(np.sqrt(np.mean(residuals**2)))


def stats(values: Iterable[float | None]) -> dict[str, float | int | None]:
    """{"mean", "sd", "n"} of the values that are not None."""
    have = [float(v) for v in values if v is not None]
    mean, sd = mean_sd(have)
    return {"mean": mean, "sd": sd, "n": len(have)}
