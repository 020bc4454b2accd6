"""What the reach deployment costs: CPU of every process per simulated second, and per unit of work.

    MUJOCO_GL=egl .venv/bin/python -m benchmarks.cost_bench [--seconds 30] [--clock realtime]
        [--rtf 1] [--busy 0] [--profile DIR] [--view]

Runs ``deploy/reach.toml``'s components (router, sim, vision, head, active inference arm,
recorder) under ``aicub up`` (``experiments.stack.RunningStack``) and moves the object
between three reachable points every 4 s of sim time, so that the head tracks it and the arm
reaches for it all the time (issue #14's measurement). After ``--warmup`` wall seconds it
reads every process's user + system CPU (``/proc/<pid>/stat``: the process and all its
threads, zenoh's and llvmpipe's included) over ``--seconds`` of wall time, against the sim time
that passed, and prints:

- core-seconds per simulated second per process (the router and the supervisor included) and
  their total (issue #14's target: ≤ 0.45);
- per unit of work: each controller's CPU per tick (target ≤ 0.5 ms) and its ticks per sim
  second (50), vision's CPU per image pair (≤ 1 ms) and its pairs, the recorder's share of a
  core (≤ 5 %) and its drops, the simulator's CPU per rendered image;
- in lockstep, the wall time the robot stood still for each member, and how long each took
  to answer a tick (from its going out to its done reaching the robot, median and p90, over
  the member's last 500 ticks);
- the real-time factor achieved, and how many of the cores the deployment kept busy (CPU
  over wall time: the real-time factor is that over the core-seconds per sim second);
- every process's CPU by kind of thread: zenoh's runtime (``rx-*``, ``tx-*``, ``acc-*``,
  ``app-*``, ``net-*``: receiving, sending, routing, and the Python callbacks subscriptions
  without an inbox run there) and llvmpipe's rasterizers (``llvmpipe-*``), from
  ``/proc/<pid>/task/*``; the rest of the process's CPU is the interpreter's own threads (and
  any thread that ended during the window).

``--clock lockstep --rtf max`` runs the same deployment on the lockstep clock as fast as it
goes (the experiment driver holds the world as ``aicub experiment`` does). ``--busy N`` keeps
N other processes spinning meanwhile (a loaded machine). ``--profile DIR`` samples every
process with py-spy over the window (``--gil``: only the thread holding Python's lock, i.e.
Python's own CPU), writes DIR/<process>.txt (collapsed stacks) and prints each profile's top.
``--links routed`` sends every message through the router instead of between the components
directly (the deployment's ``[router] links``), for comparison. ``--view`` adds the live view
(``aicub view``, as ``aicub up … --view`` does) to the
deployment, so that two runs, with and without, give what watching costs the robot.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

from benchmarks.deployment_bench import reach_components
from deploy.harness import ComponentSpec, cpu_seconds, free_port, thread_cpu_seconds
from experiments.stack import RunningStack
from protocols import keys
from protocols.messages import Belief
from protocols.rpc import encode_request

#: Reachable object positions (root frame, m) in view of the head: inside the paper's prism.
OBJECT_POINTS = ([-0.30, 0.10, 0.10], [-0.36, 0.02, 0.16], [-0.32, 0.06, 0.22])
MOVE_EVERY = 4.0  # s of sim time
DRIVER_STEP = 0.1  # s of sim time between the driver's looks at the world
IMAGES_PER_SIM_S = 60.0  # two eyes at 30 Hz
#: Thread name prefixes by kind (zenoh 1.x names its runtime's threads; Mesa its rasterizers).
THREAD_KINDS = (
    ("zenoh", ("rx-", "tx-", "acc-", "app-", "net-")),
    ("renderer", ("llvmpipe-",)),
)
PY_SPY = Path(sys.executable).with_name("py-spy")


@dataclass
class Counters:
    """Everything the window is measured from, read at one instant."""

    wall: float
    sim_t: float
    cpu: dict[str, float]
    threads: dict[str, dict[str, float]]  # process → kind of thread → CPU seconds
    ticks: dict[str, int]
    pairs: int
    recorder: dict[str, Any]
    sim_threads: dict[str, float]  # the robot server's own CPU account (s per activity)
    waited: dict[str, float]  # lockstep: wall seconds the robot stood still for each member
    answers: dict[str, dict[str, float]]  # lockstep: each member's answer, median and p90 (ms)


def read_counters(stack: RunningStack, t: float, pids: dict[str, int], ticks) -> Counters:
    cpu, threads = {}, {}
    for name, pid in pids.items():
        with contextlib.suppress(OSError):
            cpu[name] = cpu_seconds(pid)
            threads[name] = by_kind(thread_cpu_seconds(pid))
    world = stack.world("info")
    vision = stack.bus().call(keys.VISION_RPC, encode_request("info"), timeout=5.0)
    return Counters(
        time.monotonic(),
        t,
        cpu,
        threads,
        dict(ticks),
        vision["pairs"],
        stack.recorder_status(),
        world.get("cpu_s", {}),  # (not in the robot before #14)
        world["clock"].get("waited_s", {}),
        {
            m["name"]: m["answer_ms"]
            for m in world["clock"].get("members", [])
            if m.get("answer_ms")
        },
    )


def by_kind(threads: dict[str, float]) -> dict[str, float]:
    """Threads' CPU seconds (by thread name) summed by the kinds of :data:`THREAD_KINDS`."""
    out = {kind: 0.0 for kind, _ in THREAD_KINDS}
    for name, seconds in threads.items():
        for kind, prefixes in THREAD_KINDS:
            if name.startswith(prefixes):
                out[kind] += seconds
    return out


def start_profiles(pids: dict[str, int], seconds: float, out: Path) -> list[subprocess.Popen]:
    out.mkdir(parents=True, exist_ok=True)
    return [
        subprocess.Popen(
            [
                str(PY_SPY),
                "record",
                "--pid",
                str(pid),
                "--duration",
                str(int(seconds)),
                "--rate",
                "200",
                "--gil",
                "--nonblocking",
                "--format",
                "raw",
                "--output",
                str(out / f"{name}.txt"),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for name, pid in pids.items()
        if name not in ("router", "supervisor")  # no Python of their own to speak of
    ]


def profile_top(path: Path, lines: int = 8) -> list[str]:
    """The functions with the most samples of their own in a py-spy collapsed-stack file."""
    own: collections.Counter[str] = collections.Counter()
    total = 0
    for line in path.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack:
            continue
        n = int(count)
        total += n
        frame = stack.split(";")[-1]
        name, _, where = frame.partition(" (")
        own[f"{name} ({'/'.join(where.rstrip(')').split('/')[-2:])})"] += n
    return [f"{100 * n / total:5.1f}% {f}" for f, n in own.most_common(lines)] if total else []


def components(args: argparse.Namespace) -> list[ComponentSpec]:
    specs = reach_components(args.rtf)
    if args.view:
        specs.append(ComponentSpec("view", "view", ["--port", str(free_port())]))
    return specs


def run(args: argparse.Namespace) -> tuple[Counters, Counters, tuple[float, float]]:
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    load0 = os.getloadavg()[0]
    try:
        with (
            tempfile.TemporaryDirectory() as tmp,
            RunningStack(
                "cost", components(args), Path(tmp), "cost", clock=args.clock, links=args.links
            ) as stack,
        ):
            ticks: collections.Counter[str] = collections.Counter()
            stack.subscribe(keys.belief("*"), Belief, lambda _k, b: ticks.update((b.controller,)))
            pids = {u["name"]: u["pid"] for u in stack.supervisor("status")["units"] if u["pid"]}
            pids["supervisor"] = stack.proc.pid
            watcher = stack.watcher()
            t = moved = watcher.t
            point = 0
            stack.world("set_object", position=OBJECT_POINTS[point])
            start = time.monotonic()
            before = after = None
            profiles: list[subprocess.Popen] = []
            while after is None:
                t = watcher.wait_sim(t + DRIVER_STEP)
                if t >= moved + MOVE_EVERY:
                    point = (point + 1) % len(OBJECT_POINTS)
                    stack.world("set_object", position=OBJECT_POINTS[point])
                    moved = t
                elapsed = time.monotonic() - start
                if before is None and elapsed >= args.warmup:
                    before = read_counters(stack, t, pids, ticks)
                    if args.profile:
                        profiles = start_profiles(pids, args.seconds, Path(args.profile))
                elif before is not None and elapsed >= args.warmup + args.seconds:
                    after = read_counters(stack, t, pids, ticks)
            for p in profiles:
                p.wait(timeout=60)
            stack.end_of_run()
    finally:
        for p in busy:
            p.kill()
    return before, after, (load0, os.getloadavg()[0])


def report(args: argparse.Namespace, b: Counters, a: Counters, load: tuple[float, float]) -> None:
    sim_s, wall_s = a.sim_t - b.sim_t, a.wall - b.wall
    cpu = {n: a.cpu[n] - b.cpu[n] for n in a.cpu if n in b.cpu}
    print(
        f"\n== reach deployment, clock {args.clock}, rtf {args.rtf}, {args.links} links: "
        f"{wall_s:.1f} s of wall "
        f"time, {sim_s:.1f} s of sim time (real-time factor {sim_s / wall_s:.2f}); "
        f"{args.busy} busy processes; load average {load[0]:.1f} → {load[1]:.1f} on "
        f"{os.cpu_count()} cores"
    )
    print("core-seconds per simulated second:")
    for name, c in sorted(cpu.items(), key=lambda x: -x[1]):
        print(f"  {name:<12} {c / sim_s:6.3f}")
    print(f"  {'total':<12} {sum(cpu.values()) / sim_s:6.3f}   (target ≤ 0.45)")
    cores = len(os.sched_getaffinity(0))
    print(f"  cores kept busy: {sum(cpu.values()) / wall_s:.2f} of {cores}")
    kinds = [kind for kind, _ in THREAD_KINDS] + ["the rest"]
    print("  by kind of thread:  " + "".join(f"{kind:>12}" for kind in kinds))
    totals = dict.fromkeys(kinds, 0.0)
    for name in sorted(cpu, key=lambda n: -cpu[n]):
        spent = {
            k: a.threads.get(name, {}).get(k, 0.0) - b.threads.get(name, {}).get(k, 0.0)
            for k, _ in THREAD_KINDS
        }
        spent["the rest"] = cpu[name] - sum(spent.values())
        for k in kinds:
            totals[k] += spent[k]
        print(f"    {name:<17}" + "".join(f"{spent[k] / sim_s:12.3f}" for k in kinds))
    print(f"    {'total':<17}" + "".join(f"{totals[k] / sim_s:12.3f}" for k in kinds))
    print("per unit of work:")
    for name in sorted(set(a.ticks) | set(b.ticks)):
        n = a.ticks.get(name, 0) - b.ticks.get(name, 0)
        if n and name in cpu:
            print(
                f"  {name:<12} {1e3 * cpu[name] / n:6.2f} ms of CPU per tick (target ≤ 0.5), "
                f"{n / sim_s:.2f} ticks per sim second (50)"
            )
    pairs = a.pairs - b.pairs
    if pairs and "vision" in cpu:
        print(
            f"  {'vision':<12} {1e3 * cpu['vision'] / pairs:6.2f} ms of CPU per pair (target "
            f"≤ 1), {pairs / sim_s:.2f} pairs per sim second (30)"
        )
    if "recorder" in cpu:
        dropped = a.recorder.get("dropped", 0) - b.recorder.get("dropped", 0)
        print(
            f"  {'recorder':<12} {100 * cpu['recorder'] / wall_s:6.1f} % of a core (target "
            f"≤ 5 % at rtf 1), {dropped} dropped"
        )
    if "sim" in cpu:
        print(f"  {'sim':<12} its threads, core-seconds per simulated second:")
        accounted = 0.0
        for activity, seconds in a.sim_threads.items():
            spent = seconds - b.sim_threads.get(activity, 0.0)
            accounted += spent
            print(f"    {activity:<36} {spent / sim_s:6.3f}")
        rest = (cpu["sim"] - accounted) / sim_s
        print(f"    {'the rest (renderer, zenoh threads)':<36} {rest:6.3f}")
        render = "physics thread: rendering"
        rendering = a.sim_threads.get(render, 0.0) - b.sim_threads.get(render, 0.0)
        print(
            f"    rendering: {1e3 * rendering / (sim_s * IMAGES_PER_SIM_S):.2f} ms per image in "
            "the physics thread, beside the renderer's own threads"
        )
    if a.waited:
        print("the robot stood still for, wall seconds per simulated second:")
        for name, seconds in sorted(a.waited.items(), key=lambda x: -x[1]):
            print(f"  {name:<12} {(seconds - b.waited.get(name, 0.0)) / sim_s:6.3f}")
    if a.answers:
        print("each member's answer to a tick (out → its done, wall ms; its last 500 ticks):")
        for name, answer in sorted(a.answers.items()):
            print(f"  {name:<12} median {answer['median']:5.2f}, p90 {answer['p90']:5.2f}")
    if args.profile:
        for path in sorted(Path(args.profile).glob("*.txt")):
            top = profile_top(path)
            print(f"\npy-spy --gil, {path.stem}: own samples")
            print("\n".join(f"  {line}" for line in top))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="wall seconds measured")
    parser.add_argument("--warmup", type=float, default=8.0, help="wall seconds before that")
    parser.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    parser.add_argument("--rtf", default="1", help="the robot's real-time factor, or max")
    parser.add_argument("--busy", type=int, default=0, help="spinning processes meanwhile")
    parser.add_argument(
        "--links",
        choices=("direct", "routed"),
        default="direct",
        help="the deployment's [router] links: components linked to each other, or every"
        " message through the router",
    )
    parser.add_argument("--profile", metavar="DIR", help="py-spy every process into DIR")
    parser.add_argument("--view", action="store_true", help="with the live view (aicub view)")
    args = parser.parse_args()
    if args.profile and not PY_SPY.exists():  # py-spy is not a project dependency
        parser.error(f"--profile needs py-spy beside {sys.executable}: pip install py-spy")
    before, after, load = run(args)
    report(args, before, after, load)
    return 0


if __name__ == "__main__":
    sys.exit(main())
