"""Controller figures: compute time per cycle, IK solve time, reaching on the simulated robot.

    MUJOCO_GL=egl .venv/bin/python -m benchmarks.controller_bench [--cycles 1500] [--live]
        [--discrepancy none|small|real-robot] [--seed 1]

1. In-process, no bus: the time of one ``update()`` of the active inference arm (3-D with the
   authors' −I, 3-D with the exact ∂f/∂μ, 2-D) and head, over a closed-loop reach on the
   numpy plant (median and p99, µs, wall clock and the thread's CPU time: on a shared
   machine the difference is time spent preempted), beside the targets of the two the
   reach deployment runs, and the IK solve time for each vertex of the paper's prism from
   the seed's pose.
2. ``--live``: router + ``aicub sim`` + ``aicub vision`` (+ ``aicub head --track hand`` in
   3-D) + ``aicub arm`` as processes. Each controller reaches a handful of targets in turn:
   3-D points with active inference and with IK (``--duration`` 6 s), and left-eye pixels
   with active inference in 2-D (torso and head still, as in the paper's 2-D runs). Printed
   per target: the sim time to reach (stereo-seen hand within 5 mm, or left-eye pixel within
   5 px), and the final error as the eyes see it and as ground truth has it.
"""

from __future__ import annotations

import argparse
import itertools
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from components.active_inference import params
from components.active_inference.params import model_joint_limits
from components.arm.controller import ActiveInferenceArm
from components.head.controller import ActiveInferenceHead
from components.ik.solver import IkSolver
from deploy.harness import RouterStack
from kinematics import nominal_model
from kinematics.camera import ICUB_SIM_CAMERA
from protocols import keys
from protocols.messages import Observation, Target, WorldTruth
from robot_sim.poses import SEED_START_POSE_DEG, radians
from support.plant import KinematicPlant, run_closed_loop

SEED = radians(SEED_START_POSE_DEG)
NOMINAL = nominal_model()
PRISM = [np.array(v) for v in itertools.product([-0.325, -0.400], [0.0, 0.10], [0.05, 0.20])]
#: Live 3-D targets (four prism vertices; the head tracks the hand, as in the paper's prism
#: runs, so the marker stays in view at the low near vertex) and the object, parked beyond the
#: prism's far face: a hand that brushes it on the way stops there (touch stops the action).
TARGETS_3D = [PRISM[0], PRISM[3], PRISM[5], PRISM[6]]
OBJECT = (-0.52, 0.05, 0.125)
#: Live 2-D targets: left-eye pixels of reachable points at the seed's head pose.
POINTS_2D = [(-0.30, 0.15, 0.05), (-0.35, 0.12, 0.10), (-0.28, 0.10, 0.0), (-0.33, 0.06, 0.02)]


#: update() targets (median, p99; µs) of the controllers the reach deployment runs (issue #14).
TARGETS_US = {"arm 3-D (−I)": (100.0, 300.0), "head": (100.0, 300.0)}


class Timed:
    """A controller whose ``update`` wall and thread CPU times (ns) are recorded."""

    def __init__(self, controller) -> None:
        self.inner = controller
        self.parts, self.period = controller.parts, controller.period
        self.wall_ns: list[int] = []
        self.cpu_ns: list[int] = []

    def reset(self, t, encoders) -> None:
        self.inner.reset(t, encoders)

    def update(self, inputs):
        wall, cpu = time.perf_counter_ns(), time.thread_time_ns()
        out = self.inner.update(inputs)
        self.cpu_ns.append(time.thread_time_ns() - cpu)
        self.wall_ns.append(time.perf_counter_ns() - wall)
        return out


def cycle_times(cycles: int) -> None:
    duration = cycles * 0.02
    limits = model_joint_limits(NOMINAL)
    print(
        f"update() per control cycle over a {duration:.0f} s closed-loop reach ({cycles} cycles; "
        "µs, wall clock and the thread's CPU):"
    )
    print(f"  {'':<22}  median     p99   target  CPU med     p99      max")
    cases = {
        "arm 3-D (−I)": ([], "3d"),
        "arm 3-D (exact ∂f/∂μ)": (["exact_attractor_gradient=true"], "3d"),
        "arm 2-D (−I)": (['space="2d"'], "2d"),
    }
    goal = PRISM[3]
    for label, (overrides, space) in cases.items():
        ctl = Timed(ActiveInferenceArm("bench", "right", params.load("arm", overrides=overrides)))
        position = goal if space == "3d" else NOMINAL.pixel("left", ICUB_SIM_CAMERA, SEED, goal)
        target = Target(t=0.0, seq=1, space=space, position=[float(x) for x in position])
        plant = KinematicPlant(NOMINAL, dict(SEED), limits, field_of_view=False)
        run_closed_loop(ctl, plant, duration, target=target, vision_delay=0.06)
        print_times(label, ctl)
    head = Timed(ActiveInferenceHead("bench", params.load("head")))
    plant = KinematicPlant(NOMINAL, dict(SEED), limits)
    run_closed_loop(head, plant, duration, object_point=(-0.35, 0.0, 0.15), vision_delay=0.06)
    print_times("head", head)


def print_times(label: str, timed: Timed) -> None:
    wall, cpu = np.array(timed.wall_ns) / 1e3, np.array(timed.cpu_ns) / 1e3
    target = TARGETS_US.get(label)
    beside = "" if target is None else f"{target[0]:.0f}/{target[1]:.0f}"
    print(
        f"  {label:<22} {np.median(wall):7.1f} {np.percentile(wall, 99):7.1f} {beside:>8}"
        f"  {np.median(cpu):7.1f} {np.percentile(cpu, 99):7.1f} {wall.max():8.1f}"
    )


def ik_times() -> None:
    limits = params.load("arm").step_limits(model_joint_limits(NOMINAL))
    joints = params.load("arm").joint_ids("right")
    solver = IkSolver("right", joints, limits.mu_min, limits.mu_max)
    solver.solve(PRISM[0], SEED)  # warm-up (imports, caches)
    print("IK solve per target from the seed's pose (SLSQP, 4 joints):")
    seconds, residuals = [], []
    for vertex in PRISM:
        solution = solver.solve(vertex, SEED)
        seconds.append(solution.solve_time)
        residuals.append(solution.residual)
        print(
            f"  {np.round(vertex, 3)}  {1000 * solution.solve_time:6.1f} ms  residual "
            f"{1e6 * solution.residual:7.2f} µm  starts {solution.starts}"
        )
    ms = 1000 * np.array(seconds)
    print(
        f"  median {np.median(ms):.1f} ms, max {ms.max():.1f} ms; "
        f"residual max {1e6 * max(residuals):.2f} µm"
    )


# --- live ------------------------------------------------------------------------------------


class Seen:
    """The latest hand observation and ground truth, and every hand observation's error."""

    def __init__(self, bus) -> None:
        self.lock = threading.Lock()
        self.hand: list[Observation] = []
        self.truth: WorldTruth | None = None
        bus.subscribe(keys.VISION_HAND, Observation, self._hand)
        bus.subscribe(keys.world_truth("icubSim"), WorldTruth, self._truth)

    def _hand(self, _k, message) -> None:
        with self.lock:
            self.hand.append(message)

    def _truth(self, _k, message) -> None:
        with self.lock:
            self.truth = message

    def now(self) -> float:
        with self.lock:
            return 0.0 if self.truth is None else self.truth.t


def seen_error(observation: Observation, target: np.ndarray, space: str) -> float | None:
    if space == "3d":
        return None if observation.xyz is None else float(np.linalg.norm(observation.xyz - target))
    if not observation.left.visible:
        return None
    return float(np.hypot(observation.left.u - target[0], observation.left.v - target[1]))


def reach(stack, bus, seen: Seen, space: str, targets, limit_s: float, settle_s: float):
    """Each target in turn: (target, time to reach or None, final seen error, final true error
    (m, 3-D only))."""
    reached_within = 0.005 if space == "3d" else 5.0
    rows = []
    for k, position in enumerate(targets):
        start = seen.now()
        bus.publish(
            keys.target("arm"),
            Target(t=start, seq=k + 1, space=space, position=[float(x) for x in position]),
        )
        reached = None
        deadline = time.monotonic() + 5 * limit_s
        while seen.now() < start + limit_s and time.monotonic() < deadline:
            time.sleep(0.1)
            with seen.lock:
                errors = [(o.t, seen_error(o, position, space)) for o in seen.hand if o.t > start]
            hits = [t for t, e in errors if e is not None and e < reached_within]
            if hits and reached is None:
                reached = hits[0] - start
            if reached is not None and seen.now() > start + reached + settle_s:
                break
        last_second = seen.now() - 1.0
        with seen.lock:
            tail = [seen_error(o, position, space) for o in seen.hand if o.t > last_second]
            truth = seen.truth
        tail = [e for e in tail if e is not None]
        final_seen = float(np.median(tail)) if tail else None
        final_true = (
            float(np.linalg.norm(np.array(truth.hand_right) - position)) if space == "3d" else None
        )
        rows.append((position, reached, final_seen, final_true))
    return rows


def live(discrepancy: str, seed: int, only: set[str]) -> None:
    sim = ["sim", "--discrepancy", discrepancy, "--seed", str(seed), "--object", *map(str, OBJECT)]
    targets_2d = [NOMINAL.pixel("left", ICUB_SIM_CAMERA, SEED, p) for p in POINTS_2D]
    runs = [
        (
            "ai3d",
            "active inference 3-D",
            ["--controller", "active-inference", "--attractor", "target"],
            "3d",
            TARGETS_3D,
            True,
        ),
        (
            "ik3d",
            "IK 3-D (6 s moves)",
            ["--controller", "ik", "--attractor", "target", "--duration", "6"],
            "3d",
            TARGETS_3D,
            True,
        ),
        (
            "ai2d",
            "active inference 2-D",
            ["--controller", "active-inference", "--attractor", "target", "--space", "2d"],
            "2d",
            targets_2d,
            False,
        ),
    ]
    print(f"\nlive, discrepancy {discrepancy!r} (seed {seed}); reach = seen within 5 mm / 5 px")
    for key, label, arm_args, space, targets, with_head in runs:
        if key not in only:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            stack = RouterStack(Path(tmp))
            try:
                stack.start("sim", sim)
                stack.wait_alive("sim")
                stack.start("vision", ["vision"])
                if with_head:
                    stack.start("head", ["head", "--track", "hand"])
                stack.start("arm", ["arm", "--name", "arm", *arm_args])
                for name in ("vision", "arm", *(["head"] if with_head else [])):
                    stack.wait_alive(name, timeout=90.0)
                bus = stack.bus()
                seen = Seen(bus)
                time.sleep(3.0)  # the head centres the hand; discovery settles
                rows = reach(stack, bus, seen, space, targets, limit_s=20.0, settle_s=3.0)
            finally:
                stack.close()
        print(f"  {label}:")
        unit, scale = ("mm", 1000.0) if space == "3d" else ("px", 1.0)
        for position, reached, final_seen, final_true in rows:
            when = "not reached" if reached is None else f"reached in {reached:5.2f} s"
            seen_text = "unseen" if final_seen is None else f"{scale * final_seen:6.2f} {unit}"
            true_text = "" if final_true is None else f", true {1000 * final_true:6.2f} mm"
            print(f"    {np.round(position, 3)!s:<28} {when}; final seen {seen_text}{true_text}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=int, default=1500)
    parser.add_argument("--live", action="store_true", help="also reach on the simulated robot")
    parser.add_argument("--discrepancy", default="none")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--only", default="ai3d,ik3d,ai2d", help="live runs to do (default ai3d,ik3d,ai2d)"
    )
    args = parser.parse_args()
    # SIGTERM (e.g. from `timeout`) unwinds like Ctrl-C, so the live stacks are stopped.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))
    cycle_times(args.cycles)
    ik_times()
    if args.live:
        live(args.discrepancy, args.seed, set(args.only.split(",")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
