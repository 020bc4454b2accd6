"""The experiments' own figures (PNG, matplotlib's Agg canvas: no display, no pyplot state).

Each function takes what it draws as plain arrays and writes one file. Units: pixels in the
left image (u right, v down, drawn as the eye sees it), centimetres in the root frame,
degrees for joints, sim seconds for time.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

TIME_LABEL = "time since the trial start (s, sim)"


def averaged_paths_2d(
    path: Path,
    title: str,
    paths: Mapping[str, Sequence[np.ndarray]],
    targets: Sequence[Sequence[float]],
    radius_px: float,
    size: tuple[int, int] = (320, 240),
) -> Path:
    """Averaged hand paths in the left image: ``paths[condition]`` holds one (N, 2) path (px)
    per target; each target is drawn as its "reached" disk of ``radius_px``. The view is the
    part of the ``size`` image around the targets and paths."""
    fig = Figure(figsize=(7.0, 5.6), layout="constrained")
    ax = fig.add_subplot()
    for i, target in enumerate(targets):
        ax.add_patch(Circle(target, radius_px, fill=False, color="tab:red", lw=1.2))
        ax.plot(
            *target, "+", color="tab:red", ms=8, label="targets, reached disk" if i == 0 else None
        )
    for n, (condition, per_target) in enumerate(paths.items()):
        for i, p in enumerate(per_target):
            if len(p) == 0:
                continue
            ax.plot(p[:, 0], p[:, 1], color=f"C{n}", lw=1.6, label=condition if i == 0 else None)
            ax.plot(p[0, 0], p[0, 1], "o", color=f"C{n}", ms=4)
    width, height = size
    drawn = [np.asarray(targets, dtype=float)]
    drawn += [p for per_target in paths.values() for p in per_target if len(p)]
    points = np.concatenate(drawn)
    points = points[np.all(np.isfinite(points), axis=1)]
    low = np.maximum(points.min(axis=0) - 25.0, 0.0)
    high = np.minimum(points.max(axis=0) + 25.0, (width, height))
    ax.set_xlim(low[0], high[0])
    ax.set_ylim(high[1], low[1])
    ax.set_aspect("equal")
    ax.set_xlabel("u (px, left eye)")
    ax.set_ylabel("v (px)")
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    return path


@dataclass(frozen=True)
class Line:
    """One curve of a panel: ``y`` at ``t``; ``style`` a matplotlib format ("-", "--" …)."""

    label: str | None
    t: np.ndarray
    y: np.ndarray
    style: str = "-"
    colour: str | None = None


@dataclass(frozen=True)
class Panel:
    title: str
    ylabel: str
    lines: Sequence[Line] = ()
    marks: Sequence[float] = ()  #: times drawn as dotted vertical lines
    xlabel: str = TIME_LABEL


def panels(path: Path, title: str, rows: Sequence[Sequence[Panel]]) -> Path:
    """A grid of time-series panels, one row per sequence."""
    ncols = max(len(r) for r in rows)
    fig = Figure(figsize=(5.0 * ncols, 2.8 * len(rows) + 0.6), layout="constrained")
    grid = fig.subplots(len(rows), ncols, squeeze=False)
    for r, row in enumerate(rows):
        for c in range(ncols):
            ax = grid[r][c]
            if c >= len(row):
                ax.set_visible(False)
                continue
            panel = row[c]
            for line in panel.lines:
                ax.plot(line.t, line.y, line.style, color=line.colour, label=line.label, lw=1.3)
            for t in panel.marks:
                ax.axvline(t, color="grey", ls=":", lw=1)
            ax.set_title(panel.title, fontsize=10)
            ax.set_ylabel(panel.ylabel)
            ax.set_xlabel(panel.xlabel)
            ax.grid(alpha=0.3)
            if any(line.label for line in panel.lines):
                ax.legend(fontsize=7, loc="best")
    fig.suptitle(title)
    fig.savefig(path, dpi=100)
    return path
