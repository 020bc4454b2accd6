"""Experiment 4 of the seed paper: active inference against inverse kinematics on a prism.

The right arm and the torso reach the 8 vertices of a rectangular prism in turn while the head
tracks the hand; first the active inference controller, then — swapped in at runtime through
the supervisor, from the same start pose — the IK baseline, each of whose moves is timed to
last as long as active inference took for that vertex (as the paper matched durations). The
simulated body differs from the controllers' nominal model (``--discrepancy``, default
``real-robot``), so open-loop IK inherits the model error that active inference corrects
through vision. A vertex is reached when the stereo-seen hand is within 0.5 cm of it.
``--controllers`` runs any list of controllers in turn, each swapped in at runtime:
``active-inference``, ``ik`` (its moves timed as active inference's when that ran first) and
controller classes of one's own, ``MODULE:CLASS`` (``aicub control``), each given the
vertices as Targets.

Results (``results.json``): ``controllers`` (the list, in order), per controller (keyed by
its name in the list) ``mean_error_cm``, ``min_error_cm``, ``reached``
and ``vertices`` (``target``, ``error_cm`` seen RMS over the settled last second,
``true_error_cm`` from the simulator's truth, ``reached``, ``time_s``), and ``seed``,
``discrepancy`` at the top. A swap that fails ends the run: the controllers before it keep
their results, ``failed`` says why, and the command exits with status 1.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from components.analysis.plots import plot_run
from components.analysis.series import Run, load_run
from components.control.node import SpecError, default_name, load_controller, spec_problem
from deploy.harness import ComponentSpec, StackError
from experiments import metrics
from experiments.clocking import clock_line, clock_results
from experiments.common import (
    Options,
    Progress,
    deployment_per_seed,
    fmt,
    fmt_mean_sd,
    overrides,
    recorder_component,
    sim_component,
    table,
    write_results,
)
from experiments.driving import finish
from experiments.stack import RunningStack
from experiments.watch import seen_error
from protocols.rpc import RpcError

NAME = "prism"
CONTROLLERS = ("active-inference", "ik")
REACHED_M = 0.005
#: Where the ball waits during the prism (root frame, m): left of the body, below the table.
PARKED_OBJECT = (-0.25, -0.30, -0.15)
#: The paper's vertex list, true vertices (the authors' shipped list had a typo).
DEFAULT_PRISM = (-0.325, -0.400, 0.0, 0.10, 0.05, 0.20)


def vertices(prism: tuple[float, ...] = DEFAULT_PRISM) -> list[list[float]]:
    """The 8 vertices of the box x ∈ {x0, x1}, y ∈ {y0, y1}, z ∈ {z0, z1} (m), in the order
    the arm visits them: near face first, a closed loop on each face."""
    x0, x1, y0, y1, z0, z1 = prism
    loop = [(y0, z0), (y1, z0), (y1, z1), (y0, z1)]
    return [[x, y, z] for x in (x0, x1) for y, z in loop]


@dataclass
class PrismOptions(Options):
    targets: list[list[float]] | None = None
    controllers: tuple[str, ...] = CONTROLLERS
    trial_timeout_s: float = 15.0
    settle_s: float = 1.5

    @classmethod
    def parse(cls, argv: list[str] | None) -> PrismOptions:
        parser = Options.parser(NAME, __doc__, discrepancy="real-robot")
        group = parser.add_mutually_exclusive_group()
        group.add_argument("--prism", help="X0,X1,Y0,Y1,Z0,Z1 (m), root frame")
        group.add_argument("--vertices", type=Path, help="file of targets, one 'x y z' a line")
        parser.add_argument(
            "--trial-timeout",
            type=float,
            default=15.0,
            help="sim seconds per vertex before giving up",
        )
        parser.add_argument(
            "--settle",
            type=float,
            default=1.5,
            help="sim seconds held at a vertex after reaching it",
        )
        parser.add_argument(
            "--controllers",
            type=controllers_argument,
            default=CONTROLLERS,
            metavar="C,C,...",
            help="the controllers in turn: active-inference, ik, MODULE:CLASS "
            "(default active-inference,ik)",
        )
        args = parser.parse_args(argv)
        base = Options.from_args(args)
        opts = cls(
            **vars(base),
            trial_timeout_s=args.trial_timeout,
            settle_s=args.settle,
            controllers=args.controllers,
        )
        if args.prism:
            try:
                box = tuple(float(x) for x in args.prism.split(","))
            except ValueError:
                raise SystemExit(f"--prism {args.prism!r}: expected 6 numbers") from None
            if len(box) != 6:
                raise SystemExit(f"--prism {args.prism!r}: expected 6 numbers, got {len(box)}")
            opts.targets = vertices(box)
        elif args.vertices:
            opts.targets = read_vertices(args.vertices)
        return opts


def controllers_argument(text: str) -> tuple[str, ...]:
    """``--controllers``: built-in names and MODULE:CLASS, each once; a class is loaded here
    first, so that one that cannot run is refused before the deployment starts."""
    names = tuple(name.strip() for name in text.split(","))
    for name in names:
        if name in CONTROLLERS:
            continue
        if spec_problem(name) is not None:
            raise argparse.ArgumentTypeError(
                f"{name!r} is neither a built-in controller ({', '.join(CONTROLLERS)}) nor "
                "MODULE:CLASS"
            )
        try:
            load_controller(name)
        except SpecError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    twice = sorted({name for name in names if names.count(name) > 1})
    if twice:
        raise argparse.ArgumentTypeError(f"listed twice: {', '.join(twice)}")
    return names


def component_name(controller: str) -> str:
    """The arm component that runs ``controller``: arm_ai, arm_ik, or the class's name."""
    return {"active-inference": "arm_ai", "ik": "arm_ik"}.get(controller) or default_name(
        controller
    )


def read_vertices(path: Path) -> list[list[float]]:
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#")[0].strip()
        if not line:
            continue
        try:
            point = [float(x) for x in line.replace(",", " ").split()]
        except ValueError:
            raise SystemExit(f"{path}:{n}: expected 3 numbers, got {line!r}") from None
        if len(point) != 3:
            raise SystemExit(f"{path}:{n}: expected 3 numbers, got {len(point)}")
        out.append(point)
    if not out:
        raise SystemExit(f"{path}: no vertices")
    return out


def arm_component(opts: PrismOptions, controller: str, first: bool) -> ComponentSpec:
    """The component of one of ``--controllers``: the first starts with the deployment, the
    others wait to be swapped in."""
    parts = ["torso", "right_arm"]
    name = component_name(controller)
    if controller not in CONTROLLERS:
        return ComponentSpec(
            name, "control", controls=parts, controller=controller, autostart=first
        )
    arm = ["--arm", "right", "--name", "{name}", *overrides(opts.arm_overrides)]
    return ComponentSpec(
        name,
        "arm",
        ["--controller", controller, *arm],
        controls=parts,
        controller=controller,
        autostart=first,
    )


def components(opts: PrismOptions, seed: int) -> list[ComponentSpec]:
    arms = [arm_component(opts, c, i == 0) for i, c in enumerate(opts.controllers)]
    return around_arms(opts, seed, opts.head_overrides, arms)


def around_arms(
    opts: Options, seed: int, head_overrides: Sequence[str], arms: list[ComponentSpec]
) -> list[ComponentSpec]:
    """The prism's deployment around its arm controllers: the robot, vision, the head
    tracking the hand, the recorder."""
    return [
        # The ball is not the attractor here (the vertices are): park it out of the arm's way.
        sim_component(opts, seed, ["--object", *map(str, PARKED_OBJECT)]),
        ComponentSpec("vision", "vision"),
        ComponentSpec(
            "head",
            "head",
            ["--name", "{name}", "--track", "hand", *overrides(head_overrides)],
            controls=["head"],
            controller="active-inference",
        ),
        *arms,
        recorder_component(),
    ]


def drive(stack: RunningStack, opts: PrismOptions, progress: Progress) -> str | None:
    """Visit every vertex with each controller; marks go into the record. A swap that fails
    ends the run there, the controllers before it measured: returns why (None: it did not)."""
    targets = opts.targets or vertices()
    watcher = stack.watcher()
    start_pose = stack.part("right_arm", "info")  # also proves the robot answers
    del start_pose
    ai_times: list[float] = []
    for k, controller in enumerate(opts.controllers):
        stack.world("reset")
        watcher.wait_sim(watcher.t + 1.0)
        if k > 0:
            try:
                answer = stack.swap("right_arm", controller)
            except (RpcError, StackError) as exc:
                failure = f"the swap of right_arm to {controller} failed: {exc}"
                progress(f"{failure}; the run ends here")
                finish(stack, watcher, NAME)
                return failure
            progress(
                f"swapped right_arm to {controller} (handover {1000 * answer['handover_s']:.0f} ms)"
            )
        name = component_name(controller)
        stack.event(NAME, watcher.t, "start", condition=controller)
        for i, target in enumerate(targets):
            goal = np.asarray(target)
            duration = ai_times[i] if controller == "ik" and ai_times else None
            t0 = watcher.t
            stack.event(
                NAME, t0, "trial_start", trial=i, condition=controller, space="3d", target=target
            )

            def send(t: float, goal=goal, duration=duration, name=name) -> None:
                stack.target(name, t, "3d", goal, duration=duration)

            send(t0)
            if controller == "ik":
                watcher.wait_until(lambda _s: False, duration or opts.trial_timeout_s, 0.1, send)
                reached = seen_error(watcher.snapshot(), goal)
            else:
                watcher.wait_until(
                    lambda s, g=goal: (e := seen_error(s, g)) is not None and e <= REACHED_M,
                    opts.trial_timeout_s,
                    0.02,
                    send,
                )
                if controller == "active-inference":
                    ai_times.append(watcher.t - t0)
                reached = seen_error(watcher.snapshot(), goal)
            watcher.wait_until(lambda _s: False, opts.settle_s, 0.1, send)
            stack.event(
                NAME,
                watcher.t,
                "trial_end",
                trial=i,
                condition=controller,
                space="3d",
                target=target,
            )
            progress(
                f"{controller}: vertex {i + 1}/{len(targets)} {target} "
                f"seen error {fmt(None if reached is None else 100 * reached)} cm "
                f"after {watcher.t - t0:.1f} s"
            )
        finish(stack, watcher, NAME, condition=controller)
    return None


def summarize(
    record: Path | list[Path], seed: int | None = None, discrepancy: str | None = None
) -> dict[str, Any]:
    """The results of a prism run from its record alone."""
    run = load_run(record)
    trials = [t for t in metrics.trials(run) if t.experiment == NAME]
    controllers = list(dict.fromkeys(t.condition for t in trials))  # in the order they ran
    out: dict[str, Any] = {
        "experiment": NAME,
        "seed": seed,
        "discrepancy": discrepancy,
        "controllers": controllers,
    }
    for controller in controllers:
        rows = []
        for trial in trials:
            if trial.condition != controller:
                continue
            m = metrics.reach_metrics(metrics.error_trace(run, trial), trial, REACHED_M)
            rows.append(
                {
                    "target": trial.target.tolist(),
                    "error_cm": None if m["error"] is None else 100 * m["error"],
                    "true_error_cm": None if m["true_error"] is None else 100 * m["true_error"],
                    "reached": m["reached"],
                    "time_s": m["time_s"],
                    "duration_s": m["duration_s"],
                    "path_length_m": m["path_length"],
                }
            )
        errors = [r["error_cm"] for r in rows if r["error_cm"] is not None]
        true_errors = [r["true_error_cm"] for r in rows if r["true_error_cm"] is not None]
        out[controller] = {
            "mean_error_cm": float(np.mean(errors)) if errors else None,
            "min_error_cm": float(np.min(errors)) if errors else None,
            "mean_true_error_cm": float(np.mean(true_errors)) if true_errors else None,
            "reached": sum(r["reached"] for r in rows),
            "vertices": rows,
        }
    return out


def add_clock_results(results: dict[str, Any], stack: RunningStack, run: Run) -> None:
    """The run's clock, real-time factor, digest, and ticks per sim second of each controller
    over its part of the run (the head's over the whole run)."""
    spans = {}
    for controller in results["controllers"]:
        trials = [t for t in metrics.trials(run) if t.condition == controller]
        if trials:
            spans[controller] = (component_name(controller), trials[0].t_start, trials[-1].t_end)
    if spans:
        starts, ends = [s for _, s, _ in spans.values()], [e for _, _, e in spans.values()]
        spans["head"] = ("head", min(starts), max(ends))
    assert stack.pace is not None
    fields = clock_results(stack.record, stack.pace, spans)
    for entry in spans:
        results.setdefault(entry, {}).update(fields.pop(entry))
    results.update(fields)


def report(results: dict[str, Any]) -> str:
    rows = []
    for controller in results["controllers"]:
        r = results[controller]
        times = [v["time_s"] for v in r["vertices"] if v["time_s"] is not None]
        rows.append(
            [
                controller,
                fmt(r["mean_error_cm"]),
                fmt(r["min_error_cm"]),
                fmt(r["mean_true_error_cm"]),
                f"{r['reached']}/{len(r['vertices'])}",
                fmt(float(np.mean(times)) if times else None, 1),
            ]
        )
    head = [
        "controller",
        "mean error cm",
        "min error cm",
        "mean true error cm",
        "reached",
        "mean time s",
    ]
    paper = "paper (real iCub): active inference mean 0.67 cm, min 0.42; IK mean 1.69, min 1.1"
    return table(head, rows) + "\n" + paper + clock_line(results)


def _over_seeds(values: list[float | None], digits: int = 2) -> str:
    return fmt_mean_sd(*metrics.mean_sd(values), digits)


def report_seeds(runs: list[dict[str, Any]]) -> str:
    """Mean ± sd over the runs (seeds) of each controller's figures."""
    rows = []
    controllers = dict.fromkeys(c for r in runs for c in r["controllers"])
    for controller in controllers:
        per_seed = [r[controller] for r in runs if r.get(controller)]
        if not per_seed:
            continue
        times = [
            float(np.mean([v["time_s"] for v in r["vertices"] if v["time_s"] is not None]))
            for r in per_seed
            if any(v["time_s"] is not None for v in r["vertices"])
        ]
        rows.append(
            [
                controller,
                _over_seeds([r["mean_error_cm"] for r in per_seed]),
                _over_seeds([r["min_error_cm"] for r in per_seed]),
                _over_seeds([r["mean_true_error_cm"] for r in per_seed]),
                f"{sum(r['reached'] for r in per_seed)}/"
                f"{sum(len(r['vertices']) for r in per_seed)}",
                _over_seeds(times, 1),
            ]
        )
    seeds = ", ".join(str(r["seed"]) for r in runs)
    head = ["controller", "mean error cm", "min error cm", "mean true error cm", "reached"]
    return f"over seeds {seeds} (mean ± sd)\n" + table([*head, "mean time s"], rows)


def run(opts: PrismOptions) -> list[dict[str, Any]]:
    """Run the experiment ``opts.repeat`` times; returns each run's results."""
    all_results = []
    failures: dict[int, str] = {}

    def drive_seed(stack: RunningStack, seed: int, progress: Progress) -> None:
        if (failure := drive(stack, opts, progress)) is not None:
            failures[seed] = failure

    runs = deployment_per_seed(NAME, opts, lambda seed: components(opts, seed), drive_seed)
    for seed, stack, progress in runs:
        results = summarize(stack.record, seed, opts.discrepancy)
        if seed in failures:
            results["failed"] = failures[seed]
        loaded = load_run(stack.record)
        add_clock_results(results, stack, loaded)
        results["record"] = str(stack.record)
        written = plot_run(loaded, stack.run_dir / "figures")
        results["figures"] = [str(f.path) for f in written]
        write_results(stack.run_dir / "results.json", results)
        all_results.append(results)
        progress(f"results in {stack.run_dir / 'results.json'}")
        if seed in failures:  # the results of the controllers before the swap are written
            raise StackError(f"{failures[seed]} (results so far in {stack.run_dir})")
    return all_results
