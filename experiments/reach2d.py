"""Reaching static pixel targets in the left eye (the seed paper's experiments 1 and 2).

The right arm reaches each of a few pixel targets in the left image, a number of times, under
each of a set of conditions (sensor modalities, encoder noise levels). Monocular vision (the
left eye, pixels only), the torso locked (its joints are not in the belief, and no controller
commands it), the head held still at the start pose, the object out of view. Each condition
is one deployment (one record); each trial starts from the start pose with a fresh controller
(:func:`experiments.driving.fresh_start`) and a 2-D Target message, and ends ``hold_s`` after
the hand is seen within 5 px of the target, or after ``timeout_s``.

Per trial, from the record (``vision/hand`` left-eye pixels against the target):

- *reached*: seen within ``REACHED_PX`` = 5 px (the paper's disk) at some moment;
- *time*: from the trial start to that moment (s, sim time);
- *path length*: of the seen hand from the trial start to that moment (px; to the trial end
  when not reached), and (reached trials) its ratio to the straight line between the first
  seen point and the point of reaching (1: a straight path);
- *swings*: reversals of the approach by more than ``SWING_PX`` (the oscillation measure);
- *jitter*: RMS of the seen hand about its local 0.3 s straight-line fit (px), the shaking;
- *final error*: RMS of the seen error over the trial's last second (px).

A condition's results: the success rate, and mean ± sd over trials of the others (time and
path over the reached trials). The figure: per condition and target, the seen hand paths of
the repeats averaged at equal times since their trial starts.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from components.analysis.series import Run
from deploy.harness import ComponentSpec
from experiments import metrics
from experiments.common import (
    Options,
    Progress,
    fmt,
    fmt_mean_sd,
    overrides,
    recorder_component,
    sim_component,
    table,
    write_results,
)
from experiments.driving import finish, fresh_start, hold, seen_pixel_error
from experiments.figures import averaged_paths_2d
from experiments.measures import average_path, jitter, stats, swings
from experiments.records import detail, load_runs, new_experiment_dir, run_settings
from experiments.stack import RunningStack

REACHED_PX = 5.0
SWING_PX = 2.0
#: The start pose's hand is near the image centre (165, 122); four targets about 40 px away.
DEFAULT_TARGETS = ((130.0, 100.0), (200.0, 100.0), (200.0, 150.0), (130.0, 150.0))
#: The belief without the torso: the torso is locked.
BELIEF_JOINTS = ("shoulder_roll", "shoulder_yaw", "elbow")
#: Behind the robot (root frame, m): the object stays out of view.
OBJECT_AWAY = ("0.3", "0.0", "0.0")
ARM = "arm"


@dataclass(frozen=True)
class Condition:
    """One deployment's setting: arm parameter overrides and the encoder noise (deg; None:
    the run's ``--encoder-noise-deg``)."""

    name: str
    arm_overrides: tuple[str, ...] = ()
    encoder_noise_deg: float | None = None

    @property
    def folder(self) -> str:
        """The name as a folder name (the run's id)."""
        return re.sub(r"[^A-Za-z0-9_.-]+", "-", self.name).strip("-") or "run"


@dataclass
class Reach2dOptions(Options):
    targets: list[list[float]] = dataclasses.field(
        default_factory=lambda: [list(t) for t in DEFAULT_TARGETS]
    )
    trials: int = 10
    timeout_s: float = 15.0
    hold_s: float = 1.0

    @staticmethod
    def add_reach_arguments(parser: argparse.ArgumentParser) -> None:
        parser.add_argument(
            "--targets",
            help="pixel targets in the left image, 'u,v;u,v;…' (default: four about 40 px "
            "from the start: " + ";".join(f"{u:.0f},{v:.0f}" for u, v in DEFAULT_TARGETS) + ")",
        )
        parser.add_argument(
            "--trials", type=int, default=10, help="reaches of each target (default 10)"
        )
        parser.add_argument(
            "--timeout", type=float, default=15.0, help="sim seconds before a trial gives up"
        )
        parser.add_argument(
            "--hold", type=float, default=1.0, help="sim seconds kept after reaching a target"
        )

    def set_reach_arguments(self, args: argparse.Namespace) -> None:
        if args.trials < 1:
            raise SystemExit("--trials: expected at least 1")
        if not (args.timeout > 0 and args.hold >= 0):
            raise SystemExit("--timeout must be positive and --hold not negative")
        if args.targets:
            self.targets = parse_targets(args.targets)
        self.trials, self.timeout_s, self.hold_s = args.trials, args.timeout, args.hold


def parse_targets(text: str) -> list[list[float]]:
    """'u,v;u,v' → [[u, v], [u, v]] (px); SystemExit naming the bad entry."""
    out = []
    for item in (s for s in text.split(";") if s.strip()):
        try:
            point = [float(x) for x in item.split(",")]
        except ValueError:
            raise SystemExit(f"--targets: {item!r} is not 'u,v'") from None
        if len(point) != 2 or not all(np.isfinite(point)):
            raise SystemExit(f"--targets: {item!r} is not 'u,v'")
        out.append(point)
    if not out:
        raise SystemExit("--targets: no targets")
    return out


def noisy_encoders(opts: Reach2dOptions) -> list[str]:
    """The encoders with noise: as given, else the paper's s_p (the belief's joints)."""
    if opts.encoder_noise_on is not None:
        return opts.encoder_noise_on
    return [f"right_arm/{j}" for j in BELIEF_JOINTS]


def components(opts: Reach2dOptions, seed: int, condition: Condition) -> list[ComponentSpec]:
    noise = condition.encoder_noise_deg
    sim_opts = opts if noise is None else dataclasses.replace(opts, encoder_noise_deg=noise)
    sim_opts = dataclasses.replace(sim_opts, encoder_noise_on=noisy_encoders(opts))
    joints = ", ".join(f'"{j}"' for j in BELIEF_JOINTS)
    flags = [f"joints=[{joints}]", *condition.arm_overrides, *opts.arm_overrides]
    arm = ["--arm", "right", "--name", "{name}", "--space", "2d", "--attractor", "target"]
    return [
        sim_component(sim_opts, seed, ["--object", *OBJECT_AWAY]),
        ComponentSpec("vision", "vision", ["--monocular"]),
        ComponentSpec(
            ARM,
            "arm",
            ["--controller", "active-inference", *arm, *overrides(flags)],
            controls=["right_arm"],
            controller="active-inference",
        ),
        recorder_component(),
    ]


def drive(
    stack: RunningStack,
    opts: Reach2dOptions,
    experiment: str,
    condition: Condition,
    settings: dict[str, Any],
    progress: Progress,
) -> None:
    """Every target ``opts.trials`` times, targets in turn; marks go into the record."""
    watcher = stack.watcher()
    watcher.wait_sim(0.0)
    stack.event(
        experiment, watcher.t, "start", condition=condition.name, detail=json.dumps(settings)
    )
    trial = itertools.count()
    for repeat in range(opts.trials):
        for k, target in enumerate(opts.targets):
            goal = np.asarray(target, dtype=float)
            t0 = fresh_start(stack, watcher, [ARM])
            mark = {
                "trial": next(trial),
                "condition": condition.name,
                "space": "2d",
                "target": [float(x) for x in goal],
                "detail": json.dumps({"target_index": k, "repeat": repeat}),
            }
            stack.event(experiment, t0, "trial_start", **mark)

            def send(t: float, goal=goal) -> None:
                stack.target(ARM, t, "2d", goal)

            reached = hold(
                watcher,
                send,
                opts.timeout_s,
                lambda s, g=goal: (e := seen_pixel_error(s, g)) is not None and e <= REACHED_PX,
            )
            took = watcher.t - t0
            if reached:
                hold(watcher, send, opts.hold_s)
            error = seen_pixel_error(watcher.snapshot(), goal)
            stack.event(experiment, watcher.t, "trial_end", **mark)
            progress(
                f"{condition.name}: target {k + 1}/{len(opts.targets)} {target} repeat "
                f"{repeat + 1}/{opts.trials}: {'reached' if reached else 'not reached'} "
                f"after {took:.1f} s, seen error {fmt(error, 1)} px"
            )
    finish(stack, watcher, experiment, condition=condition.name)


# --- results from the records ------------------------------------------------------------------


def trial_figures(
    run: Run, trial: metrics.Trial
) -> tuple[dict[str, Any], tuple[np.ndarray, np.ndarray]]:
    """The per-trial figures of the module docstring, and the seen path (t since the trial
    start, (N, 2) px)."""
    trace = metrics.error_trace(run, trial)
    m = metrics.reach_metrics(trace, trial, REACHED_PX)
    t = trace.t - trial.t_start
    path = trace.seen_path
    length, straight = m["path_length"], None
    if m["reached"]:  # the path to the moment of reaching, not the hold after it
        until = dataclasses.replace(trial, t_end=trial.t_start + m["time_s"])
        to_reach = metrics.error_trace(run, until)
        length = metrics.reach_metrics(to_reach, until, REACHED_PX)["path_length"]
        seen = to_reach.seen_path[np.all(np.isfinite(to_reach.seen_path), axis=1)]
        straight = float(np.linalg.norm(seen[-1] - seen[0]))
    figures = {
        "target": trial.target.tolist(),
        "target_index": detail(trial).get("target_index"),
        "reached": m["reached"],
        "time_s": m["time_s"],
        "path_length_px": length,
        "path_ratio": length / straight if straight else None,
        "swings": swings(trace.seen, SWING_PX),
        "jitter_px": jitter(trace.t, path),
        "final_error_px": m["error"],
        "duration_s": m["duration_s"],
    }
    return figures, (t, path)


def summarize_conditions(
    records: Path | Sequence[Path], experiment: str
) -> tuple[dict[str, Any], dict[str, list[list[tuple[np.ndarray, np.ndarray]]]]]:
    """(results, paths): results per condition (in record order), and each condition's seen
    paths grouped by target index, for the averaged paths figure."""
    conditions: dict[str, list[dict[str, Any]]] = {}
    trial_paths: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    runs_settings = []
    targets: list[list[float]] = []
    for run in load_runs(records):
        runs_settings.append(run_settings(run, experiment))
        for trial in metrics.trials(run):
            if trial.experiment != experiment:
                continue
            figures, path = trial_figures(run, trial)
            conditions.setdefault(trial.condition, []).append(figures)
            trial_paths.setdefault(trial.condition, []).append(path)
            if trial.target.tolist() not in targets:
                targets.append(trial.target.tolist())
    out: dict[str, Any] = {}
    paths: dict[str, list[list[tuple[np.ndarray, np.ndarray]]]] = {}
    for name, rows in conditions.items():
        paths[name] = [
            [p for r, p in zip(rows, trial_paths[name], strict=True) if r["target"] == target]
            for target in targets
        ]
        reached = [r for r in rows if r["reached"]]
        out[name] = {
            "trials": len(rows),
            "reached": len(reached),
            "success_rate": len(reached) / len(rows),
            "time_s": stats(r["time_s"] for r in reached),
            "path_length_px": stats(r["path_length_px"] for r in reached),
            "path_ratio": stats(r["path_ratio"] for r in reached),
            "swings": stats(r["swings"] for r in rows),
            "jitter_px": stats(r["jitter_px"] for r in rows),
            "final_error_px": stats(r["final_error_px"] for r in rows),
            "per_target": [
                {
                    "target": target,
                    "reached": sum(r["reached"] for r in rows if r["target"] == target),
                    "trials": sum(r["target"] == target for r in rows),
                    "time_s": stats(r["time_s"] for r in reached if r["target"] == target),
                }
                for target in targets
            ],
            "trial_list": rows,
        }
    results = {
        "experiment": experiment,
        "reached_px": REACHED_PX,
        "targets": targets,
        "runs": runs_settings,
        "conditions": out,
    }
    return results, paths


def paths_figure(
    path: Path,
    title: str,
    paths: dict[str, list[list[tuple[np.ndarray, np.ndarray]]]],
    targets: list[list[float]],
) -> Path:
    averaged = {
        name: [average_path(trials)[1] for trials in per_target]
        for name, per_target in paths.items()
    }
    return averaged_paths_2d(path, title, averaged, targets, REACHED_PX)


def _mean_sd(s: dict[str, Any], digits: int = 1) -> str:
    return fmt_mean_sd(s["mean"], s["sd"], digits)


def report(results: dict[str, Any], paper: str) -> str:
    head = [
        "condition",
        "reached",
        "time s",
        "path px",
        "path/straight",
        "swings",
        "jitter px",
        "final error px",
    ]
    rows = [
        [
            name,
            f"{c['reached']}/{c['trials']} ({100 * c['success_rate']:.0f} %)",
            _mean_sd(c["time_s"]),
            _mean_sd(c["path_length_px"], 0),
            _mean_sd(c["path_ratio"], 2),
            _mean_sd(c["swings"]),
            _mean_sd(c["jitter_px"], 2),
            _mean_sd(c["final_error_px"]),
        ]
        for name, c in results["conditions"].items()
    ]
    return table(head, rows) + "\n" + paper


def run(
    opts: Reach2dOptions,
    experiment: str,
    conditions: Sequence[Condition],
    title: str,
) -> list[dict[str, Any]]:
    """Each seed: one deployment per condition, then the results and figure of all."""
    all_results = []
    for seed in opts.seeds():
        folder = new_experiment_dir(opts.out, f"{experiment}-seed{seed}")
        records = []
        for condition in conditions:
            progress = Progress(f"{experiment} {condition.name} seed {seed}", opts.quiet)
            settings = {
                "seed": seed,
                "discrepancy": opts.discrepancy,
                "encoder_noise_deg": opts.encoder_noise_deg
                if condition.encoder_noise_deg is None
                else condition.encoder_noise_deg,
                "encoder_noise_on": noisy_encoders(opts),
                "arm_overrides": [*condition.arm_overrides, *opts.arm_overrides],
                "belief_joints": list(BELIEF_JOINTS),
            }
            progress(f"starting the deployment ({json.dumps(settings)})")
            with RunningStack(
                experiment,
                components(opts, seed, condition),
                folder,
                condition.folder,
                clock=opts.clock,
            ) as stack:
                progress(f"all components live ({opts.clock} clock); record {stack.record}")
                drive(stack, opts, experiment, condition, settings, progress)
                stack.end_of_run()
            records.append(stack.record)
        results, paths = summarize_conditions(records, experiment)
        figure = paths_figure(folder / "paths.png", f"{title}, seed {seed}", paths, opts.targets)
        results.update(
            seed=seed,
            discrepancy=opts.discrepancy,
            records=[str(r) for r in records],
            figures=[str(figure)],
            record=str(folder),
        )
        write_results(folder / "results.json", results)
        all_results.append(results)
    return all_results
