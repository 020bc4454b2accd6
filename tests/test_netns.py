"""Network faults: the robot server on another "machine" (a network namespace linked by veth),
the router, vision and the controllers on this one; the cable is pulled for 2 s.

While it is out, the controllers get no state and send no command, so the robot's watchdog
stops the arm within 0.1 s; the robot server's zenoh session expires (1 s lease) and it
reconnects by itself when the cable is back; then states flow and the controllers command
the arm again, all without restarting any process. Skipped where namespaces are not allowed.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from protocols import keys
from protocols.bus import Bus, BusOptions
from protocols.rpc import encode_request
from tests.campaign import ROBOT, STILL, SWING, SWING_POINTS, WATCHDOG_SETTLE, Watch
from tests.faults import wait_until
from tests.netns import Netns, unavailable
from tests.processes import ROOT, free_port

pytestmark = pytest.mark.slow

CUT = 2.0  #: s without the cable
LEASE = ["--zenoh-config", "transport/link/tx/lease=1000"]  # as a deployment's lease_ms


@pytest.fixture
def robot_elsewhere(tmp_path):
    why = unavailable()
    if why:
        pytest.skip(why)
    procs: dict[str, subprocess.Popen] = {}
    buses: list[Bus] = []
    with Netns.create("robot") as ns:
        remote, local = free_port(), free_port()

        def start(name: str, args: list[str], inside: bool = False) -> None:
            argv = [sys.executable, "-m", "deploy.cli", *args]
            log = tmp_path / f"{name}.log"
            if inside:
                procs[name] = ns.run(argv, log, ROOT)
            else:
                out = log.open("wb")
                procs[name] = subprocess.Popen(
                    argv, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
                )

        start(
            "router",
            ["router", "--listen", f"tcp/{ns.host}:{remote}", "--listen", f"tcp/127.0.0.1:{local}"],
        )
        wait_until("the router", lambda: _listening("127.0.0.1", local), 20)
        start("sim", ["sim", "--connect", f"tcp/{ns.host}:{remote}", *LEASE], inside=True)
        here = ["--connect", f"tcp/127.0.0.1:{local}", *LEASE]
        start("vision", ["vision", *here])
        start("head", ["head", *here])
        start("arm_ai", ["arm", "--name", "arm_ai", *here])
        bus = Bus(BusOptions(connect=[f"tcp/127.0.0.1:{local}"]))
        buses.append(bus)
        try:
            wanted = {"sim", "vision", "head", "arm_ai"}
            wait_until("every component", lambda: wanted <= set(bus.alive_components()), 120, 0.3)
            yield ns, bus, procs
        finally:
            for b in buses:
                b.close()
            for proc in reversed(procs.values()):
                if proc.poll() is None:
                    os.killpg(proc.pid, signal.SIGTERM)
            for proc in procs.values():
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()


def _listening(host: str, port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex((host, port)) == 0


def test_a_pulled_cable_stops_the_robot_by_watchdog_and_everything_resumes(robot_elsewhere):
    ns, bus, procs = robot_elsewhere
    watch = Watch(bus)
    tokens: list[tuple[float, str]] = []
    bus.session.liveliness().declare_subscriber(
        keys.alive("sim"), lambda sample: tokens.append((time.monotonic(), str(sample.kind)))
    )
    points = [SWING_POINTS[i % 2] for i in range(100)]
    request = encode_request("set_object", waypoints=points, times=[SWING * i for i in range(100)])
    bus.call(keys.world_rpc(ROBOT), request, 5.0)
    arm_key, belief_key = keys.state(ROBOT, "right_arm"), keys.belief("arm_ai")

    def moving() -> bool:
        recent = watch.since(arm_key, time.monotonic() - 1.0)
        return any(np.max(np.abs(s.velocity)) > 3 * STILL for _, s in recent)

    wait_until("the arm to move", moving, 90, 0.2)
    arm_rpc = keys.part_rpc(ROBOT, "right_arm")
    info = bus.call(arm_rpc, encode_request("info", log=0), 5.0)

    cut = time.monotonic()
    ns.cut()
    time.sleep(CUT)
    ns.restore()
    restored = time.monotonic()

    state = wait_until("states again", lambda: watch.first_after(arm_key, restored), 60)
    belief = wait_until("beliefs again", lambda: watch.first_after(belief_key, state[0]), 30)
    wait_until("the robot server live again", lambda: "sim" in bus.alive_components(), 30)
    print(
        f"cable out {CUT:.1f} s: states back {state[0] - restored:.2f} s after it was restored, "
        f"beliefs {belief[0] - restored:.2f} s; the robot's token: "
        + ", ".join(f"{kind} at {w - cut:+.2f} s" for w, kind in tokens)
    )
    # Its session expired during the cut (1 s lease) and it reconnected on its own.
    assert [kind for _, kind in tokens] == ["SampleKind.DELETE", "SampleKind.PUT"]
    assert {name: p.poll() for name, p in procs.items()} == dict.fromkeys(procs), "a process died"

    # The robot's side: no command reached it while the cable was out (sim time may run
    # slower than wall time on a loaded machine: the cut is bracketed by the states' times),
    # its watchdog stopped the arm, and it moved at most the watchdog's worth.
    time.sleep(0.5)
    after = bus.call(arm_rpc, encode_request("info"), 5.0)
    before_cut = watch.last_before(arm_key, cut)[1]
    print(f"sim time ran {state[1].t - before_cut.t:.2f} s from the last state before the cut")
    during = [t for t, s in after["obeyed_log"] if before_cut.t + 0.1 < t < state[1].t]
    assert during == [], "commands obeyed while the cable was out"
    assert after["watchdog_stops"] > info["watchdog_stops"]
    moved = np.max(np.abs(np.subtract(state[1].position, before_cut.position)))
    print(f"the arm moved {np.degrees(moved):.2f}° from the last state before to the first after")
    assert moved <= info["velocity_limit"][0] * WATCHDOG_SETTLE
