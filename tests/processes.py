"""Real subprocesses for integration tests: a router on a free port and components around it."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from protocols.bus import Bus, BusOptions

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Stack:
    """A router plus components started with ``aicub``; every process is ended on close."""

    def __init__(self, log_dir: Path) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self._buses: list[Bus] = []
        self.start("router", ["router", "--listen", self.endpoint], connect=False)
        self._wait_port()

    def _wait_port(self, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.port)) == 0:
                    return
            self.check_alive("router")
            time.sleep(0.05)
        raise TimeoutError("router did not listen")

    def start(
        self,
        name: str,
        args: Sequence[str],
        connect: bool = True,
        env: dict[str, str] | None = None,
    ) -> subprocess.Popen:
        cmd = [sys.executable, "-m", "deploy.cli", *args]
        if connect:
            cmd += ["--connect", self.endpoint]
        log = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 - closed with the process
        proc = subprocess.Popen(
            cmd,
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), **(env or {})},
            start_new_session=True,
        )
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text(errors="replace")

    def check_alive(self, name: str) -> None:
        code = self.procs[name].poll()
        if code is not None:
            raise RuntimeError(f"{name} exited with {code}:\n{self.log(name)[-4000:]}")

    def bus(self) -> Bus:
        bus = Bus(BusOptions(connect=[self.endpoint]))
        self._buses.append(bus)
        return bus

    def wait_alive(self, component: str, timeout: float = 60.0) -> None:
        """Wait for a component's liveliness token (fails early if its process died)."""
        bus = self._buses[0] if self._buses else self.bus()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if component in bus.alive_components(timeout=0.5):
                return
            if component in self.procs:
                self.check_alive(component)
            time.sleep(0.1)
        raise TimeoutError(f"{component} did not come up in {timeout} s")

    def stop(self, name: str, timeout: float = 10.0) -> int | None:
        proc = self.procs.pop(name)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        return proc.returncode

    def close(self) -> None:
        for bus in self._buses:
            bus.close()
        self._buses.clear()
        for name in [n for n in self.procs if n != "router"] + ["router"]:
            if name in self.procs:
                self.stop(name)
