"""A network namespace linked to the test's by a veth pair: another "machine" on a cable;
the robot server on it (:class:`SplitStack`) and the cable pulled (:func:`pulled_cable_episode`).

    with Netns.create("robot") as ns:     # 10.200.<k>.1 here, 10.200.<k>.2 in the namespace
        ns.run([...])                     # a process inside it
        ns.cut(); ...; ns.restore()       # pull the cable out and plug it back

Only the namespace's own addresses (10.200.0.0/16, a block nothing else uses) are touched.
Needs root (``ip netns add``); :func:`unavailable` says why not when it cannot work here.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deploy.harness import ROOT, free_port, wait_until
from protocols import keys
from protocols.bus import Bus, BusOptions
from protocols.rpc import encode_request
from support.campaign import (
    ROBOT,
    STILL,
    SWING,
    SWING_POINTS,
    WATCHDOG_SETTLE,
    Outcome,
    Watch,
    touched,
)


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


def unavailable() -> str | None:
    """Why network namespaces cannot be used here, or None when they can."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"aicub-probe-{os.getpid()}"
    try:
        _ip("netns", "add", probe)
    except (OSError, subprocess.CalledProcessError) as exc:
        detail = getattr(exc, "stderr", "") or str(exc)
        return f"'ip netns add' is not allowed here: {detail.strip()}"
    _ip("netns", "del", probe)
    return None


@dataclass
class Netns:
    """One namespace and its veth link; ``host``/``peer`` are the two ends' addresses."""

    name: str
    host_if: str
    host: str
    peer: str

    @classmethod
    def create(cls, role: str) -> Netns:
        k = os.getpid() % 250 + 1  # one /30 per test process, inside 10.200.0.0/16
        ns = cls(f"aicub-{role}-{os.getpid()}", f"aicub{os.getpid() % 100000}", "", "")
        ns.host, ns.peer = f"10.200.{k}.1", f"10.200.{k}.2"
        peer_if = f"{ns.host_if}p"
        _ip("netns", "add", ns.name)
        try:
            _ip("link", "add", ns.host_if, "type", "veth", "peer", "name", peer_if)
            _ip("link", "set", peer_if, "netns", ns.name)
            _ip("addr", "add", f"{ns.host}/30", "dev", ns.host_if)
            _ip("link", "set", ns.host_if, "up")
            _ip("-n", ns.name, "addr", "add", f"{ns.peer}/30", "dev", peer_if)
            _ip("-n", ns.name, "link", "set", peer_if, "up")
            _ip("-n", ns.name, "link", "set", "lo", "up")
        except BaseException:
            ns.delete()
            raise
        return ns

    def __enter__(self) -> Netns:
        return self

    def __exit__(self, *exc: object) -> None:
        self.delete()

    def run(self, argv: Sequence[str], log: Path, cwd: Path) -> subprocess.Popen:
        """Start ``argv`` inside the namespace (``ip netns exec`` execs it: same pid)."""
        out = open(log, "wb")  # noqa: SIM115 - closed with the process
        return subprocess.Popen(
            ["ip", "netns", "exec", self.name, *argv],
            cwd=cwd,
            stdout=out,
            stderr=subprocess.STDOUT,
            env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
            start_new_session=True,
        )

    def cut(self) -> None:
        """Pull the cable: the host end goes down, packets either way are lost."""
        _ip("link", "set", self.host_if, "down")

    def restore(self) -> None:
        _ip("link", "set", self.host_if, "up")

    def delete(self) -> None:
        """Remove the namespace (its veth end, and with it the pair, goes too)."""
        subprocess.run(["ip", "link", "del", self.host_if], capture_output=True)
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True)


class SplitStack:
    """The robot server inside a :class:`Netns`, the router (listening on the link and on
    loopback), vision and both controllers here; ``bus`` is the test's session (loopback).
    Every process is plain (no supervisor), with the deployments' 1 s lease."""

    LEASE = ("--zenoh-config", "transport/link/tx/lease=1000")

    def __init__(self, log_dir: Path) -> None:
        self.ns = Netns.create("robot")
        self.procs: dict[str, subprocess.Popen] = {}
        self.bus: Bus | None = None
        try:
            remote, local = free_port(), free_port()
            self._start("router", ["router", "--listen", f"tcp/{self.ns.host}:{remote}",
                                   "--listen", f"tcp/127.0.0.1:{local}"], log_dir)  # fmt: skip
            wait_until("the router", lambda: _listening("127.0.0.1", local), 20)
            sim = ["sim", "--connect", f"tcp/{self.ns.host}:{remote}", *self.LEASE]
            self._start("sim", sim, log_dir, inside=True)
            here = ["--connect", f"tcp/127.0.0.1:{local}", *self.LEASE]
            self._start("vision", ["vision", *here], log_dir)
            self._start("head", ["head", *here], log_dir)
            self._start("arm_ai", ["arm", "--name", "arm_ai", *here], log_dir)
            self.bus = Bus(BusOptions(connect=[f"tcp/127.0.0.1:{local}"]))
            wanted = {"sim", "vision", "head", "arm_ai"}
            wait_until("every component", lambda: wanted <= set(self.bus.alive_components()), 120)
        except BaseException:
            self.close()
            raise

    def _start(self, name: str, args: list[str], log_dir: Path, inside: bool = False) -> None:
        argv = [sys.executable, "-m", "deploy.cli", *args]
        log = log_dir / f"{name}.log"
        if inside:
            self.procs[name] = self.ns.run(argv, log, ROOT)
            return
        out = log.open("wb")
        self.procs[name] = subprocess.Popen(
            argv, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )

    def exited(self) -> dict[str, int]:
        """The processes that ended, with their exit codes."""
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def close(self) -> None:
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        for proc in reversed(self.procs.values()):
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in self.procs.values():
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        self.ns.delete()


def _listening(host: str, port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex((host, port)) == 0


#: How old the first state after a cut may be, against the robot's present (s of sim time):
#: the robot server keeps its two newest instants (10 ms apart), and one may be on its way.
STALE_MAX_S = 0.035


def pulled_cable_episode(split: SplitStack, cut: float) -> Outcome:
    """Pull the robot's cable for ``cut`` s while the arm moves, plug it back: no command is
    obeyed meanwhile, the watchdog stops the arm, the robot's session expires and comes back
    by itself, states and beliefs resume, no process ends."""
    assert split.bus is not None
    bus = split.bus
    outcome = Outcome(f"cable pulled {cut:g} s")
    watch = Watch(bus)
    tokens: list[tuple[float, str]] = []
    token_sub = bus.session.liveliness().declare_subscriber(
        keys.alive("sim"), lambda sample: tokens.append((time.monotonic(), str(sample.kind)))
    )
    points = [SWING_POINTS[i % 2] for i in range(100)]
    request = encode_request("set_object", waypoints=points, times=[SWING * i for i in range(100)])
    bus.call(keys.world_rpc(ROBOT), request, 5.0)
    arm_key, belief_key = keys.state(ROBOT, "right_arm"), keys.belief("arm_ai")

    def moving() -> bool:
        recent = watch.since(arm_key, time.monotonic() - 1.0)
        return any(np.max(np.abs(s.velocity)) > STILL for _, s in recent)

    wait_until("the arm to move", moving, 90, 0.2)
    arm_rpc = keys.part_rpc(ROBOT, "right_arm")
    info = bus.call(arm_rpc, encode_request("info", log=0), 5.0)
    pulled = time.monotonic()
    split.ns.cut()
    time.sleep(cut)
    split.ns.restore()
    restored = time.monotonic()
    state = wait_until("states again", lambda: watch.first_after(arm_key, restored), 60)
    belief = wait_until("beliefs again", lambda: watch.first_after(belief_key, state[0]), 30)
    wait_until("the robot server live again", lambda: "sim" in bus.alive_components(), 30)
    outcome.recovery_s = state[0] - restored
    outcome.figures["beliefs_resumed_s"] = belief[0] - restored
    lost = next((w for w, kind in tokens if kind.endswith("DELETE")), None)
    outcome.figures["session_expired_after_s"] = lost - pulled if lost else float("nan")
    kinds = [kind.rsplit(".", 1)[-1] for _, kind in tokens]
    outcome.check(kinds == ["DELETE", "PUT"], f"the robot's token went {kinds}")
    outcome.check(not split.exited(), f"processes ended: {split.exited()}")
    # The robot's side (sim time may run slower than wall time on a loaded machine: the cut is
    # bracketed by the states' times).
    time.sleep(0.5)
    after = bus.call(arm_rpc, encode_request("info"), 5.0)
    before_cut = watch.last_before(arm_key, pulled)[1]
    outcome.figures["sim_time_across_cut_s"] = state[1].t - before_cut.t
    during = [t for t, s in after["obeyed_log"] if before_cut.t + 0.1 < t < state[1].t]
    outcome.check(not during, f"{len(during)} commands obeyed while the cable was out")
    last = watch.last_before(keys.command(ROBOT, "right_arm", "arm_ai"), pulled)
    moving = last is not None and any(last[1].values)  # else there was nothing to stop
    outcome.check(
        after["watchdog_stops"] > info["watchdog_stops"] or not moving, "no watchdog stop"
    )
    # Where the arm stood when the controller took over again: the robot's last state before
    # the first command obeyed after the cut (the first states through are ones it queued
    # while the cable was out, up to a lease old).
    resumed = min(t for t, s in after["obeyed_log"] if t > before_cut.t + 0.1)
    seen_before = [s for _, s in watch.since(arm_key, pulled) if s.t < resumed]
    # (Once in CI none had reached the test's session, and this line raised instead of
    # saying so; the cause is not found yet.)
    outcome.check(
        bool(seen_before),
        f"no state before the first command obeyed after the cut (t = {resumed:.3f} s) reached"
        f" the test; the first through was at t = {state[1].t:.3f} s",
    )
    if not seen_before:
        return outcome
    stood = max(seen_before, key=lambda s: s.t)
    outcome.figures["stale_first_state_s"] = stood.t - state[1].t
    # What the robot had queued while the link was out went, not to the controllers: they
    # resume on states at most two periods older than the robot's present.
    outcome.check(
        stood.t - state[1].t <= STALE_MAX_S,
        f"the first state after the cut was {stood.t - state[1].t:.3f} s old",
    )
    world = bus.call(keys.world_rpc(ROBOT), encode_request("info"), 5.0)
    outcome.figures["stale_dropped"] = world["stale_dropped"]
    moved = float(np.max(np.abs(np.subtract(stood.position, before_cut.position))))
    outcome.figures["moved_while_cut_deg"] = np.degrees(moved)
    limit = info["velocity_limit"][0] * WATCHDOG_SETTLE
    if not touched(watch, pulled - 2.0, before_cut.t, stood.t):  # the object pushes the arm
        outcome.check(moved <= limit, f"the arm moved {np.degrees(moved):.2f}° while cut off")
    token_sub.undeclare()
    return outcome
