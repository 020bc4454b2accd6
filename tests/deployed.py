"""``aicub up`` as a real process for tests, with a test-side bus to ask its supervisor."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from deploy import control
from protocols import keys
from protocols.bus import Bus, BusOptions
from protocols.rpc import encode_request
from tests.processes import ROOT, free_port


def running(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie waiting to be reaped counts as gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


class Deployed:
    """Runs ``aicub up FILE --listen <free port>``; ``close`` leaves nothing running."""

    def __init__(
        self,
        tmp_path: Path,
        toml: str,
        name: str = "test",
        env: dict | None = None,
        scheme: str = "tcp",
        login: dict | None = None,
        port: int | None = None,
    ):
        """``login``: BusOptions fields of the test's own session (user, password, TLS CA)."""
        self.port = port or free_port()
        self.endpoint = f"{scheme}/127.0.0.1:{self.port}"
        self.path = tmp_path / f"{name}.toml"
        self.path.write_text(toml)
        self.deployment = tomllib.loads(toml).get("name", name)
        self.output = tmp_path / f"{name}.out"
        self.runs = tmp_path / "runs"
        self.run_dir = self.runs / name
        argv = [sys.executable, "-m", "deploy.cli", "up", str(self.path)]
        argv += ["--listen", self.endpoint, "--runs-dir", str(self.runs), "--run-id", name]
        self.proc = subprocess.Popen(
            argv,
            cwd=ROOT,
            stdout=self.output.open("wb"),
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), **(env or {})},
        )
        self.seen_pids: set[int] = {self.proc.pid}
        self.login = login or {}
        self._bus: Bus | None = None

    def log(self) -> str:
        return self.output.read_text(errors="replace")

    def bus(self, timeout: float = 60.0) -> Bus:
        """The test's session (opened once the router is up; fails if ``aicub up`` exits)."""
        deadline = time.monotonic() + timeout
        while self._bus is None:
            if self.proc.poll() is not None:
                raise AssertionError(f"aicub up exited ({self.proc.returncode}):\n{self.log()}")
            try:
                options = BusOptions(connect=[self.endpoint], **self.login)
                self._bus = control.connect(options, timeout_s=2.0)
            except SystemExit:
                if time.monotonic() > deadline:
                    raise
        return self._bus

    def cli(self, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
        """Run ``aicub ARGS --connect <router>`` and capture its output."""
        argv = [sys.executable, "-m", "deploy.cli", *args, "--connect", self.endpoint]
        return subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=timeout)

    def status(self) -> dict[str, Any] | None:
        answers = control.request(self.bus(), "status", self.deployment, timeout=2.0)
        if not answers:
            return None
        status = answers[0]
        self.seen_pids |= {u["pid"] for u in status["units"] if u["pid"]}
        return status

    def unit(self, name: str) -> dict[str, Any]:
        status = self.status()
        assert status is not None, f"supervisor does not answer:\n{self.log()[-3000:]}"
        return next(u for u in status["units"] if u["name"] == name)

    def wait_for(
        self, what: str, done: Callable[[dict[str, Any]], bool], timeout: float = 90.0
    ) -> dict[str, Any]:
        """Poll the status until ``done(status)``; fails naming ``what`` and the output."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"aicub up exited ({self.proc.returncode}):\n{self.log()}")
            status = self.status()
            if status is not None and done(status):
                return status
            time.sleep(0.2)
        raise AssertionError(f"timed out waiting for {what}:\n{self.log()[-6000:]}")

    def wait_up(self, timeout: float = 120.0) -> dict[str, Any]:
        """Wait until start-up is over (every autostarted component live or failed)."""
        return self.wait_for("start-up", lambda s: s["busy"] is None, timeout)

    def states(self, status: dict[str, Any]) -> dict[str, str]:
        return {u["name"]: u["state"] for u in status["units"]}

    def close_bus(self) -> None:
        if self._bus is not None:
            self._bus.close()
            self._bus = None

    def close(self) -> None:
        self.close_bus()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        for pid in self.seen_pids:
            if running(pid):
                os.kill(pid, signal.SIGKILL)

    def wait_gone(self, pids: set[int], timeout: float = 30.0) -> set[int]:
        """The pids still running after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        left = {p for p in pids if running(p)}
        while left and time.monotonic() < deadline:
            time.sleep(0.1)
            left = {p for p in left if running(p)}
        return left


#: The seconds before a switch whose command intervals count as the old controller's normal ones.
NORMAL_WINDOW_S = 5.0


@dataclass(frozen=True)
class Handover:
    """How one part changed hands, from the robot's log of obeyed commands (arrival sim time,
    source). Times are sim seconds."""

    switch: float  #: the new controller's first obeyed command
    gap: float  #: from the old controller's last obeyed command to ``switch``
    #: The old controller's intervals between its consecutive obeyed commands in the
    #: ``NORMAL_WINDOW_S`` before the switch: its ordinary command jitter (empty if it was not
    #: commanding).
    intervals: list[float]
    late_old: int  #: old commands obeyed after the new one's first

    def bound(self, period: float) -> float:
        """The most the design lets ``gap`` be: the old controller stays obeyed until the new
        one's first command, so the gap is within the old one's own command interval (at most
        its largest normal one, and at least a period) plus the new one's period."""
        return max([period, *self.intervals]) + period


def handover(before: dict, after: dict, old: str, new: str) -> Handover:
    """The handover of one part between two part infos (``before`` taken before the swap)."""
    since = before["obeyed_log"][-1][0]
    log = [e for e in after["obeyed_log"] if e[1] in (old, new) and e[0] >= since]
    first_new = next(i for i, (_, source) in enumerate(log) if source == new)
    late_old = sum(1 for _, source in log[first_new:] if source == old)
    switch = log[first_new][0]
    # The old controller's own run of obeyed commands up to the switch (not across another
    # source's turn, e.g. an earlier swap), within the window.
    steady: list[float] = []
    for t, source in reversed(after["obeyed_log"]):
        if t >= switch:
            continue
        if source != old or t < switch - NORMAL_WINDOW_S:
            break
        steady.insert(0, t)
    intervals = [b - a for a, b in itertools.pairwise(steady)]
    previous = log[first_new - 1][0] if first_new else since
    return Handover(switch, switch - previous, intervals, late_old)


def part_info(d: Deployed, part: str) -> dict:
    return d.bus().call(keys.part_rpc("icubSim", part), encode_request("info"), timeout=5.0)


def obeys(d: Deployed, part: str, source: str, timeout: float = 30.0) -> dict:
    """Wait until the robot's part has obeyed ``source`` for a while; returns the part info."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        info = part_info(d, part)
        recent = [s for _, s in info["obeyed_log"][-20:]]
        if len(recent) == 20 and set(recent) == {source}:
            return info
        time.sleep(0.2)
    raise AssertionError(f"{part} is not obeying {source}: {info['obeyed_log'][-20:]}")
