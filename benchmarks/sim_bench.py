"""Robot server figures: physics speed, render time, and the real-time factor it achieves.

    MUJOCO_GL=egl .venv/bin/python -m benchmarks.sim_bench [--seconds 6]

1. In-process: physics steps per second of ``Simulation.step`` (the boards, the servo
   references, the object path and ``mj_step``) and of ``mj_step`` alone; render time of one
   eye image at 320×240 and 640×480, wall and CPU (all the process's threads, llvmpipe's
   rasterizers included); msgpack encoding time of one Image message; the server's own loop
   (``SimServer.run`` at ``--rtf 1`` on a stand-in bus that encodes every message and drops
   it), the arm, torso and head commanded in velocity mode at 50 Hz as the reach deployment
   does: its threads' CPU per activity, core-seconds per simulated second.
2. Live: router + ``aicub sim`` as processes, with both cameras at 30 Hz and every state,
   truth and skin message published. ``--rtf max`` at both camera sizes gives the real-time
   factor the server achieves (sim seconds per wall second); ``--rtf 1`` gives its CPU load
   and whether it keeps time (pacer resets: times it fell > 100 ms behind).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from deploy.harness import RouterStack, cpu_seconds
from protocols import keys
from protocols.codec import Message
from protocols.joints import PARTS
from protocols.messages import JointCommand
from protocols.rpc import RpcError, encode_request
from robot_sim.mjcf import CameraSpec
from robot_sim.server import SimServer
from robot_sim.simulation import SimConfig, Simulation


def steps_per_second(sim: Simulation, seconds: float) -> dict[str, float]:
    """Physics steps per wall second: bare ``mj_step``; ``Simulation.step`` with the robot
    holding still; and with the arm and torso boards driven by velocity commands at 50 Hz."""
    arm = JointCommand(
        t=0.0, seq=0, source="bench", mode="velocity", names=["elbow"], values=[0.05]
    )
    torso = JointCommand(
        t=0.0, seq=0, source="bench", mode="velocity", names=["torso_yaw"], values=[0.05]
    )

    def driven() -> None:
        if round(sim.t / sim.dt) % 20 == 0:
            sim.command("right_arm", arm)
            sim.command("torso", torso)
        sim.step()

    cases = {
        "mj_step": lambda: mujoco.mj_step(sim.model, sim.data),
        "holding": sim.step,
        "driven": driven,
    }
    rates = {}
    for name, step in cases.items():
        sim.reset()
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            for _ in range(100):
                step()
            n += 100
        rates[name] = n / (time.perf_counter() - start)
    return rates


def render_ms(size: str, frames: int) -> tuple[float, float, float, float]:
    """(median, p95) ms to render one eye, its mean CPU (ms, the process's: llvmpipe's threads
    finish within the call), and ms to msgpack-encode one Image message."""
    sim = Simulation(SimConfig(camera=CameraSpec.named(size)))
    try:
        sim.render("left")  # creates the GL context
        times, cpu = [], 0.0
        for k in range(frames):
            sim.step()
            start, start_cpu = time.perf_counter(), time.process_time()
            sim.render("left" if k % 2 else "right")
            times.append(time.perf_counter() - start)
            cpu += time.process_time() - start_cpu
        image = sim.image("left", 0)
        start = time.perf_counter()
        for _ in range(20):
            image.encode()
        encode = (time.perf_counter() - start) / 20
        median, p95 = np.median(times), np.percentile(times, 95)
        return 1e3 * float(median), 1e3 * float(p95), 1e3 * cpu / frames, 1e3 * encode
    finally:
        sim.close()


class StandInBus:
    """What :class:`SimServer` needs of a bus in realtime, without zenoh: every message is
    encoded (the publishing thread's own work) and dropped; commands come from
    :meth:`send`."""

    robot = "icubSim"
    ledger = None

    def __init__(self) -> None:
        self.callbacks: dict[str, Any] = {}

    def subscribe(self, key: str, _type: type, callback: Any, validate: Any = None) -> None:
        self.callbacks[key] = callback

    def serve(self, _key: str, _handler: Any) -> None:
        pass

    def publish(self, _key: str, message: Message, _attachment: bytes | None = None) -> None:
        message.encode()

    def send(self, part: str, names: tuple[str, ...], t: float, k: int) -> None:
        values = [0.02 * math.sin(0.1 * k + i) for i in range(len(names))]
        command = JointCommand(
            t=t, seq=k, source="bench", mode="velocity", names=list(names), values=values
        )
        self.callbacks[keys.commands(self.robot, part)](
            f"{self.robot}/{part}/command/bench", command
        )


def loop_cpu(seconds: float) -> dict[str, float]:
    """The server loop's CPU per activity (core-s per sim s) over ``seconds`` of wall time at
    ``--rtf 1``, commanded as the reach deployment: the arm and torso at 50 Hz, the head at
    50 Hz half a period later."""
    bus = StandInBus()
    server = SimServer(bus, Simulation(), 1.0)  # type: ignore[arg-type]
    stop = threading.Event()
    thread = threading.Thread(target=server.run, args=(stop,))
    thread.start()
    try:
        while not bus.callbacks:
            time.sleep(0.01)
        time.sleep(1.0)  # the renderer's start
        t0, cpu0 = server.sim.t, server.cpu_seconds()
        start, k = time.monotonic(), 0
        while time.monotonic() - start < seconds:
            t = server.sim.t
            bus.send("right_arm", PARTS["right_arm"][:4], t, k)
            bus.send("torso", PARTS["torso"], t, k)
            time.sleep(0.01)
            bus.send("head", PARTS["head"], server.sim.t, k)
            time.sleep(0.01)
            k += 1
        sim_s = server.sim.t - t0
        return {a: (s - cpu0.get(a, 0.0)) / sim_s for a, s in server.cpu_seconds().items()}
    finally:
        stop.set()
        thread.join()


def live(rtf: str, size: str, seconds: float) -> dict:
    """Run ``aicub sim`` and read its achieved real-time factor and CPU use."""
    with tempfile.TemporaryDirectory() as logs:
        stack = RouterStack(Path(logs))
        try:
            proc = stack.start("sim", ["sim", "--rtf", rtf, "--camera-size", size])
            stack.wait_alive("sim")
            bus = stack.bus()
            call = lambda: bus.call(keys.world_rpc("icubSim"), encode_request("info"), 5.0)  # noqa: E731
            # The liveliness token comes a moment before the queryables: retry the first call.
            deadline = time.monotonic() + 10.0
            while True:
                try:
                    first = call()
                    break
                except RpcError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.05)
            cpu0, wall0 = cpu_seconds(proc.pid), time.monotonic()
            time.sleep(seconds)
            last, cpu1, wall1 = call(), cpu_seconds(proc.pid), time.monotonic()
            return {
                "rtf": (last["t"] - first["t"]) / (wall1 - wall0),
                "cpu": (cpu1 - cpu0) / (wall1 - wall0),
                "resets": last["pacer_resets"],
                "dropped": last["dropped_messages"],
            }
        finally:
            stack.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=6.0, help="wall time per live run")
    parser.add_argument("--frames", type=int, default=200, help="images per render figure")
    parser.add_argument(
        "--loop-only", action="store_true", help="stop after the in-process figures"
    )
    args = parser.parse_args()

    load = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} cores, load {load:.2f}; mujoco {mujoco.__version__}")
    sim = Simulation()
    try:
        rates = steps_per_second(sim, 2.0)
    finally:
        sim.close()
    print(
        f"physics: {rates['holding']:6.0f} steps/s holding still, {rates['driven']:6.0f} with "
        f"arm + torso commanded at 50 Hz, {rates['mj_step']:6.0f} bare mj_step"
    )
    account = loop_cpu(args.seconds)
    print("server loop in-process, --rtf 1, commanded at 50 Hz: core-s per sim s")
    for activity, figure in account.items():
        print(f"  {activity:<36} {figure:6.3f}")
    rest = sum(f for a, f in account.items() if not a.endswith(("rendering", "waiting")))
    print(f"  {'all but rendering (and waiting)':<36} {rest:6.3f}")
    if args.loop_only:
        return 0
    for size in ("320x240", "640x480"):
        median, p95, cpu, encode = render_ms(size, args.frames)
        print(
            f"render {size}: {median:5.2f} ms/image median, {p95:5.2f} p95, {cpu:5.2f} ms of "
            f"CPU (all threads); Image msgpack encode {encode:5.2f} ms"
        )
    for size in ("320x240", "640x480"):
        r = live("max", size, args.seconds)
        print(
            f"live --rtf max {size}: real-time factor {r['rtf']:5.2f} "
            f"(CPU {100 * r['cpu']:3.0f}% of a core, dropped {r['dropped']})"
        )
    for size in ("320x240", "640x480"):
        r = live("1.0", size, args.seconds)
        print(
            f"live --rtf 1   {size}: real-time factor {r['rtf']:5.3f}, CPU {100 * r['cpu']:3.0f}% "
            f"of a core, pacer resets {r['resets']}, dropped {r['dropped']}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
