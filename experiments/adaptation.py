"""Experiment 3 of the seed paper: online adaptation to a moved visual marker.

The right arm and the torso hold the hand at a fixed 3-D attractor ρ (stereo vision, head still
at the start pose). Once the arm has settled, the hand marker is moved on the hand (the world
rpc ``set_marker_offset``, palm frame): sideways to the left or right, onto a finger, onto the
forearm — the paper did it with a marker on a tool held by a human. The controller's forward
model g_v(μ) still puts the marker at its nominal place, so the seen hand s_v jumps by the
displacement d while the encoders do not move: a visuo-proprioceptive conflict. One trial per
displacement, each from the start pose with a fresh controller (:mod:`experiments.driving`).

From the record, per displacement (root frame; ``t_d`` the moment the marker moved):

- *d*: the jump of the true marker centre (``world/truth``) at ``t_d`` (cm);
- *motion m*: the true marker's motion from just after the jump to the trial's end (cm),
  caused by the arm's action; the *angle* between m and d (the paper: opposite, 180°) and the
  *compensation* −m·d/|d|² (1: the marker brought back to where it was, onto ρ);
- *belief drift*: μ(end) − μ(t_d) per joint (deg); the believed hand g_v(μ) against the
  model's hand at the encoders g_v(s_p) at the end (cm), and that offset's component along d
  (positive: the believed hand drifted towards the seen marker, the hand-localisation drift
  of a body illusion); s_p − μ at the end (deg);
- *visual error*: |s_v − ρ| (stereo-seen marker against the attractor, cm), RMS over the last
  second before ``t_d`` (settled) and over the trial's last second (final).

The paper: the arm moves opposite to the displacement and the belief finds a new equilibrium;
sideways it reaches ρ again; on a finger or the forearm the conflict is larger and the marker
does not fully reach ρ, but the motion is still opposite.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from components.analysis.series import Run
from deploy.harness import ComponentSpec
from experiments import metrics
from experiments.common import (
    Options,
    Progress,
    deployment_per_seed,
    fmt,
    overrides,
    recorder_component,
    sim_component,
    table,
    write_results,
)
from experiments.driving import finish, fresh_start, hold
from experiments.figures import Line, Panel, panels
from experiments.measures import stats
from experiments.records import detail, load_runs, marks, run_settings
from experiments.stack import RunningStack
from experiments.watch import seen_error
from kinematics import nominal_model

NAME = "adaptation"
#: The start pose's hand (m, root frame): the arm starts at the attractor.
DEFAULT_TARGET = (-0.325, 0.10, 0.05)
#: Marker displacements (palm frame, m), added to the marker's offset at the start. At the
#: start pose palm −y is the robot's (and the image's) left, +x runs along the fingers and
#: −x back along the forearm (the wrist is 6 cm behind the palm, the elbow 20 cm).
DISPLACEMENTS: dict[str, tuple[float, float, float]] = {
    "left": (0.0, -0.04, 0.0),
    "right": (0.0, 0.04, 0.0),
    "finger": (0.05, 0.0, 0.0),
    "forearm": (-0.12, 0.0, 0.0),
}
OBJECT_AWAY = ("0.3", "0.0", "0.0")
ARM = "arm"
#: The marker jump is looked for this long (sim s) after the displacement mark.
JUMP_WINDOW_S = 0.5
#: Where the trial's end positions are averaged (sim s before the end).
END_WINDOW_S = 0.5
#: The newest belief at most this old (sim s) stands for a moment (a loaded machine can stall
#: a controller for a few ticks).
BELIEF_AGE_S = 0.5
SINCE = "time since the marker moved (s, sim)"


@dataclass
class AdaptationOptions(Options):
    target: list[float] = field(default_factory=lambda: list(DEFAULT_TARGET))
    displacements: list[str] = field(default_factory=lambda: list(DISPLACEMENTS))
    baseline_s: float = 6.0
    adapt_s: float = 15.0

    @classmethod
    def parse(cls, argv: list[str] | None) -> AdaptationOptions:
        parser = Options.parser(NAME, __doc__, discrepancy="none")
        parser.add_argument(
            "--target",
            default=",".join(f"{x:g}" for x in DEFAULT_TARGET),
            help="the fixed attractor X,Y,Z (m, root frame; default the start pose's hand)",
        )
        parser.add_argument(
            "--displacements",
            default=",".join(DISPLACEMENTS),
            help=f"comma-separated subset of {', '.join(DISPLACEMENTS)} (default all)",
        )
        parser.add_argument(
            "--baseline",
            type=float,
            default=6.0,
            help="sim seconds at the attractor before the marker moves",
        )
        parser.add_argument(
            "--adapt", type=float, default=15.0, help="sim seconds after the marker moved"
        )
        args = parser.parse_args(argv)
        opts = cls(**vars(Options.from_args(args)))
        try:
            opts.target = [float(x) for x in args.target.split(",")]
        except ValueError:
            raise SystemExit(f"--target {args.target!r}: expected X,Y,Z") from None
        if len(opts.target) != 3 or not all(np.isfinite(opts.target)):
            raise SystemExit(f"--target {args.target!r}: expected X,Y,Z")
        opts.displacements = [d.strip() for d in args.displacements.split(",") if d.strip()]
        if not opts.displacements or any(d not in DISPLACEMENTS for d in opts.displacements):
            raise SystemExit(f"--displacements: expected some of {', '.join(DISPLACEMENTS)}")
        if not (args.baseline > 0 and args.adapt > 0):
            raise SystemExit("--baseline and --adapt must be positive")
        opts.baseline_s, opts.adapt_s = args.baseline, args.adapt
        return opts


def components(opts: AdaptationOptions, seed: int) -> list[ComponentSpec]:
    arm = ["--arm", "right", "--name", "{name}", "--space", "3d", "--attractor", "target"]
    return [
        sim_component(opts, seed, ["--object", *OBJECT_AWAY]),
        ComponentSpec("vision", "vision"),
        ComponentSpec(
            ARM,
            "arm",
            ["--controller", "active-inference", *arm, *overrides(opts.arm_overrides)],
            controls=["torso", "right_arm"],
            controller="active-inference",
        ),
        recorder_component(),
    ]


def drive(stack: RunningStack, opts: AdaptationOptions, progress: Progress, seed: int) -> None:
    """One trial per displacement: settle at ρ, move the marker, adapt; marks in the record."""
    watcher = stack.watcher()
    watcher.wait_sim(0.0)
    initial = [float(x) for x in stack.world("info")["marker_offset"]["right"]]
    settings = {"seed": seed, "discrepancy": opts.discrepancy, "marker_offset": initial}
    stack.event(NAME, watcher.t, "start", detail=json.dumps(settings))
    goal = np.asarray(opts.target, dtype=float)

    def send(t: float) -> None:
        stack.target(ARM, t, "3d", goal)

    for i, name in enumerate(opts.displacements):
        t0 = fresh_start(stack, watcher, [ARM])
        mark = {"trial": i, "condition": name, "space": "3d", "target": list(opts.target)}
        stack.event(NAME, t0, "trial_start", **mark)
        hold(watcher, send, opts.baseline_s)
        before = seen_error(watcher.snapshot(), goal)
        offset = [a + b for a, b in zip(initial, DISPLACEMENTS[name], strict=True)]
        change = {"displacement_palm": list(DISPLACEMENTS[name]), "offset": offset}
        stack.event(NAME, watcher.t, "event", trial=i, condition=name, detail=json.dumps(change))
        stack.world("set_marker_offset", arm="right", offset=offset)
        hold(watcher, send, opts.adapt_s)
        after = seen_error(watcher.snapshot(), goal)
        stack.event(NAME, watcher.t, "trial_end", **mark)
        progress(
            f"{name}: seen error {fmt(None if before is None else 100 * before)} cm before the "
            f"marker moved, {fmt(None if after is None else 100 * after)} cm at the end"
        )
    finish(stack, watcher, NAME)


# --- results from the record -------------------------------------------------------------------


def _at(t: np.ndarray, values: np.ndarray, t0: float, t1: float) -> np.ndarray | None:
    """Mean of the finite rows of ``values`` with t0 ≤ t ≤ t1, None if none."""
    rows = values[(t >= t0) & (t <= t1)]
    rows = rows[np.all(np.isfinite(rows), axis=1)]
    return rows.mean(axis=0) if len(rows) else None


def marker_jump(run: Run, t_d: float) -> tuple[float, np.ndarray, np.ndarray] | None:
    """(time, marker before, marker after) of the largest step of the true right marker within
    ``JUMP_WINDOW_S`` after ``t_d`` (m), None without truth there."""
    truth = run.truth
    if truth is None:
        return None
    inside = np.flatnonzero((truth.t >= t_d - 0.05) & (truth.t <= t_d + JUMP_WINDOW_S))
    if len(inside) < 2:
        return None
    p = truth.hand_right[inside]
    k = int(np.argmax(np.linalg.norm(np.diff(p, axis=0), axis=1)))
    return float(truth.t[inside[k + 1]]), p[k], p[k + 1]


def model_hand(run: Run, t: float) -> np.ndarray:
    """g_v(s_p): the nominal model's right marker at the recorded encoders at ``t`` (m)."""
    return nominal_model().marker_position("right", run.encoders_at(t))


def trial_results(run: Run, trial: metrics.Trial, t_d: float) -> dict[str, Any]:
    """The figures of the module docstring for one displacement."""
    out: dict[str, Any] = {"condition": trial.condition, "target": trial.target.tolist()}
    trace = metrics.error_trace(run, trial)
    before = trace.seen[(trace.t >= t_d - 1.0) & (trace.t < t_d) & np.isfinite(trace.seen)]
    final = trace.seen[(trace.t >= trial.t_end - 1.0) & np.isfinite(trace.seen)]
    out["error_before_cm"] = 100 * float(np.sqrt(np.mean(before**2))) if len(before) else None
    out["final_error_cm"] = 100 * float(np.sqrt(np.mean(final**2))) if len(final) else None
    jump = marker_jump(run, t_d)
    if jump is not None and run.truth is not None:
        t_jump, p_before, p_after = jump
        p_end = _at(run.truth.t, run.truth.hand_right, trial.t_end - END_WINDOW_S, trial.t_end)
        d = p_after - p_before
        m = p_end - p_after
        out.update(
            displacement_cm=(100 * d).tolist(),
            displacement_norm_cm=100 * float(np.linalg.norm(d)),
            motion_cm=(100 * m).tolist(),
            motion_norm_cm=100 * float(np.linalg.norm(m)),
            angle_deg=float(np.degrees(np.arctan2(np.linalg.norm(np.cross(m, d)), m @ d))),
            compensation=float(-(m @ d) / (d @ d)),
            t_jump=t_jump,
        )
    belief = run.beliefs.get(ARM)
    if belief is not None and jump is not None:
        i_d = belief.index_before(jump[0], BELIEF_AGE_S)
        i_end = belief.index_before(trial.t_end, BELIEF_AGE_S)
        if i_d is not None and i_end is not None:
            d = np.asarray(out["displacement_cm"]) / 100
            perceived = belief.hand_predicted[i_end] - model_hand(run, belief.t[i_end])
            out.update(
                joints=list(belief.joints),
                belief_drift_deg=np.degrees(belief.mu[i_end] - belief.mu[i_d]).tolist(),
                encoder_change_deg=np.degrees(
                    belief.encoders[i_end] - belief.encoders[i_d]
                ).tolist(),
                final_proprio_error_deg=np.degrees(belief.error_proprio[i_end]).tolist(),
                perceived_hand_offset_cm=(100 * perceived).tolist(),
                perceived_drift_along_d_cm=100 * float(perceived @ d / np.linalg.norm(d)),
            )
    return out


def summarize(record: Path | list[Path]) -> dict[str, Any]:
    """The results from the record alone."""
    out: dict[str, Any] = {"experiment": NAME, "displacements": []}
    for run in load_runs(record):
        out.setdefault("settings", run_settings(run, NAME))
        moved = {m.trial: m.t for m in marks(run, NAME, "event") if "offset" in detail(m)}
        for trial in metrics.trials(run):
            if trial.experiment == NAME and trial.index in moved:
                out["displacements"].append(trial_results(run, trial, moved[trial.index]))
    rows = out["displacements"]
    out["angle_deg"] = stats(r.get("angle_deg") for r in rows)
    out["opposite"] = sum(r.get("angle_deg", 0.0) > 90.0 for r in rows)
    return out


def report(results: dict[str, Any]) -> str:
    head = [
        "displacement",
        "|d| cm",
        "|m| cm",
        "angle(m, d)",
        "compensation",
        "drift along d cm",
        "|Δμ| deg",
        "error before cm",
        "final error cm",
    ]
    rows = []
    for r in results["displacements"]:
        drift = r.get("belief_drift_deg")
        rows.append(
            [
                r["condition"],
                fmt(r.get("displacement_norm_cm")),
                fmt(r.get("motion_norm_cm")),
                fmt(r.get("angle_deg"), 0) + "°" if "angle_deg" in r else "—",
                fmt(r.get("compensation")),
                fmt(r.get("perceived_drift_along_d_cm")),
                fmt(float(np.linalg.norm(drift)) if drift else None, 1),
                fmt(r.get("error_before_cm")),
                fmt(r.get("final_error_cm")),
            ]
        )
    paper = (
        "paper (real iCub): the arm moves opposite to the displacement (180°) and the belief "
        "finds a new equilibrium; on a finger or the forearm ρ is not fully reached"
    )
    return table(head, rows) + "\n" + paper


def figure(record: Path | list[Path], path: Path, title: str) -> Path:
    """Per displacement: the arm's motion at the true marker (root frame), the jump of the
    marker left out, with the full-compensation level −d dashed; belief and encoders relative
    to the belief at the jump (deg)."""
    rows = []
    for run in load_runs(record):
        moved = {m.trial: m.t for m in marks(run, NAME, "event") if "offset" in detail(m)}
        belief = run.beliefs.get(ARM)
        for trial in metrics.trials(run):
            jump = marker_jump(run, moved.get(trial.index, np.nan))
            if trial.experiment != NAME or jump is None or run.truth is None:
                continue
            t_jump, p_before, p_after = jump
            inside = (run.truth.t >= trial.t_start) & (run.truth.t <= trial.t_end)
            t = run.truth.t[inside] - t_jump
            # The arm's own motion at the marker: relative to the marker before the jump, and
            # after it to the marker just after the jump (the jump itself is no motion).
            base = np.where((t < 0)[:, None], p_before, p_after)
            motion = 100 * (run.truth.hand_right[inside] - base)
            d = 100 * (p_after - p_before)
            lines = [Line(f"{a}", t, motion[:, k], "-", f"C{k}") for k, a in enumerate("xyz")]
            lines += [Line(None, t[[0, -1]], np.full(2, -d[k]), "--", f"C{k}") for k in range(3)]
            marker = Panel(
                f"{trial.condition}: arm motion at the marker (cm), −d dashed",
                "cm",
                lines,
                (),
                SINCE,
            )
            joint_lines = []
            if belief is not None:
                use = (belief.t >= trial.t_start) & (belief.t <= trial.t_end)
                i_d = belief.index_before(t_jump, BELIEF_AGE_S)
                for k, joint in enumerate(belief.joints):
                    name = joint.split("/")[-1]
                    base = belief.mu[i_d, k] if i_d is not None else 0.0
                    tb = belief.t[use] - t_jump
                    joint_lines.append(
                        Line(f"μ {name}", tb, np.degrees(belief.mu[use, k] - base), "-", f"C{k}")
                    )
                    joint_lines.append(
                        Line(None, tb, np.degrees(belief.encoders[use, k] - base), ":", f"C{k}")
                    )
            joints = Panel(
                "belief μ (solid), encoders s_p (dotted) − μ(t_d)", "deg", joint_lines, (), SINCE
            )
            rows.append([marker, joints])
    return panels(path, title, rows or [[Panel("no displacement trials", "")]])


def run(opts: AdaptationOptions) -> list[dict[str, Any]]:
    all_results = []
    runs = deployment_per_seed(
        NAME,
        opts,
        lambda seed: components(opts, seed),
        lambda stack, seed, progress: drive(stack, opts, progress, seed),
    )
    for seed, stack, progress in runs:
        results = summarize(stack.record)
        fig = figure(stack.record, stack.run_dir / "adaptation.png", f"Experiment 3, seed {seed}")
        results.update(seed=seed, record=str(stack.record), figures=[str(fig)])
        write_results(stack.run_dir / "results.json", results)
        all_results.append(results)
        progress(f"results in {stack.run_dir / 'results.json'}")
    return all_results
