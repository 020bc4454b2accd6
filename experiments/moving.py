"""Experiment 5 of the seed paper: reaching a moving object, with head tracking and touch.

The object follows a scripted path (the world rpc ``set_object`` with waypoints): it starts
near the robot, is carried away and upward, then handed back lower and at an intermediate
distance, where it stays. The head controller keeps it at the left image's centre; the arm
controllers take it as their attractor ρ (``--attractor object``). The arms start outside the
field of view, so until a hand appears its controller has only the encoders and the forward
model. Palm contact (``<robot>/skin/<arm>_hand``) stops the arm's action, as touch did in the
paper. Two deployments (``--spaces``):

- ``3d``: stereo vision, the right arm and the torso (the seed's 4-joint belief);
- ``2d``: the left eye alone (pixels), the torso locked, both arms (each its own controller,
  each seeing its own marker: ``vision/hand``, ``vision/hand_left``), the left hand starting
  as far out of view to the left as the right hand to the right, and the object handed back
  in front of the chest, where both hands reach it without the torso (``WAYPOINTS_2D``).

From the record, over the run's trial:

- *head tracking error*: the object's left-eye pixel from the principal point (px): mean,
  RMS, 95th percentile, max, and the fraction of images in which the object was seen;
- *hand-to-object error* per arm: 3-D the stereo-seen hand against the stereo-seen object (cm;
  also the simulator's true distance), 2-D their left-eye pixels (px); its minimum and its RMS
  over the last ``FINAL_WINDOW_S`` seconds, and the whole series in the figure;
- *hand enters the view*: the first image in which the left eye sees the hand, in seconds
  since its controller started (its first Belief: the supervisor starts the controllers one
  after the other after the reset, and an arm is still until its own starts), in 3-D also
  the first stereo sighting; and whether the hand was in view at that start;
- *touch*: the first palm contact (s after the object started moving), the hand-to-object
  error then, the time in contact, and the arm's action while in contact: the fraction of its
  updates with a = 0 and the largest |a| (deg/s; the paper: the motion stops). The hand and
  the marker both touch: the hand can touch the object while the marker is a few cm from it,
  and the arm then stays there while the contact lasts.

The trial runs from the reset; the object starts moving once every controller is up.

The paper: head tracking keeps the object in view; the arm reaches on encoders and the forward
model until the hand is seen, then with vision; touch stops the motion.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from components.analysis.errors import centring_error
from components.analysis.series import Run, load_run
from deploy.harness import ComponentSpec
from experiments import metrics
from experiments.common import (
    Options,
    Progress,
    fmt,
    overrides,
    recorder_component,
    sim_component,
    table,
    write_results,
)
from experiments.driving import finish, fresh_start, hold
from experiments.figures import Line, Panel, panels
from experiments.records import marks, new_experiment_dir, run_files, run_settings, touches
from experiments.stack import RunningStack
from kinematics.camera import ICUB_SIM_CAMERA
from protocols import keys
from robot_sim.poses import radians

NAME = "moving"
SPACES = ("3d", "2d")
#: The object's path (root frame, m; s after it starts moving): near the robot, away and up,
#: handed back lower at an intermediate distance, then still.
WAYPOINTS = (
    (-0.30, 0.04, 0.10),
    (-0.30, 0.04, 0.10),
    (-0.42, 0.12, 0.22),
    (-0.34, 0.10, 0.02),
)
#: 2-D, both arms with the torso locked: the same path handed back in front of the chest
#: instead, where both hands reach it. The 3-D place, 10 cm right of the midline, is out of the
#: left hand's reach without the torso: its marker comes no closer than 12 cm (9 cm at the
#: joints' hardware limits) on the nominal body.
WAYPOINTS_2D = (*WAYPOINTS[:3], (-0.28, -0.05, 0.06))
TIMES = (0.0, 2.0, 12.0, 20.0)
#: The start pose (deg; other joints at the seed's start pose, the left arm at zero): the right
#: hand out to the right of both eyes' views, the head looking at the object's first place.
START_POSE_DEG = {
    "right_arm/shoulder_roll": 50.0,
    "right_arm/shoulder_yaw": -25.0,
    "right_arm/elbow": 55.0,
    "head/neck_pitch": -30.0,
    "head/neck_yaw": -23.1,
    "head/eyes_tilt": -17.8,
}
#: 2-D: the left hand as far out to the left of the left eye's view (62 px) as the right hand
#: is to its right, inside the belief's limits. At zero it hung 430 px below the view with the
#: shoulder roll and elbow under their belief limits, so its belief started off its encoders.
LEFT_START_POSE_DEG = {
    "left_arm/shoulder_pitch": -45.0,
    "left_arm/shoulder_roll": 17.0,
    "left_arm/shoulder_yaw": 16.0,
    "left_arm/elbow": 54.0,
    "left_arm/wrist_prosup": 45.0,
}
#: 2-D: the torso is locked, so it is not in the belief; shoulder_pitch takes its place, as
#: without it (fixed at the start pose) neither arm can bring its hand onto the object's pixel
#: along the path (the left hand not even at the path's start).
BELIEF_JOINTS_2D = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow")
HANDS = {"right": keys.VISION_HAND, "left": keys.VISION_HAND_LEFT}
HEAD = "head"
FINAL_WINDOW_S = 2.0
#: Contact is given this long (sim s) to reach the controller before its action must be zero.
TOUCH_LATENCY_S = 0.06
#: An action below this (deg/s, every joint) counts as stopped.
STOPPED_DEG_S = 0.01


def arm_name(arm: str) -> str:
    return f"arm_{arm}"


def arms_of(space: str) -> tuple[str, ...]:
    return ("right",) if space == "3d" else ("right", "left")


def waypoints(space: str) -> tuple[tuple[float, float, float], ...]:
    return WAYPOINTS if space == "3d" else WAYPOINTS_2D


def start_pose_deg(space: str) -> dict[str, float]:
    return START_POSE_DEG if space == "3d" else {**START_POSE_DEG, **LEFT_START_POSE_DEG}


@dataclass
class MovingOptions(Options):
    spaces: list[str] = field(default_factory=lambda: list(SPACES))
    duration_s: float = 35.0

    @classmethod
    def parse(cls, argv: list[str] | None) -> MovingOptions:
        parser = Options.parser(NAME, __doc__, discrepancy="none")
        parser.add_argument(
            "--spaces", default="3d,2d", help="3d (right arm + torso), 2d (both arms), or both"
        )
        parser.add_argument(
            "--duration",
            type=float,
            default=35.0,
            help=f"sim seconds from the start of the object's motion (its path takes "
            f"{TIMES[-1]:g} s, then it stays)",
        )
        args = parser.parse_args(argv)
        opts = cls(**vars(Options.from_args(args)))
        opts.spaces = [s.strip() for s in args.spaces.split(",") if s.strip()]
        if not opts.spaces or any(s not in SPACES for s in opts.spaces):
            raise SystemExit(f"--spaces: expected some of {', '.join(SPACES)}")
        if not args.duration > 0:
            raise SystemExit("--duration: must be positive")
        opts.duration_s = args.duration
        return opts


def components(opts: MovingOptions, seed: int, space: str) -> list[ComponentSpec]:
    sim = sim_component(opts, seed, ["--object", *(f"{x:g}" for x in waypoints(space)[0])])
    vision = ComponentSpec("vision", "vision", [] if space == "3d" else ["--monocular"])
    head = ComponentSpec(
        HEAD,
        "head",
        ["--name", "{name}", "--track", "object", *overrides(opts.head_overrides)],
        controls=["head"],
        controller="active-inference",
    )
    flags = list(opts.arm_overrides)
    if space == "2d":
        joints = ", ".join(f'"{j}"' for j in BELIEF_JOINTS_2D)
        # its belief limits (the DH table's range): the defaults give none for shoulder_pitch
        flags[:0] = [f"joints=[{joints}]", "limits_deg.shoulder_pitch=[-95.0, 5.0]"]
    arms = []
    for arm in arms_of(space):
        args = ["--controller", "active-inference", "--arm", arm, "--name", "{name}"]
        args += ["--space", space, "--attractor", "object", *overrides(flags)]
        parts = [f"{arm}_arm"] + (["torso"] if space == "3d" else [])
        arms.append(
            ComponentSpec(arm_name(arm), "arm", args, controls=parts, controller="active-inference")
        )
    return [sim, vision, head, *arms, recorder_component()]


def drive(
    stack: RunningStack, opts: MovingOptions, space: str, seed: int, progress: Progress
) -> None:
    """One trial: start out of view, set the object moving, watch for ``duration_s``."""
    watcher = stack.watcher()
    watcher.wait_sim(0.0)
    settings = {
        "seed": seed,
        "discrepancy": opts.discrepancy,
        "space": space,
        "arms": list(arms_of(space)),
        "waypoints": [list(p) for p in waypoints(space)],
        "times": list(TIMES),
        "start_pose_deg": start_pose_deg(space),
    }
    stack.event(NAME, watcher.t, "start", condition=space, detail=json.dumps(settings))
    controllers = [HEAD, *(arm_name(a) for a in reversed(arms_of(space)))]
    mark = {"trial": 0, "condition": space, "space": space}
    t0 = fresh_start(
        stack,
        watcher,
        controllers,
        radians(start_pose_deg(space)),
        on_reset=lambda t: stack.event(NAME, t, "trial_start", **mark),
    )
    path = [list(p) for p in waypoints(space)]
    stack.world("set_object", waypoints=path, times=list(TIMES))
    stack.event(NAME, watcher.t, "event", trial=0, condition=space, detail='{"object": "moving"}')
    last = [t0]

    def report_progress(t: float) -> None:
        if t - last[0] >= 5.0:
            last[0] = t
            s = watcher.snapshot()
            seen = s.hand is not None and s.hand.left.visible
            progress(
                f"{space}: {t - t0:5.1f} s, right hand {'seen' if seen else 'not seen'}"
                f"{', touching' if s.touch else ''}"
            )

    hold(watcher, report_progress, opts.duration_s)
    stack.event(NAME, watcher.t, "trial_end", **mark)
    finish(stack, watcher, NAME, condition=space)


# --- results from the record -------------------------------------------------------------------


def _rms(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(values**2))) if len(values) else None


def _min(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(values.min()) if len(values) else None


def head_tracking(run: Run, t0: float, t1: float) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """(figures, t, error px) of the object's left-eye pixel against the principal point."""
    obs = run.observations.get(keys.VISION_OBJECT)
    if obs is None:
        return {"seen_fraction": 0.0}, np.empty(0), np.empty(0)
    inside = (obs.t >= t0) & (obs.t <= t1)
    camera = run.cameras.get("left", ICUB_SIM_CAMERA)
    error = centring_error(obs.left, camera)[inside]
    seen = error[np.isfinite(error)]
    figures = {
        "seen_fraction": float(len(seen) / len(error)) if len(error) else 0.0,
        "mean_px": float(seen.mean()) if len(seen) else None,
        "rms_px": _rms(error),
        "p95_px": float(np.percentile(seen, 95)) if len(seen) else None,
        "max_px": float(seen.max()) if len(seen) else None,
    }
    return figures, obs.t[inside], error


def hand_to_object(
    run: Run, arm: str, space: str, t0: float, t1: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, seen error, t_true, true error): seen hand against seen object in the same images
    (cm in 3-D, px in 2-D); the simulator's true distance (cm; hand marker to object centre)."""
    hand, obj = run.observations.get(HANDS[arm]), run.observations.get(keys.VISION_OBJECT)
    t, seen = np.empty(0), np.empty(0)
    if hand is not None and obj is not None:
        inside = (hand.t >= t0) & (hand.t <= t1)
        index = np.searchsorted(obj.t, hand.t[inside])
        index = np.clip(index, 0, len(obj.t) - 1)
        same = np.abs(obj.t[index] - hand.t[inside]) < 1e-6
        a = hand.xyz[inside] if space == "3d" else hand.left[inside, :2]
        b = obj.xyz[index] if space == "3d" else obj.left[index, :2]
        seen = np.where(same, np.linalg.norm(a - b, axis=1), np.nan)
        seen = 100 * seen if space == "3d" else seen
        t = hand.t[inside]
    t_true, true = np.empty(0), np.empty(0)
    if run.truth is not None:
        inside = (run.truth.t >= t0) & (run.truth.t <= t1)
        t_true = run.truth.t[inside]
        true = 100 * np.linalg.norm(run.truth.hand(arm)[inside] - run.truth.object[inside], axis=1)
    return t, seen, t_true, true


def first_sighting(
    run: Run, arm: str, t0: float, t1: float
) -> tuple[float | None, float | None, bool | None]:
    """(left, stereo, seen at start): sim seconds from the arm controller's start (its first
    Belief after ``t0``; the arm is at the reset pose until then) to the first left-eye and
    the first stereo sighting of its hand, and whether the left eye saw it at that start."""
    hand, belief = run.observations.get(HANDS[arm]), run.beliefs.get(arm_name(arm))
    if hand is None or belief is None or not np.any(belief.t >= t0):
        return None, None, None
    start = float(belief.t[np.argmax(belief.t >= t0)])
    inside = (hand.t >= start) & (hand.t <= t1)
    t = hand.t[inside]
    left = np.flatnonzero(np.isfinite(hand.left[inside, 0]))
    stereo = np.flatnonzero(np.all(np.isfinite(hand.xyz[inside]), axis=1))
    at_start = bool(len(left) and left[0] == 0) if len(t) else None
    return (
        float(t[left[0]] - start) if len(left) else None,
        float(t[stereo[0]] - start) if len(stereo) else None,
        at_start,
    )


def touch_figures(
    run: Run, files: list[Path], arm: str, t0: float, t1: float, t_go: float
) -> dict[str, Any]:
    """First palm contact (s after ``t_go``), time in contact (s), and how the action behaved
    during contact: the fraction of the arm controller's updates with a = 0 and the largest
    |a| (deg/s), over the updates made after ``TOUCH_LATENCY_S`` of unbroken contact."""
    t, contact = touches(files, keys.skin(keys.DEFAULT_ROBOT, f"{arm}_hand"))
    inside = (t >= t0) & (t <= t1)
    t, contact = t[inside], contact[inside]
    out: dict[str, Any] = {
        "first_contact_s": None,
        "contact_s": 0.0,
        "stopped_fraction": None,
        "max_action_in_contact_deg_s": None,
    }
    if not contact.any():
        return out
    out["first_contact_s"] = float(t[np.argmax(contact)] - t_go)
    out["contact_s"] = float(np.diff(t, append=t[-1])[contact].sum())
    belief = run.beliefs.get(arm_name(arm))
    if belief is None:
        return out
    held = np.zeros(len(belief.t), dtype=bool)
    for i, tb in enumerate(belief.t):
        recent = (t >= tb - TOUCH_LATENCY_S) & (t <= tb)
        held[i] = recent.any() and bool(contact[recent].all())
    if held.any():
        speed = np.degrees(np.abs(belief.action[held])).max(axis=1)
        out["stopped_fraction"] = float(np.mean(speed < STOPPED_DEG_S))
        out["max_action_in_contact_deg_s"] = float(speed.max())
    return out


def trial_window(run: Run) -> tuple[metrics.Trial, float] | None:
    """The run's trial and the moment the object started moving (its 'event' mark)."""
    trial = next((tr for tr in metrics.trials(run) if tr.experiment == NAME), None)
    if trial is None:
        return None
    moved = [m.t for m in marks(run, NAME, "event") if trial.t_start <= m.t <= trial.t_end]
    return trial, moved[0] if moved else trial.t_start


def run_results(run: Run, files: list[Path]) -> dict[str, Any] | None:
    """The figures of the module docstring for one run (one space)."""
    window = trial_window(run)
    if window is None:
        return None
    trial, t_go = window
    space, t0, t1 = trial.space, trial.t_start, trial.t_end
    out: dict[str, Any] = {
        "space": space,
        "settings": run_settings(run, NAME),
        "moving_s": t1 - t_go,
        "head": head_tracking(run, t_go, t1)[0],
        "arms": {},
    }
    unit = "cm" if space == "3d" else "px"
    for arm in arms_of(space):
        t, seen, t_true, true = hand_to_object(run, arm, space, t_go, t1)
        left, stereo, at_start = first_sighting(run, arm, t0, t1)
        touch = touch_figures(run, files, arm, t0, t1, t_go)
        at_touch = None
        if touch["first_contact_s"] is not None and len(t):
            near = np.abs(t - (t_go + touch["first_contact_s"])) <= 0.1
            at_touch = _rms(seen[near])
        out["arms"][arm] = {
            "unit": unit,
            "enters_view_s": left,
            "stereo_s": stereo,
            "seen_at_start": at_start,
            f"min_error_{unit}": _min(seen),
            f"final_error_{unit}": _rms(seen[t >= t1 - FINAL_WINDOW_S]),
            "min_true_distance_cm": _min(true),
            "final_true_distance_cm": _rms(true[t_true >= t1 - FINAL_WINDOW_S]),
            f"error_at_touch_{unit}": at_touch,
            "touch": touch,
        }
    return out


def summarize(record: Path | list[Path]) -> dict[str, Any]:
    """The results from the records alone (one folder per space)."""
    out: dict[str, Any] = {"experiment": NAME, "runs": {}}
    for files in run_files(record):
        results = run_results(load_run(files), files)
        if results is not None:
            out["runs"][results["space"]] = results
    return out


def _with_unit(value: float | None, unit: str) -> str:
    return "—" if value is None else f"{value:.1f} {unit}"


def report(results: dict[str, Any]) -> str:
    head = [
        "space",
        "arm",
        "head err mean/p95/max px",
        "object seen",
        "hand in view after s",
        "hand-object min",
        "final",
        "true final cm",
        "touch at s",
        "error at touch",
        "a = 0 in contact",
    ]
    rows = []
    for space, r in results["runs"].items():
        h = r["head"]
        for arm, a in r["arms"].items():
            unit, touch = a["unit"], a["touch"]
            stopped = touch["stopped_fraction"]
            rows.append(
                [
                    space,
                    arm,
                    f"{fmt(h.get('mean_px'), 1)} / {fmt(h.get('p95_px'), 1)} / "
                    f"{fmt(h.get('max_px'), 1)}",
                    f"{100 * h['seen_fraction']:.0f} %",
                    fmt(a["enters_view_s"], 1)
                    + (" (in view at start)" if a["seen_at_start"] else ""),
                    _with_unit(a[f"min_error_{unit}"], unit),
                    _with_unit(a[f"final_error_{unit}"], unit),
                    fmt(a["final_true_distance_cm"], 1),
                    fmt(touch["first_contact_s"], 1),
                    _with_unit(a[f"error_at_touch_{unit}"], unit),
                    "—" if stopped is None else f"{100 * stopped:.0f} %",
                ]
            )
    paper = (
        "paper (real iCub): the head keeps the object in view; the arm reaches on encoders and "
        "the forward model until the hand is seen; touch on the palm stops the motion"
    )
    times = "times: hand in view after its controller started; touch after the object moved"
    return table(head, rows) + "\n" + times + "\n" + paper


def figure(files: list[Path], path: Path, title: str) -> Path:
    """One row per arm: head tracking error, hand-to-object error (seen, true) and free energy
    over the trial, time 0 when the object starts moving; dotted: the hand enters the view,
    the first touch."""
    run = load_run(files)
    window = trial_window(run)
    if window is None:
        return panels(path, title, [[Panel("no trial in the record", "")]])
    trial, t_go = window
    t0, t1, space = trial.t_start, trial.t_end, trial.space
    since = "time since the object started moving (s, sim)"
    _, t_head, head_error = head_tracking(run, t0, t1)
    rows = []
    for arm in arms_of(space):
        t, seen, t_true, true = hand_to_object(run, arm, space, t0, t1)
        marks_at = []
        belief = run.beliefs.get(arm_name(arm))
        left = first_sighting(run, arm, t0, t1)[0]
        if left is not None and belief is not None:
            marks_at.append(float(belief.t[np.argmax(belief.t >= t0)]) + left - t_go)
        touch = touch_figures(run, files, arm, t0, t1, t_go)["first_contact_s"]
        if touch is not None:
            marks_at.append(touch)
        unit = "cm" if space == "3d" else "px"
        errors = [Line("seen", t - t_go, seen, "-", "tab:orange")]
        if space == "3d":
            errors.append(Line("true", t_true - t_go, true, ":", "black"))
        energy = []
        for name in (arm_name(arm), HEAD):
            b = run.beliefs.get(name)
            if b is not None:
                use = (b.t >= t0) & (b.t <= t1)
                energy.append(Line(name, b.t[use] - t_go, b.free_energy[use]))
        rows.append(
            [
                Panel(
                    "head: object from the image centre",
                    "px",
                    [Line(None, t_head - t_go, head_error)],
                    (),
                    since,
                ),
                Panel(f"{arm} hand to object", unit, errors, marks_at, since),
                Panel("free energy", "F", energy, marks_at, since),
            ]
        )
    return panels(path, title, rows)


def run(opts: MovingOptions) -> list[dict[str, Any]]:
    all_results = []
    for seed in opts.seeds():
        folder = new_experiment_dir(opts.out, f"{NAME}-seed{seed}")
        records, figures = [], []
        for space in opts.spaces:
            progress = Progress(f"{NAME} {space} seed {seed}", opts.quiet)
            progress(f"starting the deployment (discrepancy {opts.discrepancy}, seed {seed})")
            with RunningStack(
                NAME, components(opts, seed, space), folder, space, clock=opts.clock
            ) as stack:
                progress(f"all components live ({opts.clock} clock); record {stack.record}")
                drive(stack, opts, space, seed, progress)
                stack.end_of_run()
            records.append(stack.record)
            figures.append(
                figure([stack.record], folder / f"moving_{space}.png", f"Experiment 5, {space}")
            )
        results = summarize(records)
        results.update(
            seed=seed,
            discrepancy=opts.discrepancy,
            records=[str(r) for r in records],
            figures=[str(f) for f in figures],
            record=str(folder),
        )
        write_results(folder / "results.json", results)
        all_results.append(results)
    return all_results
