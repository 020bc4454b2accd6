"""A deployment brought up through the supervisor for one experiment run, and the bus to drive it.

An experiment writes a deployment file into its output folder (router on a free loopback
port, the components and their arguments), starts ``aicub up`` on it as a subprocess, waits
until the supervisor reports every component live, then drives the world and the controllers
over the bus. Closing stops the supervisor with SIGINT (which stops every component and
finishes the record) and waits for it.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from components.recorder.process import status_key
from deploy.control import request
from protocols import keys
from protocols.bus import Bus, BusOptions
from protocols.messages import ExperimentEvent, Message, Target
from protocols.rpc import RpcError, encode_request

#: How long the whole deployment may take to come up on a loaded 2-core machine.
START_TIMEOUT_S = 120.0


def free_port() -> int:
    """A TCP port on the loopback interface that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class ComponentSpec:
    """One ``[[component]]`` of the generated deployment."""

    name: str
    command: str
    args: list[str] = field(default_factory=list)
    controls: list[str] = field(default_factory=list)
    controller: str | None = None
    autostart: bool = True
    restart: str = "on-failure"
    depends_on: list[str] = field(default_factory=list)

    def table(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "name": self.name,
            "command": self.command,
            "args": self.args,
            "restart": self.restart,
            "autostart": self.autostart,
        }
        if self.controls:
            out["controls"] = self.controls
        if self.controller:
            out["controller"] = self.controller
        if self.depends_on:
            out["depends_on"] = self.depends_on
        return out


def write_deployment(path: Path, name: str, port: int, components: Sequence[ComponentSpec]) -> Path:
    """Write a deployment file (see ``deploy/deployment.py`` for the format)."""
    doc = {
        "name": name,
        "robot": keys.DEFAULT_ROBOT,
        "router": {"listen": [f"tcp/127.0.0.1:{port}"], "lease_ms": 2000},
        "defaults": {"start_timeout_s": 90.0, "max_restarts": 3, "restart_window_s": 60.0},
        "component": [c.table() for c in components],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(tomli_w.dumps(doc))
    return path


class ExperimentError(RuntimeError):
    """An experiment that could not run; the message says which part failed."""


class RunningStack:
    """A deployment under ``aicub up``; use as a context manager."""

    def __init__(
        self,
        name: str,
        components: Sequence[ComponentSpec],
        out_dir: Path,
        run_id: str,
        quiet: bool = True,
    ) -> None:
        self.name = name
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.out_dir = out_dir
        self.run_dir = out_dir / run_id
        deployment = write_deployment(out_dir / f"{run_id}.toml", name, self.port, components)
        argv = [
            sys.executable,
            "-m",
            "deploy.cli",
            "up",
            str(deployment),
            "--runs-dir",
            str(out_dir),
            "--run-id",
            run_id,
        ]
        if quiet:
            argv.append("--quiet")
        self._console = open(out_dir / f"{run_id}.console.log", "wb")  # noqa: SIM115
        self.proc = subprocess.Popen(
            argv,
            stdout=self._console,
            stderr=subprocess.STDOUT,
            env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
            start_new_session=True,
        )
        self.bus: Bus | None = None
        self._seq = 0
        #: Messages this stack published, per key (to check that the recorder has them all).
        self.published: dict[str, int] = {}

    # --- lifecycle -------------------------------------------------------------------------

    def __enter__(self) -> RunningStack:
        try:
            self.wait_up()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def wait_up(self, timeout: float = START_TIMEOUT_S) -> None:
        """Wait until the supervisor reports every autostarted component running."""
        self.bus = Bus(BusOptions(connect=[self.endpoint]))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise ExperimentError(f"the deployment did not start:\n{self.console_tail()}")
            answers = request(self.bus, "status", self.name, timeout=1.0)
            status = next((a for a in answers if a.get("ok")), None)
            if status is not None and status["busy"] is None:
                self.run_dir = Path(status["run_dir"])  # the supervisor picks a free name
                bad = [u for u in status["units"] if u["state"] in ("failed", "exited")]
                if bad:
                    raise ExperimentError(f"components failed: {bad}")
                return
            time.sleep(0.2)
        raise ExperimentError(f"deployment not up after {timeout} s:\n{self.console_tail()}")

    def console_tail(self, lines: int = 40) -> str:
        self._console.flush()
        text = (self.out_dir / f"{self.run_dir.name}.console.log").read_text(errors="replace")
        return "\n".join(text.splitlines()[-lines:])

    def close(self) -> None:
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self._console.close()

    @property
    def record(self) -> Path:
        return self.run_dir / "record.mcap"

    # --- driving ---------------------------------------------------------------------------

    def _bus(self) -> Bus:
        if self.bus is None:
            raise ExperimentError("the stack is not up")
        return self.bus

    def next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def world(self, op: str, **args: Any) -> dict[str, Any]:
        """A world rpc request (``set_object``, ``set_marker_offset``, ``reset``, …)."""
        return self._bus().call(
            keys.world_rpc(keys.DEFAULT_ROBOT), encode_request(op, **args), timeout=5.0
        )

    def part(self, part: str, op: str, **args: Any) -> dict[str, Any]:
        return self._bus().call(
            keys.part_rpc(keys.DEFAULT_ROBOT, part), encode_request(op, **args), timeout=5.0
        )

    def recorder_status(self, name: str = "recorder") -> dict[str, Any]:
        """The recorder's ``status``: files, messages received and written, counts per key."""
        return self._bus().call(status_key(name), encode_request("status"), timeout=5.0)

    def supervisor(self, op: str, **args: Any) -> dict[str, Any]:
        answers = request(self._bus(), op, self.name, timeout=60.0, **args)
        if not answers:
            raise ExperimentError(f"supervisor did not answer {op}")
        if not answers[0]["ok"]:
            raise RpcError(answers[0]["error"])
        return answers[0]

    def publish(self, key: str, message: Message) -> None:
        self._bus().publish(key, message)
        self.published[key] = self.published.get(key, 0) + 1

    def target(
        self,
        controller: str,
        t: float,
        space: str,
        position: Sequence[float],
        duration: float | None = None,
    ) -> None:
        self.publish(
            keys.target(controller),
            Target(
                t=t,
                seq=self.next_seq(),
                space=space,
                position=[float(x) for x in position],
                duration=duration,
            ),
        )

    def event(self, experiment: str, t: float, kind: str, **fields: Any) -> None:
        self.publish(
            keys.experiment_events(experiment),
            ExperimentEvent(t=t, seq=self.next_seq(), experiment=experiment, kind=kind, **fields),
        )

    def subscribe(self, key: str, message_type: type, callback: Callable[[str, Any], None]):
        return self._bus().subscribe(key, message_type, callback)
