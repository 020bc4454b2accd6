"""Lockstep figures: determinism under load, ticks and pairs, the real-time factor, a kill.

    python -m benchmarks.lockstep_bench [--runs 10] [--busy 4] [--vertices 2]

Runs the prism experiment (``aicub experiment prism``, active inference then IK swapped in,
the recorder on) ``--runs`` times with the same seed in lockstep at ``--rtf max``, the last
``--busy`` of them with both cores kept busy by two spinning processes, and prints for each
its record digest, the real-time factor, every controller's ticks per sim second and vision's
skipped pairs; then how many digests are identical. Then one run in realtime mode at rtf 1
for comparison. Then a lockstep deployment whose head controller is SIGKILLed mid-run: how
long the world stood still (wall) and whether it went on.

Figures come from each run's ``results.json`` (the experiment computes them from its record).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from components.records.digest import channel_digests, record_digest
from components.records.reader import Recording
from deploy.harness import ROOT, ComponentSpec, start_deployment
from protocols.lockstep import ClockError, clock_call

#: Two prism vertices about 20 cm from the start pose and from each other.
VERTICES = ["-0.40 0.0 0.20", "-0.325 0.10 0.05", "-0.30 0.05 0.20"]


def spin(stop: multiprocessing.Event) -> None:
    while not stop.is_set():
        sum(i * i for i in range(10_000))


def prism(out: Path, vertices: Path, clock: str, rtf: str) -> dict:
    argv = [
        sys.executable,
        "-m",
        "deploy.cli",
        "experiment",
        "prism",
        "--seed",
        "0",
        "--clock",
        clock,
        "--rtf",
        rtf,
        "--vertices",
        str(vertices),
        "--trial-timeout",
        "8",
        "--settle",
        "1",
        "--out",
        str(out),
        "--quiet",
    ]
    started = time.monotonic()
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"prism run failed:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    results = json.loads((out / "prism-seed0" / "results.json").read_text())
    results["wall_total_s"] = time.monotonic() - started
    # The record's own digest, as aicub info --digest computes it now.
    results["digest"] = record_digest(channel_digests(Recording(results["record"])))
    return results


def row(label: str, r: dict) -> str:
    ticks = " ".join(
        f"{k}={r[k]['ticks_per_sim_s']:.2f}"
        for k in ("active-inference", "ik", "head")
        if isinstance(r.get(k), dict) and "ticks_per_sim_s" in r[k]
    )
    return (
        f"{label:<14} {r['digest'][:16]}  rtf {r['rtf']:.2f}  sim {r['sim_s']:.1f} s in "
        f"{r['wall_s']:.1f} s  ticks/sim-s {ticks}  skipped pairs "
        f"{r['vision']['skipped_pairs']}  AI mean {r['active-inference']['mean_error_cm']:.3f} cm"
        f"  IK mean {r['ik']['mean_error_cm']:.3f} cm  (whole run {r['wall_total_s']:.0f} s)"
    )


def kill_participant(folder: Path) -> str:
    """SIGKILL the head controller of a running lockstep deployment: how long the world stood
    still, and whether it went on."""
    components = [
        ComponentSpec("sim", "sim", ["--rtf", "max"], settings={"clock": "lockstep"}),
        ComponentSpec("vision", "vision"),
        ComponentSpec("head", "head", settings={"restart": "never", "required": False}),
        ComponentSpec("arm_ai", "arm", ["--arm", "right"], controls=["torso", "right_arm"]),
    ]
    d = start_deployment(folder, "kill", components)
    try:
        d.wait_up(180)
        bus = d.bus()
        time.sleep(3.0)
        before = clock_call(bus, "status")
        head = next(u for u in d.status()["units"] if u["name"] == "head")
        os.kill(head["pid"], signal.SIGKILL)
        killed = time.monotonic()
        t_kill = clock_call(bus, "status")["t"]
        while True:
            status = clock_call(bus, "status")
            if "head" not in {m["name"] for m in status["members"]}:
                let_go = time.monotonic() - killed
                break
            time.sleep(0.005)
        time.sleep(2.0)
        after = clock_call(bus, "status")
        return (
            f"head SIGKILLed at t={t_kill:.3f} s (sim {before['t']:.2f} s before it): let go "
            f"after {1e3 * let_go:.0f} ms of wall time (lost {after['lost']}, timeouts "
            f"{after['timeouts']}); the world went on to t={after['t']:.2f} s in 2 s, members "
            f"{[m['name'] for m in after['members']]}"
        )
    except ClockError as exc:
        return f"kill test failed: {exc}"
    finally:
        d.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--busy", type=int, default=4, help="of the runs, with both cores busy")
    parser.add_argument("--vertices", type=int, default=2)
    parser.add_argument("--no-realtime", action="store_true")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="lockstep-bench-"))
    vertices = folder / "vertices.txt"
    vertices.write_text("\n".join(VERTICES[: args.vertices]) + "\n")
    digests = []
    for i in range(args.runs):
        busy = i >= args.runs - args.busy
        stop = multiprocessing.Event()
        spinners = [
            multiprocessing.Process(target=spin, args=(stop,)) for _ in range(2 if busy else 0)
        ]
        for p in spinners:
            p.start()
        try:
            r = prism(folder / f"run{i}", vertices, "lockstep", "max")
        finally:
            stop.set()
            for p in spinners:
                p.join()
        digests.append(r["digest"])
        print(row(f"lockstep{' busy' if busy else ''}", r), flush=True)
    same = max(digests.count(d) for d in digests)
    print(f"identical digests: {same}/{len(digests)}")
    if not args.no_realtime:
        print(row("realtime rtf 1", prism(folder / "realtime", vertices, "realtime", "1.0")))
    print(kill_participant(folder / "kill"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
