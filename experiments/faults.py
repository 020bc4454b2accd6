"""Reaching through sensor faults: the prism's vertices with one fault injected mid-reach.

Each controller (``--controllers``, swapped in at runtime as in the prism experiment) reaches
the prism's vertices in turn, one trial per vertex, while the head tracks the hand. In each
fault trial the robot server injects one sensor fault (:mod:`robot_sim.faults`) ``--onset``
sim seconds after the target is given, for ``--fault-duration`` s: ``encoder_stuck``,
``encoder_bias`` (``--bias-deg``), ``encoder_noise`` (``--sigma-deg``) on ``--fault-joint``,
``eye_black`` and ``eye_frozen`` on ``--fault-eye``, ``marker_hidden``; ``--clean-trials``
trials have none (the false-alarm count). A trial lasts ``--trial-s`` sim seconds, whatever
happens. The controllers: ``active-inference`` (the fixed precisions), ``active-inference-
learned`` (the same arm with ``learn_precisions = true``) and ``ik``. ``--seeds`` runs one
deployment per seed.

Metrics come from the records alone (:func:`summarize`): which fault a trial had is the
``SensorFault`` onset in its stretch of the record, not what the driver meant to inject.
Per controller and kind: ``trials``; ``reached``, the trials whose final seen error (the
stereo-seen hand's distance to the vertex, RMS over the trial's last second) is within
0.5 cm; ``mean_error_cm``, the mean final seen error; ``precision_drop``, the failed
channel's precision 1/Σ in the controller's Belief at onset over the one 1 s after (Σ_p of
the faulted joint for encoder faults, Σ_v for the others; the mean over trials; null without
learned precisions in the Belief, as for IK); ``detect_s``, the sim seconds from onset to the
first Belief whose ``faults`` names the failed channel (``encoder:<joint>``, ``eye:<eye>`` or
``vision``; the mean over the trials it was flagged in; null if never); ``recover_s``, the sim
seconds from the fault's end to the moment from which the seen error stays within 0.5 cm to
the trial's end (the mean over the trials that got there; null if none did). Per controller:
``clean_trials`` and ``false_alarms``, the clean trials in which it flagged any channel (null
if its Beliefs carry no flags).
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from components.active_inference import params
from components.analysis.series import Run
from components.records.reader import Recording
from deploy.harness import ComponentSpec
from experiments import figures, metrics
from experiments.common import (
    Options,
    Progress,
    deployment_per_seed,
    fmt,
    overrides,
    table,
    write_results,
)
from experiments.driving import finish, hold
from experiments.prism import around_arms, vertices
from experiments.records import load_runs, run_files
from experiments.stack import RunningStack
from protocols import keys
from protocols.codec import ProtocolError
from protocols.messages import ENCODER_FAULTS, FAULT_KINDS, Belief, SensorFault
from protocols.services import InjectFault

NAME = "faults"
CONTROLLERS = ("active-inference", "active-inference-learned", "ik")
#: The arm component of each controller, and the parameter overrides that make it.
ARM_COMPONENTS = {
    "active-inference": ("arm_ai", "active-inference", ()),
    "active-inference-learned": ("arm_ai_learned", "active-inference", ("learn_precisions=true",)),
    "ik": ("arm_ik", "ik", ()),
}
REACHED_M = 0.005
#: Sim seconds after onset at which the failed channel's precision is read again.
PRECISION_AFTER_S = 1.0
SINCE = "sim time since the onset (s)"


@dataclass
class FaultsOptions(Options):
    controllers: tuple[str, ...] = CONTROLLERS
    kinds: tuple[str, ...] = FAULT_KINDS
    clean_trials: int = 2
    seeds_list: list[int] | None = None
    vertices: int = 8
    trial_s: float = 10.0
    onset_s: float = 1.5
    fault_s: float = 2.0
    fault_joint: str = "right_arm/elbow"
    fault_eye: str = "left"
    bias_deg: float = 10.0
    sigma_deg: float = 20.0
    figures: bool = True
    plan: list[str | None] = field(default_factory=list)

    def seeds(self) -> Sequence[int]:
        return self.seeds_list if self.seeds_list is not None else super().seeds()

    @classmethod
    def parse(cls, argv: list[str] | None) -> FaultsOptions:
        parser = Options.parser(NAME, __doc__, discrepancy="real-robot")
        parser.add_argument("--seeds", help="seeds, comma-separated (default: --seed, --repeat)")
        parser.add_argument(
            "--controllers",
            type=_names(CONTROLLERS, "controller"),
            default=CONTROLLERS,
            metavar="C,C,...",
            help=f"controllers in turn (default {','.join(CONTROLLERS)})",
        )
        parser.add_argument(
            "--kinds",
            type=_names(FAULT_KINDS, "fault kind"),
            default=FAULT_KINDS,
            metavar="K,K,...",
            help="the faults, one trial each (default: every kind)",
        )
        parser.add_argument("--clean-trials", type=int, default=2, help="trials without a fault")
        parser.add_argument("--vertices", type=int, default=8, help="the first N of the prism's")
        parser.add_argument("--trial-s", type=float, default=10.0, help="sim seconds per trial")
        parser.add_argument("--onset", type=float, default=1.5, help="sim s from target to fault")
        parser.add_argument("--fault-duration", type=float, default=2.0, help="sim seconds")
        parser.add_argument("--fault-joint", default="right_arm/elbow", help="encoder faults")
        parser.add_argument("--fault-eye", default="left", choices=("left", "right"))
        parser.add_argument("--bias-deg", type=float, default=10.0, help="encoder_bias (deg)")
        parser.add_argument("--sigma-deg", type=float, default=20.0, help="encoder_noise σ (deg)")
        parser.add_argument("--no-figures", action="store_true", help="skip the figures")
        args = parser.parse_args(argv)
        opts = cls(
            **vars(Options.from_args(args)),
            controllers=args.controllers,
            kinds=args.kinds,
            clean_trials=args.clean_trials,
            vertices=args.vertices,
            trial_s=args.trial_s,
            onset_s=args.onset,
            fault_s=args.fault_duration,
            fault_joint=args.fault_joint,
            fault_eye=args.fault_eye,
            bias_deg=args.bias_deg,
            sigma_deg=args.sigma_deg,
            figures=not args.no_figures,
        )
        if args.seeds:
            try:
                opts.seeds_list = [int(s) for s in args.seeds.split(",") if s.strip()]
            except ValueError:
                parser.error(f"--seeds {args.seeds!r}: expected comma-separated integers")
        for flag, value in (("--clean-trials", opts.clean_trials), ("--vertices", opts.vertices)):
            if value < (0 if flag == "--clean-trials" else 1):
                parser.error(f"{flag} {value}: too few")
        if not 0 < opts.onset_s < opts.onset_s + opts.fault_s < opts.trial_s:
            parser.error("expected 0 < --onset < --onset + --fault-duration < --trial-s")
        for value, flag in ((opts.bias_deg, "--bias-deg"), (opts.sigma_deg, "--sigma-deg")):
            if not math.isfinite(value):
                parser.error(f"{flag} {value}: not a finite angle")
        opts.plan = trial_plan(opts.kinds, opts.clean_trials)
        try:  # the robot's own check, before anything starts
            for kind in opts.kinds:
                InjectFault.from_dict(fault_request(opts, kind), "fault")
        except ProtocolError as exc:
            parser.error(str(exc))
        for controller in opts.controllers:  # an arm that would not start, refused now
            extra = ARM_COMPONENTS[controller][2]
            try:
                params.load("arm", overrides=[*opts.arm_overrides, *extra])
            except params.ParamsError as exc:
                parser.error(f"{controller}: {exc}")
        return opts


def _names(known: Sequence[str], what: str):
    def parse(text: str) -> tuple[str, ...]:
        names = tuple(n.strip() for n in text.split(",") if n.strip())
        unknown = [n for n in names if n not in known]
        if unknown or not names or len(set(names)) != len(names):
            raise argparse.ArgumentTypeError(
                f"{text!r}: expected {what}s among {', '.join(known)}, each once"
            )
        return names

    return parse


def trial_plan(kinds: Sequence[str], clean: int) -> list[str | None]:
    """The trials' faults in order (None: clean): a clean trial first, then the kinds, the
    other clean trials spread among them."""
    plan: list[str | None] = list(kinds)
    for k in range(clean):
        plan.insert(round(k * (len(plan) + 1) / clean), None)
    return plan


def fault_request(opts: FaultsOptions, kind: str) -> dict[str, Any]:
    """The world's ``inject_fault`` request of ``kind`` (SI units)."""
    request: dict[str, Any] = {"kind": kind, "duration": opts.fault_s}
    if kind in ENCODER_FAULTS:
        request["joints"] = [opts.fault_joint]
    elif kind.startswith("eye_"):
        request["eyes"] = [opts.fault_eye]
    if kind == "encoder_bias":
        request["bias"] = math.radians(opts.bias_deg)
    if kind == "encoder_noise":
        request["sigma"] = math.radians(opts.sigma_deg)
    return request


def component_name(controller: str) -> str:
    return ARM_COMPONENTS[controller][0]


def components(opts: FaultsOptions, seed: int) -> list[ComponentSpec]:
    arms = []
    for i, controller in enumerate(opts.controllers):
        name, kind, extra = ARM_COMPONENTS[controller]
        flags = overrides([*opts.arm_overrides, *extra])
        arms.append(
            ComponentSpec(
                name,
                "arm",
                ["--controller", kind, "--arm", "right", "--name", "{name}", *flags],
                controls=["torso", "right_arm"],
                controller=kind,
                autostart=i == 0,
            )
        )
    return around_arms(opts, seed, opts.head_overrides, arms)


def drive(stack: RunningStack, opts: FaultsOptions, seed: int, progress: Progress) -> None:
    """Every controller through the plan's trials; marks and faults go into the record."""
    targets = vertices()[: opts.vertices]
    watcher = stack.watcher()
    settings = {"seed": seed, "discrepancy": opts.discrepancy, "fault_s": opts.fault_s}
    for k, controller in enumerate(opts.controllers):
        stack.world("reset")
        watcher.wait_sim(watcher.t + 1.0)
        name = component_name(controller)
        if k > 0:  # by component: both active inference arms are of the same kind
            stack.swap("right_arm", name)
            progress(f"swapped right_arm to {controller}")
        stack.event(NAME, watcher.t, "start", condition=controller, detail=json.dumps(settings))
        for i, kind in enumerate(opts.plan):
            goal = targets[i % len(targets)]
            t0 = watcher.t
            stack.event(
                NAME,
                t0,
                "trial_start",
                trial=i,
                condition=controller,
                space="3d",
                target=goal,
                detail=json.dumps({"fault": kind}),
            )

            def send(t: float, goal=goal, name=name) -> None:
                stack.target(name, t, "3d", goal)

            hold(watcher, send, opts.onset_s)
            if kind is not None:
                stack.world("inject_fault", **fault_request(opts, kind))
            hold(watcher, send, opts.trial_s - (watcher.t - t0))
            stack.event(
                NAME, watcher.t, "trial_end", trial=i, condition=controller, space="3d", target=goal
            )
            progress(f"{controller}: trial {i + 1}/{len(opts.plan)} {kind or 'clean'} at {goal}")
        finish(stack, watcher, NAME, condition=controller)


# --- from the record -------------------------------------------------------------------------


@dataclass(frozen=True)
class FaultTrial:
    """One trial as the record has it: its marks, the fault onset in it (None: clean), the
    final seen error (m) and the controller's Beliefs over it."""

    trial: metrics.Trial
    onset: SensorFault | None
    error: float | None
    beliefs: list[Belief]
    #: Sim s from the fault's end until the seen error stays within reach (None: never).
    recover_s: float | None = None


def settled_after(t: np.ndarray, error: np.ndarray, since: float, threshold: float) -> float | None:
    """Sim seconds from ``since`` to the first sample at or after it from which every sample
    of ``error`` (at times ``t``, NaN while unseen) is within ``threshold``; None if the last
    one is not (or there is no sample after ``since``)."""
    after = t >= since
    if not after.any():
        return None
    outside = np.flatnonzero(after & ~(error <= threshold))
    if len(outside) and outside[-1] == len(t) - 1:
        return None
    first = outside[-1] + 1 if len(outside) else int(np.argmax(after))
    return max(0.0, float(t[first] - since))


def channel_of(fault: SensorFault) -> str:
    """The controller's channel a fault fails: ``encoder:<joint id>``, ``eye:<eye>`` or
    ``vision`` (the hidden marker)."""
    if fault.kind in ENCODER_FAULTS:
        return f"encoder:{(fault.joints or ['?'])[0]}"
    if fault.kind.startswith("eye_"):
        return f"eye:{(fault.eyes or ['?'])[0]}"
    return "vision"


def _flags(channel: str) -> set[str]:
    """The names a controller may flag ``channel`` by: the joint id or its bare name; an eye
    or vision as a whole."""
    kind, _, what = channel.partition(":")
    if kind == "encoder":
        return {channel, f"encoder:{what.rsplit('/', 1)[-1]}"}
    return {channel, "vision"} if kind == "eye" else {"vision", "eye:left", "eye:right"}


def precision(belief: Belief, fault: SensorFault) -> float | None:
    """1/Σ of the failed channel in ``belief`` (None without learned precisions)."""
    if fault.kind in ENCODER_FAULTS:
        sigmas = getattr(belief, "sigma_proprio", None)
        joint = (fault.joints or [""])[0]
        if sigmas is None or joint not in belief.joints:
            return None
        sigma = sigmas[belief.joints.index(joint)]
    else:
        sigmas = getattr(belief, "sigma_visual", None)
        if not sigmas:
            return None
        eye = (fault.eyes or ["left"])[0]
        sigma = sigmas[("left", "right").index(eye)] if len(sigmas) == 2 else sigmas[0]
    return 1.0 / sigma if sigma > 0 else None


def _at(beliefs: list[Belief], t: float) -> Belief | None:
    """The last Belief at or before ``t``."""
    before = [b for b in beliefs if b.t <= t + 1e-9]
    return before[-1] if before else None


def precision_drop(trial: FaultTrial) -> float | None:
    onset = trial.onset
    if onset is None:
        return None
    at_onset, after = _at(trial.beliefs, onset.t), _at(trial.beliefs, onset.t + PRECISION_AFTER_S)
    if at_onset is None or after is None:
        return None
    before, later = precision(at_onset, onset), precision(after, onset)
    return None if before is None or not later else before / later


def detect_s(trial: FaultTrial) -> float | None:
    """Sim seconds from onset to the first Belief flagging the failed channel."""
    if trial.onset is None:
        return None
    names = _flags(channel_of(trial.onset))
    for belief in trial.beliefs:
        flagged = getattr(belief, "faults", None)
        if belief.t >= trial.onset.t - 1e-9 and flagged and names & set(flagged):
            return belief.t - trial.onset.t
    return None


def flags_anything(trial: FaultTrial) -> bool | None:
    """Whether the controller flagged any channel in the trial (None: it flags nothing ever)."""
    flagged = [getattr(b, "faults", None) for b in trial.beliefs]
    if all(f is None for f in flagged):
        return None
    return any(flagged)


@dataclass(frozen=True)
class LoadedRun:
    """One run's record as the metrics and figures read it."""

    run: Run
    trials: dict[str, list[FaultTrial]]  #: by controller, in record order


def load(files: Sequence[Path]) -> LoadedRun:
    """One run (one folder's files): its trials by controller, each with its fault onset,
    final seen error and the controller's Beliefs."""
    (run,) = load_runs(files)
    onsets, beliefs = [], defaultdict(list)
    for path in files:
        for m in Recording(path).messages([keys.world_faults("*"), "controllers/*/belief"]):
            if isinstance(m.message, SensorFault) and m.message.phase == "onset":
                onsets.append(m.message)
            elif isinstance(m.message, Belief):
                beliefs[m.message.controller].append(m.message)
    out: dict[str, list[FaultTrial]] = defaultdict(list)
    for trial in metrics.trials(run):
        if trial.experiment != NAME:
            continue
        inside = [f for f in onsets if trial.t_start <= f.t <= trial.t_end]
        trace = metrics.error_trace(run, trial)
        m = metrics.reach_metrics(trace, trial, REACHED_M)
        onset = inside[0] if inside else None
        recover = None
        if onset is not None and onset.duration is not None:
            recover = settled_after(trace.t, trace.seen, onset.t + onset.duration, REACHED_M)
        mine = [
            b
            for b in beliefs.get(component_name(trial.condition), [])
            if trial.t_start <= b.t <= trial.t_end
        ]
        out[trial.condition].append(FaultTrial(trial, onset, m["error"], mine, recover))
    return LoadedRun(run, dict(out))


def _mean(values: list[float | None]) -> float | None:
    have = [v for v in values if v is not None]
    return float(np.mean(have)) if have else None


def summarize(record: Path | list[Path]) -> dict[str, Any]:
    """``results.json`` (the module docstring) from the records alone, over every run."""
    return results_of([load(files) for files in run_files(record)])


def results_of(runs: Sequence[LoadedRun]) -> dict[str, Any]:
    by_controller: dict[str, list[FaultTrial]] = defaultdict(list)
    for loaded in runs:
        for controller, trials in loaded.trials.items():
            by_controller[controller] += trials
    out: dict[str, Any] = {}
    for controller, trials in by_controller.items():
        clean = [t for t in trials if t.onset is None]
        alarms = [flags_anything(t) for t in clean]
        faults: dict[str, Any] = {}
        for kind in FAULT_KINDS:
            mine = [t for t in trials if t.onset is not None and t.onset.kind == kind]
            if not mine:
                continue
            faults[kind] = {
                "trials": len(mine),
                "reached": sum(t.error is not None and t.error <= REACHED_M for t in mine),
                "mean_error_cm": _cm(_mean([t.error for t in mine])),
                "precision_drop": _mean([precision_drop(t) for t in mine]),
                "detect_s": _mean([detect_s(t) for t in mine]),
                "recover_s": _mean([t.recover_s for t in mine]),
            }
        out[controller] = {
            "clean_trials": len(clean),
            "false_alarms": None
            if all(a is None for a in alarms)
            else sum(bool(a) for a in alarms),
            "faults": faults,
        }
    return out


def _cm(metres: float | None) -> float | None:
    return None if metres is None else 100.0 * metres


def report(results: dict[str, Any]) -> str:
    head = [
        "controller",
        "fault",
        "reached",
        "mean error cm",
        "precision drop ×",
        "detect s",
        "recover s",
    ]
    rows = []
    for controller in (c for c in CONTROLLERS if c in results):
        r = results[controller]
        for kind, f in r["faults"].items():
            rows.append(
                [
                    controller,
                    kind,
                    f"{f['reached']}/{f['trials']}",
                    fmt(f["mean_error_cm"]),
                    fmt(f["precision_drop"], 1),
                    fmt(f["detect_s"], 2),
                    fmt(f["recover_s"], 2),
                ]
            )
        alarms = "—" if r["false_alarms"] is None else str(r["false_alarms"])
        clean = f"false alarms {alarms}/{r['clean_trials']}"
        rows.append([controller, "clean", clean] + [""] * (len(head) - 3))
    return table(head, rows)


def plot(runs: Sequence[LoadedRun], out_dir: Path) -> list[Path]:
    """Per kind: the seen error (cm) over each fault trial against sim time since its onset,
    by controller; below it the failed channel's precision 1/Σ, for the controllers whose
    Beliefs carry learned precisions."""
    out_dir.mkdir(parents=True, exist_ok=True)
    errors: dict[str, list[figures.Line]] = defaultdict(list)
    precisions: dict[str, list[figures.Line]] = defaultdict(list)
    for loaded in runs:
        for controller, trials in loaded.trials.items():
            colour = f"C{CONTROLLERS.index(controller)}"
            for ft in trials:
                if ft.onset is None:
                    continue
                kind, onset = ft.onset.kind, ft.onset
                trace = metrics.error_trace(loaded.run, ft.trial)
                label = _first_label(errors[kind], controller)
                errors[kind].append(
                    figures.Line(label, trace.t - onset.t, 100.0 * trace.seen, colour=colour)
                )
                seen = [(b.t - onset.t, precision(b, onset)) for b in ft.beliefs]
                seen = [(t, p) for t, p in seen if p is not None]
                if seen:
                    t, p = np.array(seen).T
                    label = _first_label(precisions[kind], controller)
                    precisions[kind].append(figures.Line(label, t, p, colour=colour))
    written = []
    for kind, lines in errors.items():
        rows = [[figures.Panel(f"{kind}: seen error", "seen error (cm)", lines, (0.0,), SINCE)]]
        if precisions[kind]:
            title = f"{kind}: the failed channel's precision"
            rows.append([figures.Panel(title, "1/Σ", precisions[kind], (0.0,), SINCE)])
        written.append(figures.panels(out_dir / f"faults_{kind}.png", f"fault {kind}", rows))
    return written


def _first_label(lines: list[figures.Line], controller: str) -> str | None:
    """The controller's name for its first line in a panel, None for the others."""
    return None if any(line.label == controller for line in lines) else controller


def run(opts: FaultsOptions) -> list[dict[str, Any]]:
    """One deployment per seed; ``<out>/results.json`` over them all (and per seed in each
    run folder)."""
    records, runs = [], []
    for _seed, stack, progress in deployment_per_seed(
        NAME,
        opts,
        lambda seed: components(opts, seed),
        lambda stack, seed, progress: drive(stack, opts, seed, progress),
    ):
        runs.append(load(run_files(stack.record)[0]))
        write_results(stack.run_dir / "results.json", results_of(runs[-1:]))
        records.append(stack.record)
        progress(f"record {stack.record}")
    results = results_of(runs)
    results["run"] = {
        "seeds": list(opts.seeds()),
        "records": [str(r) for r in records],
        "trials_per_controller_and_seed": len(opts.plan),
        "figures": [str(p) for p in plot(runs, opts.out / "figures")] if opts.figures else [],
    }
    write_results(opts.out / "results.json", results)
    return [{**results, "seed": ",".join(map(str, opts.seeds())), "record": str(opts.out)}]
