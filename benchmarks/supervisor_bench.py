"""Supervisor figures: start-up time to all-live, restart time after SIGKILL, replacement time
of a SIGSTOPped (hung) component, and the swap gap in control periods.

    python -m benchmarks.supervisor_bench [--file reach] [--repeats 3]

Runs ``aicub up`` on a free port with the given deployment (default: the shipped reach.toml;
when some of its commands do not exist yet, the components that do). Times are wall-clock
seconds from the supervisor's status, polled every 20 ms; the swap gap is measured on the robot
server's own log of obeyed commands (sim time), beside the old controller's own intervals
between consecutive obeyed commands in the 5 s before (the gap can be no longer than the
largest of those plus a period). The object moves before each swap, so that the old
controller is reaching during it.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

import numpy as np

from deploy import control
from deploy.cli import COMMANDS
from deploy.deployment import DeploymentError, load, resolve
from deploy.harness import ComponentSpec, Deployed, write_deployment
from protocols import keys
from protocols.rpc import encode_request
from support.handover import NORMAL_WINDOW_S, Handover, handover, part_info

CONTROL_PERIOD = 0.020  # s of sim time
SWAPPED_PARTS = ("torso", "right_arm")
#: Where the object goes before each swap (reachable, in both eyes' view).
OBJECTS = ([-0.35, 0.0, 0.15], [-0.30, 0.04, 0.10])


def available_deployment(spec: str, folder: Path) -> tuple[Path, str]:
    """The deployment file to run, and a note on what was left out: the shipped file, or when
    some of its commands do not exist in this checkout, a copy in ``folder`` without those
    components."""
    path = resolve(spec)
    try:
        load(path)
        return path, ""
    except DeploymentError as exc:
        doc = tomllib.loads(path.read_text())
        name, robot = doc.pop("name"), doc.pop("robot", keys.DEFAULT_ROBOT)
        components = doc.pop("component")
        dropped = [c["name"] for c in components if c["command"] not in COMMANDS]
        if not dropped:
            raise
        kept = [
            ComponentSpec(c.pop("name"), c.pop("command"), settings=c)
            for c in components
            if c["command"] in COMMANDS
        ]
        copy = write_deployment(folder / path.name, name, kept, robot=robot, **doc)
        return copy, f"without {', '.join(dropped)} ({exc})"


def wait(d: Deployed, done, timeout: float = 120.0) -> tuple[float, dict]:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        status = d.status()
        if status is not None and done(status):
            return time.monotonic() - t0, status
        time.sleep(0.02)
    raise TimeoutError(d.log()[-4000:])


def unit(status: dict, name: str) -> dict:
    return next(u for u in status["units"] if u["name"] == name)


def replaced(name: str, old_pid: int):
    def done(status: dict) -> bool:
        u = unit(status, name)
        return u["state"] == "running" and u["alive"] and u["pid"] not in (None, old_pid)

    return done


def all_live(status: dict) -> bool:
    return status["busy"] is None


def summary(values: list[float]) -> str:
    if len(values) == 1:
        return f"{values[0]:.2f} s"
    low, high = min(values), max(values)
    return f"median {statistics.median(values):.2f} s (min {low:.2f}, max {high:.2f})"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--file", default="reach")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--swaps", type=int, default=2, help="round trips ai → ik → ai per run")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    startups, restarts, hangs = [], {}, []
    swaps: list[tuple[str, float, Handover]] = []
    with tempfile.TemporaryDirectory() as tmp:
        deployment, note = available_deployment(args.file, Path(tmp))
        print(f"deployment {args.file} {note}".rstrip())
        for i in range(args.repeats):
            d = Deployed(deployment, Path(tmp) / "runs", f"bench{i}", Path(tmp) / f"bench{i}.out")
            try:
                elapsed, status = wait(d, all_live)
                startups.append(elapsed)
                components = [u["name"] for u in status["units"] if u["name"] != "router"]
                live = [u["name"] for u in status["units"] if u["state"] == "running"]
                for name in live:
                    if name == "router":
                        continue
                    old = unit(d.status(), name)["pid"]
                    os.kill(old, signal.SIGKILL)
                    took, _ = wait(d, replaced(name, old))
                    restarts.setdefault(name, []).append(took)
                victim = "vision" if "vision" in live else live[-1]
                old = unit(d.status(), victim)["pid"]
                os.kill(old, signal.SIGSTOP)
                took, _ = wait(d, replaced(victim, old))
                hangs.append(took)
                if "arm_ik" in components and "arm_ai" in live:
                    time.sleep(NORMAL_WINDOW_S)  # no restart among the old one's normal intervals
                    for k in range(args.swaps):
                        for kind, old, new in (
                            ("ik", "arm_ai", "arm_ik"),
                            ("active-inference", "arm_ik", "arm_ai"),
                        ):
                            # The object moves: the old controller is reaching for it while
                            # the new one starts.
                            where = OBJECTS[(2 * k + (old == "arm_ik")) % len(OBJECTS)]
                            d.bus().call(
                                keys.world_rpc("icubSim"),
                                encode_request("set_object", position=where),
                            )
                            time.sleep(0.5)
                            before = {p: part_info(d, p) for p in SWAPPED_PARTS}
                            t0 = time.monotonic()
                            answer = control.request(
                                d.bus(), "swap", None, 120.0, part="right_arm", controller=kind
                            )[0]
                            took = time.monotonic() - t0
                            if not answer["ok"]:
                                print(f"swap to {kind} failed: {answer['error']}")
                                continue
                            time.sleep(1.0)
                            for p in SWAPPED_PARTS:
                                h = handover(before[p], part_info(d, p), old, new)
                                swaps.append((f"{p} {old} → {new}", took, h))
            finally:
                d.close()

    print(f"start-up to all live ({args.repeats} runs): {summary(startups)}")
    print("restart after SIGKILL, to live again (includes the 0.5 s first backoff):")
    for name, values in restarts.items():
        print(f"  {name:<10} {summary(values)}")
    print(f"hung (SIGSTOP) {victim} replaced after: {summary(hangs)} (lease 1 s)")
    for label, took, h in swaps:
        normal = np.array(h.intervals or [np.nan]) / CONTROL_PERIOD
        print(
            f"swap {label}: {took:.2f} s; gap {1000 * h.gap:.0f} ms = "
            f"{h.gap / CONTROL_PERIOD:.2f} periods between obeyed commands; the old "
            f"controller's own intervals in the {NORMAL_WINDOW_S:g} s before: median "
            f"{np.median(normal):.2f}, max {normal.max():.2f} periods; old obeyed after new: "
            f"{h.late_old}"
        )
    if swaps:
        gaps = np.array([h.gap for _, _, h in swaps]) / CONTROL_PERIOD
        normal = np.concatenate([[np.nan], *(h.intervals for _, _, h in swaps)]) / CONTROL_PERIOD
        within = sum(h.gap <= h.bound(CONTROL_PERIOD) for _, _, h in swaps)
        print(
            f"swap gap: median {np.median(gaps):.2f}, max {gaps.max():.2f} periods over "
            f"{len(gaps)} handovers; the controllers' normal command intervals: median "
            f"{np.nanmedian(normal):.2f}, max {np.nanmax(normal):.2f} periods; gap within the old "
            f"controller's largest normal interval (at least a period) + a period: "
            f"{within}/{len(gaps)}"
        )
    if not swaps:
        print("swap: not measured (the deployment has no arm_ai/arm_ik controllers yet)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
