"""Fault campaign figures: every fault repeated, for the table of docs/RELIABILITY.md.

    python -m benchmarks.faults_bench [--rounds 3] [--flood-mb 50,100] [--flood-s 10]
                                      [--bad-input 5000] [--cuts 3]

1. **Crashes and hangs** on a reach deployment under the supervisor (support/campaign.py): each
   round SIGKILLs the arm controller, the head controller, vision, the robot server, the
   recorder and the router, and SIGSTOPs the arm controller and the robot server; then one
   flood per ``--flood-mb`` rate; the supervisor is SIGKILLed last.
2. **Bad input**: ``--bad-input`` malformed messages on each key the robot server and vision
   read, and a tenth of that in bad requests on their rpc; counted through their rpc.
3. **Network**: ``--cuts`` pulled cables of 2 s (skipped without network namespaces).

Prints a line per episode as it goes, then the table (Markdown): how many times each fault
was tried, how many times every check held, the recovery time (wall s: fault → service back,
median and max) and what was lost. The machine's load average is printed with it: on a
shared 2-core machine the timings are the machine's as much as the stack's.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from deploy.harness import ComponentSpec, rss_mib, start_deployment, wait_until
from protocols import keys
from protocols.joints import PARTS
from protocols.rpc import encode_request
from support import campaign, corpus
from support.campaign import Outcome, Reach
from support.faults import flood, flood_queries, repeat
from support.netns import SplitStack, pulled_cable_episode, unavailable

#: Per fault kind, the figures the table shows (median over the episodes) and their label.
LOSS = {
    "SIGKILL arm_ai": [("commands_gap_s", "arm uncommanded {:.2f} s, stood still")],
    "SIGKILL head": [("commands_gap_s", "head uncommanded {:.2f} s, stood still")],
    "SIGSTOP arm_ai": [("commands_gap_s", "arm uncommanded {:.2f} s, stood still")],
    "SIGKILL vision": [("observations_gap_s", "no observation for {:.2f} s")],
    "SIGKILL sim": [("old_vs_new_belief_deg", "robot back at its start pose ({:.0f}° away)")],
    "SIGSTOP sim": [("old_vs_new_belief_deg", "robot back at its start pose ({:.0f}° away)")],
    "SIGKILL recorder": [
        ("lost_s", "{:.2f} s unflushed"),
        ("not_recorded_s", "{:.2f} s unrecorded while restarting"),
    ],
    "SIGKILL router (direct links)": [
        ("states_gap_s", "no traffic to the router's clients for {:.2f} s"),
        ("commands_gap_s", "the arm's commands at most {:.2f} s apart"),
    ],
    "SIGKILL router (routed links)": [("states_gap_s", "no traffic for {:.2f} s")],
    "SIGKILL supervisor": [("orphans", "{:.0f} orphans")],
    "cable pulled 2 s": [
        ("session_expired_after_s", "session expired after {:.2f} s"),
        ("moved_while_cut_deg", "arm moved {:.2f}° (watchdog)"),
    ],
}


def crash_campaign(rounds: int, floods: list[float], flood_s: float) -> list[Outcome]:
    out: list[Outcome] = []
    with tempfile.TemporaryDirectory() as tmp:
        reach = Reach(Path(tmp))
        try:
            for r in range(rounds):
                print(f"-- round {r + 1}/{rounds}", flush=True)
                episodes = [
                    lambda: campaign.kill_controller_episode(reach, "arm_ai", signal.SIGKILL),
                    lambda: campaign.kill_controller_episode(reach, "head", signal.SIGKILL),
                    lambda: campaign.kill_vision_episode(reach),
                    lambda: campaign.kill_robot_episode(reach, signal.SIGKILL),
                    lambda: campaign.kill_recorder_episode(reach),
                    lambda: campaign.kill_router_episode(reach),
                    lambda: campaign.kill_controller_episode(reach, "arm_ai", signal.SIGSTOP),
                    lambda: campaign.kill_robot_episode(reach, signal.SIGSTOP),
                ]
                for episode in episodes:
                    out.append(report(episode()))
                    reach.wait_moving()
            for mb in floods:
                out.append(report(campaign.overload_episode(reach, mb, flood_s)))
            out.append(report(campaign.kill_supervisor_episode(reach)))
        finally:
            reach.close()
    return out


#: The robot server and vision, never restarted: a rejection that kills one shows.
BAD_INPUT_COMPONENTS = [ComponentSpec("sim", "sim"), ComponentSpec("vision", "vision")]


def bad_input_campaign(per_key: int) -> list[Outcome]:
    """``per_key`` malformed messages on every key the robot server and vision read."""
    traffic = {
        keys.command(corpus.ROBOT, p, corpus.FUZZ_SOURCE): corpus.command_corpus(p) for p in PARTS
    }
    traffic |= {keys.camera(corpus.ROBOT, e): corpus.image_corpus() for e in ("left", "right")}
    traffic |= {keys.state(corpus.ROBOT, p): corpus.state_corpus(p) for p in ("head", "torso")}
    payloads = {k: repeat(c, per_key) for k, c in traffic.items()}
    requests = {
        keys.part_rpc(corpus.ROBOT, p): corpus.bad_requests(corpus.PART_REQUESTS) for p in PARTS
    }
    requests[keys.world_rpc(corpus.ROBOT)] = corpus.bad_requests(corpus.WORLD_REQUESTS)
    requests["vision/rpc"] = corpus.bad_requests([])
    n_requests = max(1, per_key // 10)
    queries = {k: (r * n_requests)[:n_requests] for k, r in requests.items()}
    outcome = Outcome(f"malformed messages ({per_key} a key) and requests ({n_requests} a key)")
    with tempfile.TemporaryDirectory() as tmp:
        d = start_deployment(
            Path(tmp), "badinput", BAD_INPUT_COMPONENTS, defaults={"restart": "never"}
        )
        try:
            d.wait_up(180)
            bus = d.bus()
            pids = {u["name"]: u["pid"] for u in d.status()["units"]}
            # A first flood to warm up (zenoh's buffers, the allocator), then the measured one.
            flood(bus.session, payloads)
            flood_queries(bus.session, queries)
            time.sleep(1.0)
            before = {n: rss_mib(p) for n, p in pids.items()}
            start = time.monotonic()
            rate = flood(bus.session, payloads)
            replies = flood_queries(bus.session, queries)
            outcome.figures["messages_per_s"] = rate
            outcome.figures["sent"] = 2 * sum(len(p) for p in payloads.values())
            outcome.figures["requests"] = 2 * sum(len(q) for q in queries.values())

            def counted() -> bool:
                got: dict[str, int] = {}
                for part in PARTS:
                    info = bus.call(
                        keys.part_rpc(corpus.ROBOT, part), encode_request("info", log=0)
                    )
                    got |= info["rejections"]
                got |= bus.call(keys.world_rpc(corpus.ROBOT), encode_request("info"))["rejections"]
                got |= bus.call("vision/rpc", encode_request("info"))["rejected"]
                return sum(got.values()) == outcome.figures["sent"] + outcome.figures["requests"]

            try:
                wait_until("every rejection counted", counted, 120, 1.0)
            except TimeoutError as exc:
                outcome.problems.append(str(exc))
            outcome.recovery_s = time.monotonic() - start
            internal = sum(
                1
                for answers in replies.values()
                for a in answers
                if "internal" in str(a.get("error"))
            )
            outcome.check(internal == 0, f"{internal} internal errors")
            status = d.status()
            outcome.check(
                all(
                    u["pid"] == pids[u["name"]] and u["state"] == "running" for u in status["units"]
                ),
                "a process ended",
            )
            time.sleep(1.0)
            for name, pid in pids.items():
                outcome.figures[f"{name}_rss_growth_mib"] = rss_mib(pid) - before[name]
        finally:
            d.close()
    return [report(outcome)]


def cable_campaign(cuts: int) -> list[Outcome]:
    why = unavailable()
    if why:
        print(f"network faults skipped: {why}")
        return []
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        split = SplitStack(Path(tmp))
        try:
            for _ in range(cuts):
                out.append(report(pulled_cable_episode(split, 2.0)))
                time.sleep(2.0)
        finally:
            split.close()
    return out


def report(outcome: Outcome) -> Outcome:
    figures = ", ".join(f"{k} {v:.3g}" for k, v in outcome.figures.items())
    recovered = "—" if outcome.recovery_s is None else f"{outcome.recovery_s:.2f} s"
    verdict = "ok" if outcome.ok else f"FAILED {outcome.problems}"
    print(f"{outcome.fault}: {verdict}; recovery {recovered}; {figures}", flush=True)
    return outcome


def table(outcomes: list[Outcome]) -> str:
    by_fault: dict[str, list[Outcome]] = defaultdict(list)
    for o in outcomes:
        by_fault[o.fault].append(o)
    rows = [
        "| fault | tried | every check held | recovery s (median / max) | lost |",
        "|---|---|---|---|---|",
    ]
    for fault, group in by_fault.items():
        times = [o.recovery_s for o in group if o.recovery_s is not None]
        recovery = f"{statistics.median(times):.2f} / {max(times):.2f}" if times else "—"
        lost = []
        for key, label in LOSS.get(fault, []):
            values = [o.figures[key] for o in group if key in o.figures]
            if values:
                lost.append(label.format(statistics.median(values)))
        if fault.startswith("malformed"):
            f = group[0].figures
            growth = max(v for k, v in f.items() if k.endswith("_rss_growth_mib"))
            lost.append(
                f"{f['sent']:.0f} messages, {f['requests']:.0f} requests, each counted; "
                f"RSS +{growth:.0f} MiB at most on the second flood"
            )
        if fault.startswith("flood"):
            f = [o.figures for o in group]
            lost.append(
                f"states lost {sum(x.get('flood_state_seq_gaps', 0) for x in f):.0f}; "
                f"commands {statistics.median(x.get('flood_command_hz', 0) for x in f):.0f} Hz "
                f"(unflooded {statistics.median(x.get('quiet_command_hz', 0) for x in f):.0f})"
            )
        held = sum(o.ok for o in group)
        rows.append(f"| {fault} | {len(group)} | {held} | {recovery} | {'; '.join(lost)} |")
    return "\n".join(rows)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--flood-mb", default="50,100", help="flood rates, MB/s (comma list)")
    parser.add_argument("--flood-s", type=float, default=10.0)
    parser.add_argument("--bad-input", type=int, default=5000, help="malformed messages a key")
    parser.add_argument("--cuts", type=int, default=3)
    args = parser.parse_args()
    floods = [float(x) for x in args.flood_mb.split(",") if x]
    started = time.monotonic()
    outcomes = crash_campaign(args.rounds, floods, args.flood_s)
    outcomes += bad_input_campaign(args.bad_input)
    outcomes += cable_campaign(args.cuts)
    print(f"\n{len(outcomes)} episodes in {time.monotonic() - started:.0f} s, "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores\n")  # fmt: skip
    print(table(outcomes))
    return 0 if all(o.ok for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
