"""Whole-deployment figures: the real-time factor the reach deployment holds while reaching,
dropped images, the controllers' cycle rate, end-to-end and per-hop latency from an image's
render to the resulting command applied by the robot, and a bare zenoh ping-pong beside it.

    MUJOCO_GL=egl .venv/bin/python -m benchmarks.deployment_bench [--seconds 25] [--only 1,max]

Runs ``deploy/reach.toml``'s components (router, sim, vision, head, active inference arm,
recorder) under ``aicub up`` on a free port (``experiments.stack.RunningStack``), parks the
object beyond the paper's prism (the head looks at it) and sends the arm to a vertex of the
prism (floor raised to 10 cm) every ``--hold`` seconds of sim time, so the arm keeps moving.
A test-side session stamps every message it receives with ``time.monotonic()``
(CLOCK_MONOTONIC: one clock for every process on the host). Over ``--seconds`` of wall time:

- **real-time factor**: sim seconds of the world truth's ``t`` per wall second;
- **dropped images**: gaps in each camera's ``seq`` at the test side, images the recorder
  wrote against those rendered and its own drops, image pairs vision observed, the server's
  own drops;
- **controller cycles** per sim second, from their Belief messages (target 50);
- **latency**, per observation of the hand: render → left, right image received →
  observation received → the first control tick after it (its torso and arm states received)
  → that tick's right arm command received → the robot applying it. The robot's board logs
  the sim time at which it obeyed each command (part rpc ``info`` with ``log``), with no seq:
  the k-th last entry is the command of seq obeyed − k (the arm is the only source, every
  command obeyed, none lost). Render and apply instants are sim times; they become wall
  times by interpolating the receive times of the 100 Hz world truth stamped around them
  (the physics thread renders, applies and puts messages on the bus in step order), less
  the bare bus's median one-way time: good to the truth's own delivery jitter (a few ms on
  a loaded machine). Apply − render in sim time needs no mapping.
- **bare bus**: two more client sessions in processes of their own ping-pong 64 bytes at
  100 Hz through the same router during the run (this script with ``--ping``/``--pong``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

import zenoh

from deploy.deployment import load, resolve
from deploy.harness import ComponentSpec, cpu_seconds
from experiments.prism import vertices
from experiments.stack import RunningStack
from protocols import keys
from protocols.bus import BusOptions, qos_for
from protocols.messages import (
    Belief,
    Image,
    JointCommand,
    JointState,
    Observation,
    WorldTruth,
)
from protocols.rpc import encode_request

ROBOT = keys.DEFAULT_ROBOT
ARM, HEAD = "arm_ai", "head"  # reach.toml's controller names (their sources and belief keys)
#: Beyond the prism's far face: the head looks there, the prism stays in view.
PARKED_OBJECT = [-0.52, 0.05, 0.125]
#: The paper's prism with its floor raised from 5 to 10 cm: lower, the marker sits on the
#: bottom edge of the image (clipped: no xyz) while the head looks at the parked object.
TARGETS = vertices((-0.325, -0.400, 0.0, 0.10, 0.10, 0.20))
IMAGE_RATE = 30.0  # Hz of sim time (robot_sim.server)
CONTROL_RATE = 50.0  # Hz of sim time (the controllers' period 20 ms)
LOG_ENTRIES = 2000  # the board's whole log of obeyed commands
PING_KEY, PONG_KEY = "bench/ping", "bench/pong"
PING_FORMAT = "<qdd"  # seq, sent (monotonic s), received by the pong (monotonic s)
PING_BYTES = 64


# --- bare zenoh ping-pong (separate processes) ----------------------------------------------


def open_session(endpoint: str) -> zenoh.Session:
    return zenoh.open(BusOptions(connect=[endpoint]).zenoh_config())


def pong(endpoint: str) -> int:
    """Echo every ping with the receive time filled in, until SIGTERM."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = open_session(endpoint)
    try:
        publisher = session.declare_publisher(PONG_KEY, **qos_for(PONG_KEY))

        def echo(sample: zenoh.Sample) -> None:
            now = time.monotonic()
            payload = sample.payload.to_bytes()
            seq, sent, _ = struct.unpack_from(PING_FORMAT, payload)
            publisher.put(struct.pack(PING_FORMAT, seq, sent, now).ljust(PING_BYTES, b"\0"))

        session.declare_subscriber(PING_KEY, echo)
        print("ready", flush=True)
        stop.wait()
    finally:
        session.close()
    return 0


def ping(endpoint: str, seconds: float, rate: float = 100.0) -> int:
    """Ping at ``rate`` Hz for ``seconds``; print JSON lists of the RTT and forward one-way
    times (s) and the count of pings without a reply."""
    replies: list[tuple[float, float]] = []
    session = open_session(endpoint)
    try:

        def on_pong(sample: zenoh.Sample) -> None:
            now = time.monotonic()
            _, sent, received = struct.unpack_from(PING_FORMAT, sample.payload.to_bytes())
            replies.append((now - sent, received - sent))

        session.declare_subscriber(PONG_KEY, on_pong)
        publisher = session.declare_publisher(PING_KEY, **qos_for(PING_KEY))
        time.sleep(0.5)  # the router learns both subscribers
        sent = 0
        start = time.monotonic()
        while (now := time.monotonic()) < start + seconds:
            publisher.put(struct.pack(PING_FORMAT, sent, now, 0.0).ljust(PING_BYTES, b"\0"))
            sent += 1
            time.sleep(max(0.0, start + sent / rate - time.monotonic()))
        time.sleep(0.2)
        rtt = [r for r, _ in replies]
        print(json.dumps({"rtt": rtt, "forward": [f for _, f in replies], "lost": sent - len(rtt)}))
    finally:
        session.close()
    return 0


class PingPong:
    """The pong and ping processes of one run; :meth:`result` waits for the ping's figures."""

    def __init__(self, endpoint: str, seconds: float) -> None:
        script = [sys.executable, "-m", "benchmarks.deployment_bench"]
        self.pong = subprocess.Popen(
            [*script, "--pong", endpoint], stdout=subprocess.PIPE, text=True
        )
        self.pong.stdout.readline()  # "ready": its subscriber is declared
        self.ping = subprocess.Popen(
            [*script, "--ping", endpoint, "--seconds", str(seconds)],
            stdout=subprocess.PIPE,
            text=True,
        )

    def result(self) -> dict[str, Any]:
        out, _ = self.ping.communicate(timeout=120)
        return json.loads(out)

    def close(self) -> None:
        for proc in (self.ping, self.pong):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()


# --- the test-side subscriber ---------------------------------------------------------------


@dataclass
class Received:
    """Every message of interest with its receive time w (monotonic s), as tuples."""

    images: dict[str, list[tuple[float, float, int]]] = field(default_factory=dict)  # w, t, seq
    hand: list[tuple[float, float, bool]] = field(default_factory=list)  # w, t, xyz seen
    states: dict[str, dict[float, float]] = field(default_factory=dict)  # part → t → w
    commands: list[tuple[float, float, int]] = field(default_factory=list)  # w, t, seq
    truth: list[tuple[float, float, tuple[float, ...]]] = field(default_factory=list)
    beliefs: dict[str, list[float]] = field(default_factory=dict)  # controller → t


def stamp(decode: Callable[[bytes], Any], keep: Callable[[float, Any], None]):
    """A raw zenoh callback: the receive time first, then decoding."""

    def on_sample(sample: zenoh.Sample) -> None:
        now = time.monotonic()
        keep(now, decode(sample.payload.to_bytes()))

    return on_sample


def listen(stack: RunningStack) -> Received:
    got = Received()
    bus = stack.bus()
    assert bus is not None
    for eye in ("left", "right"):
        images = got.images.setdefault(eye, [])
        bus.subscribe_raw(
            keys.camera(ROBOT, eye),
            stamp(Image.decode, lambda w, m, i=images: i.append((w, m.t, m.seq))),
        )
    bus.subscribe_raw(
        keys.VISION_HAND,
        stamp(Observation.decode, lambda w, m: got.hand.append((w, m.t, m.xyz is not None))),
    )
    for part in ("torso", "right_arm"):
        states = got.states.setdefault(part, {})
        bus.subscribe_raw(
            keys.state(ROBOT, part),
            stamp(JointState.decode, lambda w, m, s=states: s.__setitem__(key_of(m.t), w)),
        )

    def on_command(w: float, m: JointCommand) -> None:
        if m.source == ARM:
            got.commands.append((w, m.t, m.seq))

    bus.subscribe_raw(keys.commands(ROBOT, "right_arm"), stamp(JointCommand.decode, on_command))
    bus.subscribe_raw(
        keys.world_truth(ROBOT),
        stamp(WorldTruth.decode, lambda w, m: got.truth.append((w, m.t, tuple(m.hand_right)))),
    )
    for name in (ARM, HEAD):
        times = got.beliefs.setdefault(name, [])
        bus.subscribe_raw(
            keys.belief(name), stamp(Belief.decode, lambda _w, m, ts=times: ts.append(m.t))
        )
    return got


def key_of(t: float) -> float:
    """Sim times of one instant as a dict key (states and commands carry the same float)."""
    return round(t, 6)


# --- the run ------------------------------------------------------------------------------


def reach_components(rtf: str) -> list[ComponentSpec]:
    """deploy/reach.toml's components, the sim at ``rtf``."""
    specs = []
    for c in load(resolve("reach")).components:
        args = list(c.args)
        if c.command == "sim":
            args = ["--rtf", rtf, *strip_option(args, "--rtf")]
        specs.append(
            ComponentSpec(
                c.name,
                c.command,
                args,
                controls=list(c.controls),
                controller=c.controller,
                autostart=c.autostart,
                depends_on=list(c.depends_on),
                settings={"restart": c.restart.mode},
            )
        )
    return specs


def strip_option(args: list[str], option: str) -> list[str]:
    """``args`` without ``option`` and its value."""
    out, skip = [], False
    for a in args:
        if skip:
            skip = False
        elif a == option:
            skip = True
        else:
            out.append(a)
    return out


@dataclass
class Snapshot:
    """The components' own counters at one instant."""

    wall: float
    sim_t: float
    world: dict[str, Any]
    vision: dict[str, Any]
    recorder: dict[str, Any]
    cpu: dict[str, float]


def snapshot(stack: RunningStack, got: Received, pids: dict[str, int]) -> Snapshot:
    bus = stack.bus()
    assert bus is not None
    cpu = {}
    for name, pid in pids.items():
        with contextlib.suppress(OSError):  # a process that has just exited
            cpu[name] = cpu_seconds(pid)
    return Snapshot(
        wall=time.monotonic(),
        sim_t=got.truth[-1][1] if got.truth else 0.0,
        world=stack.world("info"),
        vision=bus.call("vision/rpc", encode_request("info"), timeout=5.0),
        recorder=stack.recorder_status(),
        cpu=cpu,
    )


@dataclass
class Run:
    rtf: str
    got: Received
    before: Snapshot
    after: Snapshot
    board: dict[str, Any]
    ping: dict[str, Any]
    load: tuple[float, float]


def run(rtf: str, seconds: float, hold: float, warmup: float) -> Run:
    load0 = os.getloadavg()[0]
    with (
        tempfile.TemporaryDirectory() as tmp,
        RunningStack("bench", reach_components(rtf), Path(tmp), "bench") as stack,
    ):
        stack.world("set_object", position=PARKED_OBJECT)
        got = listen(stack)
        status = stack.supervisor("status")
        pids = {u["name"]: u["pid"] for u in status["units"] if u["pid"]}
        pings = PingPong(stack.endpoint, seconds + warmup)
        pids.update(ping=pings.ping.pid, pong=pings.pong.pid, bench=os.getpid())
        try:
            start = time.monotonic()
            sent_t, k = -np.inf, 0
            before = None
            while time.monotonic() < start + warmup + seconds:
                now_t = got.truth[-1][1] if got.truth else 0.0
                if now_t >= sent_t + hold:
                    stack.target(ARM, now_t, "3d", TARGETS[k % len(TARGETS)])
                    sent_t, k = now_t, k + 1
                if before is None and time.monotonic() >= start + warmup:
                    before = snapshot(stack, got, pids)
                time.sleep(0.05)
            after = snapshot(stack, got, pids)
            board = stack.part("right_arm", "info", log=LOG_ENTRIES)
            ping_result = pings.result()
        finally:
            pings.close()
    assert before is not None
    return Run(rtf, got, before, after, board, ping_result, (load0, os.getloadavg()[0]))


# --- analysis (pure) ----------------------------------------------------------------------


def ms(values) -> str:
    """'median / p99 (n)' of seconds, in ms."""
    a = 1000.0 * np.asarray(values, dtype=float)
    if a.size == 0:
        return "—"
    return f"{np.median(a):6.2f} / {np.percentile(a, 99):6.2f} ms (n {a.size})"


def in_window(t: float, window: tuple[float, float]) -> bool:
    return window[0] <= t <= window[1]


class SimClock:
    """Sim time → wall time: the receive times of the world truth (100 Hz) interpolated at t,
    less the bus's median one-way time (see the module docstring)."""

    def __init__(self, truth: list[tuple[float, float, Any]], bus_delay: float) -> None:
        self.t = np.array([t for _, t, _ in truth])
        self.w = np.array([w for w, _, _ in truth]) - bus_delay

    def wall(self, t: float) -> float:
        return float(np.interp(t, self.t, self.w))


def applied_times(board: dict[str, Any]) -> dict[int, float]:
    """Command seq of ``ARM`` → sim time the board obeyed it (see the module docstring)."""
    log = [t for t, source in board["obeyed_log"] if source == ARM]
    last = board["obeyed"].get(ARM, 0) + board["ignored"].get(ARM, 0)
    return {last - k: t for k, t in enumerate(reversed(log))}


@dataclass
class Chain:
    """One hand observation's path, each instant in monotonic wall seconds (sim s for *_t)."""

    image_t: float
    render: float
    left: float
    right: float
    observation: float
    tick: float
    command: float
    applied: float
    applied_t: float
    tick_t: float


def chains(run: Run, window: tuple[float, float], clock: SimClock) -> tuple[list, int]:
    """The chain of every hand observation (xyz seen) in the window that a tick used, and
    how many a newer observation replaced before any tick. A tick used the latest observation
    the test side had received before the tick's states: the arm receives both through the
    same router at about the same instants."""
    got = run.got
    left, right = ({key_of(t): w for w, t, _ in got.images[eye]} for eye in ("left", "right"))
    paired = left.keys() & right.keys()
    applied = applied_times(run.board)
    ticks = []  # (states received, command received, tick t, seq)
    for w, t, seq in sorted(got.commands, key=lambda c: c[2]):
        ready = [got.states[p].get(key_of(t)) for p in ("torso", "right_arm")]
        if None not in ready:
            ticks.append((max(ready), w, t, seq))
    ticks.sort()
    ready_times = [r for r, *_ in ticks]
    hand = sorted(got.hand)
    out, replaced = [], 0
    for i, (w_obs, t, seen) in enumerate(hand):
        if not seen or not in_window(t, window) or key_of(t) not in paired:
            continue
        j = int(np.searchsorted(ready_times, w_obs, side="right"))
        if j == len(ticks):
            continue
        ready, w_cmd, t_cmd, seq = ticks[j]
        if i + 1 < len(hand) and hand[i + 1][0] < ready:
            replaced += 1
            continue
        if seq not in applied:
            continue
        t_app = applied[seq]
        out.append(
            Chain(
                image_t=t,
                render=clock.wall(t),
                left=left[key_of(t)],
                right=right[key_of(t)],
                observation=w_obs,
                tick=ready,
                command=w_cmd,
                applied=clock.wall(t_app),
                applied_t=t_app,
                tick_t=t_cmd,
            )
        )
    return out, replaced


def gaps(seqs: list[int]) -> tuple[int, int]:
    """(missing, longest run missing) in a sequence of consecutive integers."""
    s = sorted(set(seqs))
    steps = np.diff(s) - 1 if len(s) > 1 else np.zeros(0, dtype=int)
    return int(steps.sum()), int(steps.max(initial=0))


def delta(after: dict, before: dict, key: str) -> int:
    return int(after.get(key, 0)) - int(before.get(key, 0))


def report(r: Run) -> None:
    got, b, a = r.got, r.before, r.after
    window = (b.sim_t, a.sim_t)
    span_t, span_w = a.sim_t - b.sim_t, a.wall - b.wall
    print(
        f"\n== reach deployment, sim --rtf {r.rtf}: {span_w:.1f} s of wall time, "
        f"load average {r.load[0]:.1f} → {r.load[1]:.1f} on {os.cpu_count()} cores"
    )
    truth = [(w, t, p) for w, t, p in got.truth if in_window(t, window)]
    (w0, t0, _), (w1, t1, _) = truth[0], truth[-1]
    hand = np.array([p for _, _, p in truth])
    hand_path = float(np.linalg.norm(np.diff(hand, axis=0), axis=1).sum())
    resets = a.world["pacer_resets"] - b.world["pacer_resets"]
    print(
        f"real-time factor {(t1 - t0) / (w1 - w0):.3f} (sim's own over its last 2 s: "
        f"{a.world['rtf_achieved']:.3f}); pacer resets {resets}; the hand moved "
        f"{100 * hand_path:.0f} cm along its path"
    )
    frames = int(np.floor(a.sim_t * IMAGE_RATE) - np.floor(b.sim_t * IMAGE_RATE))
    missing = {
        eye: gaps([s for _, t, s in images if in_window(t, window)])
        for eye, images in got.images.items()
    }
    counts_a, counts_b = a.recorder.get("counts", {}), b.recorder.get("counts", {})
    recorded = {
        eye: delta(counts_a, counts_b, keys.camera(ROBOT, eye)) for eye in ("left", "right")
    }
    observed = len({key_of(t) for _, t, _ in got.hand if in_window(t, window)})
    counters = ("dropped_busy", "stale_images", "unmatched_images")
    vision = {k: delta(a.vision, b.vision, k) for k in counters}
    print(
        f"images: {frames} rendered per eye; the test side missed "
        + ", ".join(f"{eye} {n} (longest gap {g})" for eye, (n, g) in missing.items())
        + f"; recorder wrote left {recorded['left']}, right {recorded['right']} (it lags; "
        f"its queue dropped {delta(a.recorder, b.recorder, 'dropped')} messages); vision "
        f"observed {observed} pairs (dropped while busy {vision['dropped_busy']}, stale "
        f"{vision['stale_images']}, unmatched {vision['unmatched_images']}); server outbox "
        f"drops {a.world['dropped_messages'] - b.world['dropped_messages']}"
    )
    rates = {
        name: sum(in_window(t, window) for t in ts) / span_t for name, ts in got.beliefs.items()
    }
    print(
        f"controller cycles per sim second (target {CONTROL_RATE:.0f}): "
        + ", ".join(f"{name} {rate:.1f}" for name, rate in rates.items())
    )
    cpu = {n: (a.cpu[n] - b.cpu.get(n, a.cpu[n])) / span_w for n in a.cpu}
    print(
        "CPU, share of one core: "
        + ", ".join(f"{n} {100 * c:.0f}%" for n, c in sorted(cpu.items(), key=lambda x: -x[1]))
        + f" (total {100 * sum(cpu.values()):.0f}% of 200%)"
    )
    vision_latency = a.vision.get("latency_ms")
    if vision_latency:
        print(
            f"vision's own pair arrival → observations published: median "
            f"{vision_latency['median']:.2f} ms, p95 {vision_latency['p95']:.2f} ms"
        )

    forward, rtt = np.array(r.ping["forward"]), np.array(r.ping["rtt"])
    print(
        f"bare zenoh ping-pong, 64 B at 100 Hz, 2 client processes via the router: one-way "
        f"(RTT/2) {ms(rtt / 2)}; from the stamps {ms(forward)}; lost {r.ping['lost']}"
    )
    clock = SimClock(truth, float(np.median(forward)) if forward.size else 0.0)
    c, replaced = chains(r, window, clock)
    impossible = sum(x.applied_t < x.tick_t for x in c)
    print(
        f"latency over {len(c)} hand observations seen in 3-D ({replaced} replaced by a newer "
        f"one before a tick{f'; {impossible} MISMATCHED commands' if impossible else ''}), "
        f"median / p99:"
    )
    hops = {
        "render → left image received": [x.left - x.render for x in c],
        "left image → right image received": [x.right - x.left for x in c],
        "right image → observation received": [x.observation - x.right for x in c],
        "observation → tick (its states received)": [x.tick - x.observation for x in c],
        "tick → command received": [x.command - x.tick for x in c],
        "command received → applied": [x.applied - x.command for x in c],
        "render → applied, wall time": [x.applied - x.render for x in c],
        "render → applied, sim time": [x.applied_t - x.image_t for x in c],
        "tick → applied, sim time": [x.applied_t - x.tick_t for x in c],
    }
    for label, values in hops.items():
        print(f"  {label:<41} {ms(values)}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=25.0, help="wall seconds measured")
    parser.add_argument("--warmup", type=float, default=5.0, help="wall seconds before that")
    parser.add_argument("--hold", type=float, default=5.0, help="sim seconds per target")
    parser.add_argument("--only", default="1,max", help="sim real-time factors to run")
    parser.add_argument("--ping", metavar="ENDPOINT", help=argparse.SUPPRESS)
    parser.add_argument("--pong", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.pong:
        return pong(args.pong)
    if args.ping:
        return ping(args.ping, args.seconds)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))  # unwind: stop the deployment
    for rtf in args.only.split(","):
        report(run(rtf, args.seconds, args.hold, args.warmup))
    return 0


if __name__ == "__main__":
    sys.exit(main())
