"""What access control costs the router: its CPU for a reach deployment's traffic, with and
without the deployment's rules.

    .venv/bin/python -m benchmarks.acl_bench [--seconds 10] [--runs 3]

The router is ``aicub router`` with the zenoh settings the supervisor gives it
(``deploy.security.router_config``) for a deployment shaped as ``deploy/reach.toml`` (sim,
vision, head, arm_ai, a standby arm_ik, recorder, an operator), in three set-ups: no
authentication; users and passwords only; users, passwords and the access control (default
deny, each user's publish, command, serve and token rules). The system's traffic
(``support.synthetic.SystemTraffic``: 1100 messages, ~14 MB per second) is published in real
time by one session per producing component, logged in as that component's user (so that
every message is granted), and received by a session of the recorder's user subscribed to
``**``. Printed: the router's core-seconds per second (utime + stime of its process, all
threads), the median over ``--runs`` runs, and the number of rules and subjects.
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from deploy import deployment, security
from deploy.harness import (
    ROOT,
    ComponentSpec,
    cpu_seconds,
    free_port,
    listening,
    wait_until,
    write_deployment,
)
from protocols.bus import Bus, BusOptions
from protocols.secrets import write_secret_file
from support.synthetic import SystemTraffic

COMPONENTS = [
    ComponentSpec("sim", "sim"),
    ComponentSpec("vision", "vision"),
    ComponentSpec("head", "head", ["--name", "{name}"], controls=["head"]),
    ComponentSpec("arm_ai", "arm", ["--name", "{name}"], controls=["torso", "right_arm"]),
    ComponentSpec(
        "arm_ik", "arm", ["--name", "{name}"], controls=["torso", "right_arm"], autostart=False
    ),
    ComponentSpec("recorder", "record"),
]
USERS = ("supervisor", "sim", "vision", "head", "arm_ai", "arm_ik", "recorder", "op")
SETUPS = ("open", "users", "access control")


def producer(key: str) -> str:
    """The user whose component publishes ``key`` in the reach deployment."""
    if key.startswith("vision/"):
        return "vision"
    if key.startswith("controllers/"):
        return key.split("/")[1]
    if key.endswith("/command"):
        return "head" if "/head/" in key else "arm_ai"
    return "sim"


def router_argv(folder: Path, setup: str, port: int) -> tuple[list[str], dict[str, int]]:
    """The router's command line for ``setup``, and the size of its rule set."""
    argv = [sys.executable, "-m", "deploy.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"]
    if setup == "open":
        return argv, {}
    write_secret_file(folder / "users.txt", "".join(f"{u}:{u}-pw\n" for u in USERS))
    sec: dict = {"users_file": "users.txt"}
    if setup == "access control":
        sec["access_control"] = {"command_publishers": ["arm_ai", "arm_ik", "head"]}
        sec["access_control"]["operators"] = ["op"]
    d = deployment.load(write_deployment(folder / "d.toml", "reach", COMPONENTS, security=sec))
    conf = security.router_config(d)
    for path, value in conf.items():
        argv += ["--zenoh-config", f"{path}={json.dumps(value)}"]
    acl = conf.get("access_control", {})
    return argv, {"rules": len(acl.get("rules", [])), "subjects": len(acl.get("subjects", []))}


def run(setup: str, seconds: float, traffic: SystemTraffic) -> tuple[float, dict[str, int]]:
    """The router's core-seconds per second under the traffic, and its rule set's size."""
    with tempfile.TemporaryDirectory() as tmp:
        port = free_port()
        argv, size = router_argv(Path(tmp), setup, port)
        log = (Path(tmp) / "router.log").open("wb")
        proc = subprocess.Popen(argv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        buses: dict[str, Bus] = {}
        try:
            wait_until("the router", lambda: listening(port), 20.0)

            def login(user: str) -> Bus:
                secured = setup != "open"
                return Bus(
                    BusOptions(
                        connect=[f"tcp/127.0.0.1:{port}"],
                        user=user if secured else None,
                        password=f"{user}-pw" if secured else None,
                    )
                )

            received = [0]
            buses["recorder"] = login("recorder")
            buses["recorder"].session.declare_subscriber(
                "**", lambda _s: received.__setitem__(0, received[0] + 1)
            )
            messages = [(m.t, m.key, m.message.encode()) for m in traffic.messages(seconds)]
            for user in {producer(key) for _, key, _ in messages}:
                buses[user] = login(user)
            time.sleep(0.5)
            t0, cpu0 = time.monotonic(), cpu_seconds(proc.pid)
            for t, key, payload in messages:
                delay = t0 + t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                buses[producer(key)].session.put(key, payload)
            elapsed = time.monotonic() - t0
            used = cpu_seconds(proc.pid) - cpu0
            time.sleep(0.5)
            if received[0] < len(messages):
                raise SystemExit(f"{setup}: {len(messages) - received[0]} messages not delivered")
            return used / elapsed, size
        finally:
            for bus in buses.values():
                bus.close()
            proc.send_signal(signal.SIGINT)
            proc.wait(20)
            log.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    traffic = SystemTraffic()
    figures: dict[str, list[float]] = {s: [] for s in SETUPS}
    sizes: dict[str, dict[str, int]] = {}
    for _ in range(args.runs):  # alternated, so that a busier minute falls on every set-up
        for setup in SETUPS:
            cost, sizes[setup] = run(setup, args.seconds, traffic)
            figures[setup].append(cost)
    print(f"router CPU for the reach deployment's traffic ({args.runs} × {args.seconds:g} s):")
    for setup in SETUPS:
        runs = ", ".join(f"{c:.3f}" for c in figures[setup])
        size = sizes[setup]
        rules = f"  ({size['rules']} rules, {size['subjects']} subjects)" if size else ""
        print(f"  {setup:15s} {statistics.median(figures[setup]):.3f} core  [{runs}]{rules}")


if __name__ == "__main__":
    main()
