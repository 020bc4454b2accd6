"""``aicub plot FILE… -o DIR``: the seed paper's figures of a recorded run, as PNG files.

From the record alone (:func:`components.analysis.series.load_run`), time axes in simulation
seconds, angles in degrees, 3-D paths and the scene in m (root frame), visual errors and
distances to the target in cm (3-D) or px (2-D):

- ``paths_<controller>.png``: paths of the seen hand s_v, the predicted hand g_v(μ), the
  target ρ and the true hand (3-D root frame; the left image in 2-D);
- ``belief_<controller>.png``: belief μ against the encoders s_p, per joint;
- ``prediction_errors_<controller>.png``: s_p − μ, s_v − g_v(μ), μ′ − f over time;
- ``free_energy.png``: free energy of every controller (arm and head);
- ``target_error.png``: distance of the hand to the target (arm controllers), of the tracked
  target (the object, or a hand) to the image centre as the head's beliefs carry it (head
  controllers);
- ``encoders.png``: every recorded joint;
- ``scene.png``: seen and true hand and object, when no 3-D arm controller was recorded.

Recorded trial starts (``experiments/<e>/events``) are dotted vertical lines on the free
energy and target error panels.

Figures are drawn on :class:`matplotlib.figure.Figure` with the Agg canvas: no pyplot state,
no display needed.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from components.analysis.errors import centring_error, target_errors
from components.analysis.series import BeliefSeries, Run, load_run
from components.records import failure
from kinematics.camera import ICUB_SIM_CAMERA

TIME_LABEL = "simulation time (s)"
#: The paper's "reached" thresholds: a 0.5 cm sphere (3-D, experiment 4), a 5 px disk (2-D).
REACHED = {"3d": 0.5, "2d": 5.0}
COLOURS = {"seen": "tab:orange", "predicted": "tab:blue", "target": "tab:red", "truth": "black"}
STYLES = {"seen": "-", "predicted": "--", "truth": ":"}
LABELS = {
    "seen": "seen hand $s_v$",
    "predicted": r"predicted hand $g_v(\mu)$",
    "target": r"target $\rho$",
    "truth": "true hand (simulator)",
}
ERROR_LABELS = {
    "seen": r"seen hand $\|s_v - \rho\|$",
    "predicted": r"predicted hand $\|g_v(\mu) - \rho\|$",
    "truth": "true hand (simulator)",
}


class FigureFile(NamedTuple):
    path: Path
    description: str


def _visual_scale(space: str) -> tuple[float, str]:
    """Factor from wire units to plotted units, and the unit's name."""
    return (100.0, "cm") if space != "2d" else (1.0, "px")


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def _short(joint: str) -> str:
    return joint.split("/", 1)[-1]


def _nothing(ax: Axes, text: str) -> None:
    """A grey note in the middle of an empty panel (3-D axes place 2-D text with text2D)."""
    place = ax.text2D if hasattr(ax, "text2D") else ax.text
    place(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="grey")


# --- figures ---------------------------------------------------------------------------------


def paths_figure(belief: BeliefSeries, run: Run) -> Figure:
    """The hand's paths: seen, predicted, target (and the truth in 3-D)."""
    fig = Figure(figsize=(7, 6), layout="tight")
    curves = {
        "seen": belief.hand_seen,
        "predicted": belief.hand_predicted,
        "target": belief.target,
    }
    if belief.space == "2d":
        ax = fig.add_subplot()
        for name, xy in curves.items():
            _path(ax, name, xy.T)
        camera = run.cameras.get("left", ICUB_SIM_CAMERA)
        ax.set_xlim(0, camera.width)
        ax.set_ylim(camera.height, 0)  # image rows grow downward
        ax.set_aspect("equal")
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
        ax.set_title(f"{belief.controller}: hand in the left image")
    else:
        if run.truth is not None and belief.arm is not None:
            curves["truth"] = run.truth.hand(belief.arm)
        ax = fig.add_subplot(projection="3d")
        for name, xyz in curves.items():
            _path(ax, name, xyz.T)
        _equal_3d(ax, list(curves.values()))
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.set_title(f"{belief.controller}: hand paths, root frame (x back, y right, z up)")
    ax.legend(loc="best", fontsize="small")
    return fig


def _path(ax: Axes, name: str, coords: np.ndarray) -> None:
    """One path with its start (o) and end (x) marked; skips a path that is all NaN."""
    finite = np.all(np.isfinite(coords), axis=0)
    if not finite.any():
        return
    if name == "target":
        # The target jumps between fixed points: mark each distinct one, no connecting line.
        points = np.unique(np.round(coords[:, finite].T, 6), axis=0).T
        ax.plot(*points, "*", color=COLOURS[name], markersize=12, label=LABELS[name])
        return
    ax.plot(*coords, STYLES[name], color=COLOURS[name], label=LABELS[name])
    first, last = coords[:, np.argmax(finite)], coords[:, len(finite) - 1 - np.argmax(finite[::-1])]
    ax.plot(*first[:, None], "o", color=COLOURS[name], markersize=5)
    ax.plot(*last[:, None], "x", color=COLOURS[name], markersize=7)


def _equal_3d(ax, arrays: list[np.ndarray]) -> None:
    """Same scale on the three axes, so that the paths' geometry is not distorted."""
    points = np.vstack([a[np.all(np.isfinite(a), axis=1)] for a in arrays if a.size])
    if not len(points):
        return
    centre = (points.max(axis=0) + points.min(axis=0)) / 2
    half = max(float(np.max(points.max(axis=0) - points.min(axis=0))) / 2, 0.01)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))


def belief_figure(belief: BeliefSeries) -> Figure:
    """μ against s_p, one panel per belief joint (deg)."""
    n = len(belief.joints)
    cols = 2 if n > 1 else 1
    rows = max(math.ceil(n / cols), 1)
    fig = Figure(figsize=(5 * cols, 2.4 * rows + 0.6), layout="tight")
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False).ravel()
    for j, joint in enumerate(belief.joints):
        ax = axes[j]
        ax.plot(belief.t, np.degrees(belief.mu[:, j]), color="tab:blue", label=r"belief $\mu$")
        ax.plot(
            belief.t,
            np.degrees(belief.encoders[:, j]),
            "--",
            color="tab:green",
            label="encoder $q$",
        )
        ax.set_title(_short(joint), fontsize="medium")
        ax.set_ylabel("angle (deg)")
        ax.set_xlabel(TIME_LABEL)
    for ax in axes[max(n, 1) :]:
        ax.set_visible(False)
    if n:
        axes[0].legend(fontsize="small")
    else:
        _nothing(axes[0], "the belief has no joints")
    fig.suptitle(f"{belief.controller}: belief and encoders")
    return fig


def prediction_errors_figure(belief: BeliefSeries) -> Figure:
    """The prediction errors over time: proprioceptive (position and velocity), visual and
    dynamics; a term the controller had off says so in its panel."""
    scale, unit = _visual_scale(belief.space)
    fig = Figure(figsize=(8, 10), layout="tight")
    ax_p, ax_pv, ax_v, ax_d = fig.subplots(4, 1, sharex=True)
    per_joint = (
        (ax_p, belief.error_proprio, r"$s_p - \mu$ (deg)", "proprioceptive prediction error"),
        (ax_pv, belief.error_velocity, r"$s_p' - \mu'$ (deg/s)", "velocity prediction error"),
        (ax_d, belief.error_dynamics, r"$\mu' - f$ (deg/s)", "dynamics prediction error"),
    )
    for ax, errors, ylabel, title in per_joint:
        if np.isfinite(errors).any():
            for j, joint in enumerate(belief.joints):
                ax.plot(belief.t, np.degrees(errors[:, j]), label=_short(joint))
        else:
            _nothing(ax, "no such term recorded")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
    if belief.joints and np.isfinite(belief.error_proprio).any():
        ax_p.legend(fontsize="x-small", ncol=2)
    axis_names = ("x", "y", "z") if belief.visual_size == 3 else ("u", "v")
    if np.isfinite(belief.error_visual).any():
        for k, name in enumerate(axis_names):
            ax_v.plot(belief.t, scale * belief.error_visual[:, k], label=name)
        ax_v.legend(fontsize="x-small")
    else:
        _nothing(ax_v, "no visual term recorded")
    ax_v.set_ylabel(rf"$s_v - g_v(\mu)$ ({unit})")
    ax_v.set_title("visual prediction error")
    ax_d.set_xlabel(TIME_LABEL)
    fig.suptitle(f"{belief.controller}: prediction errors")
    return fig


def free_energy_figure(run: Run) -> Figure:
    """Free energy over time, one panel per controller (arm controllers first)."""
    beliefs = _ordered(run)
    fig = Figure(figsize=(8, 2.6 * max(len(beliefs), 1) + 0.4), layout="tight")
    axes = fig.subplots(max(len(beliefs), 1), 1, sharex=True, squeeze=False).ravel()
    if not beliefs:
        _nothing(axes[0], "no controller beliefs recorded")
    for ax, belief in zip(axes, beliefs, strict=False):
        ax.plot(belief.t, belief.free_energy, color="tab:purple")
        if len(belief.free_energy) and np.all(belief.free_energy > 0):
            ax.set_yscale("log")
        role = "head" if belief.is_head else f"{belief.arm or ''} arm".strip()
        ax.set_title(f"{belief.controller} ({role})", fontsize="medium")
        ax.set_ylabel("free energy F")
        _trial_marks(ax, run)
    axes[-1].set_xlabel(TIME_LABEL)
    return fig


def target_error_figure(run: Run) -> Figure:
    """Distance to the target over time, per controller."""
    beliefs = _ordered(run)
    fig = Figure(figsize=(8, 2.8 * max(len(beliefs), 1) + 0.4), layout="tight")
    axes = fig.subplots(max(len(beliefs), 1), 1, sharex=True, squeeze=False).ravel()
    if not beliefs:
        _nothing(axes[0], "no controller beliefs recorded")
    for ax, belief in zip(axes, beliefs, strict=False):
        _trial_marks(ax, run)
        if belief.is_head:
            _head_error(ax, belief, run)
            continue
        ax.set_title(f"{belief.controller}: hand to target", fontsize="medium")
        errors = target_errors(belief, run.truth)
        if not any(np.isfinite(error).any() for error in errors.values()):
            # e.g. a user's controller that returns a Command alone: a joint-space Belief
            _nothing(ax, "its beliefs name no hand or target")
            continue
        scale, unit = _visual_scale(belief.space)
        for name, error in errors.items():
            if np.isfinite(error).any():
                ax.plot(
                    belief.t,
                    scale * error,
                    STYLES[name],
                    color=COLOURS[name],
                    label=ERROR_LABELS[name],
                )
        threshold = REACHED.get(belief.space)
        if threshold is not None:
            ax.axhline(threshold, color="grey", lw=0.8, label=f"reached: {threshold:g} {unit}")
        ax.set_ylabel(f"error ({unit})")
        ax.legend(fontsize="x-small")
    axes[-1].set_xlabel(TIME_LABEL)
    return fig


def _head_error(ax: Axes, belief: BeliefSeries, run: Run) -> None:
    """The tracked target (the object, or a hand with ``--track``) as the head saw it: its
    beliefs carry the target's left-eye pixel."""
    camera = run.cameras.get("left", ICUB_SIM_CAMERA)
    ax.set_title(
        f"{belief.controller}: tracked target to image centre (left eye)", fontsize="medium"
    )
    ax.set_ylabel("error (px)")
    if not np.isfinite(belief.hand_seen).any():
        _nothing(ax, "the head saw no target")
        return
    error = centring_error(belief.hand_seen, camera)
    ax.plot(belief.t, error, color="tab:cyan", label="tracked target")
    ax.legend(fontsize="x-small")


def encoders_figure(run: Run) -> Figure:
    """Every recorded part's joints (deg)."""
    parts = list(run.joints.values())
    fig = Figure(figsize=(8, 2.4 * max(len(parts), 1) + 0.4), layout="tight")
    axes = fig.subplots(max(len(parts), 1), 1, sharex=True, squeeze=False).ravel()
    if not parts:
        _nothing(axes[0], "no joint states recorded")
    for ax, series in zip(axes, parts, strict=False):
        for j, name in enumerate(series.names):
            ax.plot(series.t, np.degrees(series.position[:, j]), label=name)
        ax.set_title(series.part, fontsize="medium")
        ax.set_ylabel("angle (deg)")
        ax.legend(fontsize="xx-small", ncol=2, loc="upper right")
    axes[-1].set_xlabel(TIME_LABEL)
    return fig


def scene_figure(run: Run) -> Figure:
    """Seen (stereo) and true positions of the hands and the object, root frame."""
    fig = Figure(figsize=(7, 6), layout="tight")
    ax = fig.add_subplot(projection="3d")
    drawn = []
    for key, series in run.observations.items():
        if np.isfinite(series.xyz).any():
            ax.plot(*series.xyz.T, "-", label=f"seen: {key}")
            drawn.append(series.xyz)
    if run.truth is not None:
        for name in ("hand_right", "hand_left", "object"):
            xyz = getattr(run.truth, name)
            ax.plot(*xyz.T, ":", label=f"truth: {name}")
            drawn.append(xyz)
    if drawn:
        _equal_3d(ax, drawn)
        ax.legend(fontsize="small")
    else:
        _nothing(ax, "no 3-D observations or truth recorded")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title("scene, root frame")
    return fig


def _trial_marks(ax: Axes, run: Run) -> None:
    """Thin vertical lines at the recorded trial starts (ExperimentEvent marks)."""
    if run.events is not None:
        for t in run.events.times("trial_start"):
            ax.axvline(t, color="grey", lw=0.6, ls=":")


def _channel_label(channel: str) -> str:
    """``encoder:right_arm/elbow`` → ``encoder elbow``; ``eye:left`` and ``vision`` as they are."""
    kind, _, joint = channel.partition(":")
    return f"encoder {_short(joint)}" if kind == "encoder" else channel


def precisions_figure(belief: BeliefSeries) -> Figure:
    """The learned precisions 1/Σ per modality on a log scale, the encoders' per joint and
    the seen hand's, with the channels flagged faulty as shaded spans: one row per flagged
    channel under the panels, each span where the controller flagged it."""
    scale, unit = _visual_scale(belief.space)
    spans = belief.fault_spans()
    fig = Figure(figsize=(8, 8), layout="tight")
    ax_p, ax_v, ax_f = fig.subplots(3, 1, sharex=True)
    for j, joint in enumerate(belief.joints):
        ax_p.plot(belief.t, 1.0 / belief.sigma_proprio[:, j], label=_short(joint))
    ax_p.set_yscale("log")
    ax_p.set_ylabel(r"$1/\Sigma_p$ (1/rad²)")
    ax_p.set_title("learned encoder precisions")
    ax_p.legend(fontsize="x-small", ncol=2)
    if np.isfinite(belief.sigma_visual).any():
        ax_v.plot(belief.t, 1.0 / (scale**2 * belief.sigma_visual[:, 0]), color="tab:purple")
        ax_v.set_yscale("log")
    else:
        _nothing(ax_v, "no visual term")
    ax_v.set_ylabel(rf"$1/\Sigma_v$ (1/{unit}²)")
    ax_v.set_title("learned precision of the seen hand")
    for row, stretches in enumerate(spans.values()):
        for start, end in stretches:
            for ax in (ax_p, ax_v):
                ax.axvspan(start, end, color="tab:red", alpha=0.08)
            ax_f.broken_barh([(start, end - start)], (row - 0.4, 0.8), color="tab:red")
    ax_f.set_yticks(range(len(spans)), [_channel_label(c) for c in spans])
    ax_f.set_ylim(-0.6, max(len(spans), 1) - 0.4)
    if not spans:
        _nothing(ax_f, "no channel flagged")
    ax_f.set_title("fault flags")
    ax_f.set_xlabel(TIME_LABEL)
    fig.suptitle(f"{belief.controller}: learned precisions and fault flags")
    return fig


def _ordered(run: Run) -> list[BeliefSeries]:
    """Arm controllers first, then head controllers, each by name."""
    return sorted(run.beliefs.values(), key=lambda b: (b.is_head, b.controller))


# --- the whole set ---------------------------------------------------------------------------


def figures(run: Run) -> list[tuple[str, str, Callable[[], Figure]]]:
    """(file name, description, figure builder) of every figure the run has data for."""
    out: list[tuple[str, str, Callable[[], Figure]]] = []
    for belief in _ordered(run):
        name = _safe(belief.controller)
        if not belief.is_head:
            out.append(
                (
                    f"paths_{name}.png",
                    f"{belief.controller}: seen, predicted, target and true hand paths "
                    f"({belief.space})",
                    lambda b=belief: paths_figure(b, run),
                )
            )
        out.append(
            (
                f"belief_{name}.png",
                f"{belief.controller}: belief μ and encoders per joint (deg)",
                lambda b=belief: belief_figure(b),
            )
        )
        out.append(
            (
                f"prediction_errors_{name}.png",
                f"{belief.controller}: proprioceptive, velocity, visual and dynamics errors",
                lambda b=belief: prediction_errors_figure(b),
            )
        )
        if belief.learned:
            out.append(
                (
                    f"precisions_{name}.png",
                    f"{belief.controller}: learned precisions 1/Σ and fault flags",
                    lambda b=belief: precisions_figure(b),
                )
            )
    out.append(
        ("free_energy.png", "free energy of every controller", lambda: free_energy_figure(run))
    )
    out.append(
        ("target_error.png", "error to the target over time", lambda: target_error_figure(run))
    )
    out.append(("encoders.png", "every recorded joint (deg)", lambda: encoders_figure(run)))
    if not any(b.space == "3d" and not b.is_head for b in run.beliefs.values()):
        out.append(("scene.png", "seen and true hand and object paths", lambda: scene_figure(run)))
    return out


def plot_run(run: Run, out_dir: str | Path, dpi: int = 100) -> list[FigureFile]:
    """Write every figure of ``run`` into ``out_dir`` (created); returns the files written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, description, build in figures(run):
        path = out / name
        build().savefig(path, dpi=dpi)
        written.append(FigureFile(path, description))
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="aicub plot",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("files", nargs="+", type=Path, help="MCAP record (a rotated run: all)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="directory for PNGs")
    parser.add_argument("--dpi", type=int, default=100, help="resolution (default 100)")
    args = parser.parse_args(argv)
    try:
        run = load_run(args.files)
        written = plot_run(run, args.output, args.dpi)
    except Exception as exc:  # any record: a one-line reason, never a traceback
        return failure.report("aicub plot", exc)
    span = run.span
    if span is not None:
        print(f"run: {span[0]:.3f} … {span[1]:.3f} s of simulation time")
    for reason, count in run.skipped.items():
        print(f"left out: {count} messages ({reason})")
    for f in written:
        print(f"{f.path}: {f.description}")
    return 0
