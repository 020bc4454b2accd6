"""Stacks started from Python, for experiments, tests and benchmarks.

- :func:`write_deployment` with :class:`ComponentSpec`: a deployment file from Python values;
- :class:`Deployed`: ``aicub up`` on a deployment file as a subprocess, with a session to ask
  its supervisor and to wait for its components (:func:`start_deployment` writes and starts
  one);
- :class:`RouterStack`: a router and components started one by one, without a supervisor;
- :func:`wait_until`, :func:`free_port`, :func:`listening` and what /proc says about a process
  (:func:`running`, :func:`cpu_seconds`, :func:`rss_mib`, :func:`process_tree`).

Every process started here runs in its own session, so that a test's Ctrl-C reaches only
pytest, and is ended when its stack closes.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import tomli_w

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from deploy import control
from protocols import keys
from protocols.bus import Bus, BusOptions

#: The directory that holds the aicub packages (the repository, in a source checkout). Started
#: processes run there, so that ``python -m deploy.cli`` imports this same code.
ROOT = Path(__file__).resolve().parent.parent


class StackError(RuntimeError):
    """A stack that did not start or did not do what was waited for; the message says which
    process, and its last output."""


# --- processes ---------------------------------------------------------------------------------


def free_port() -> int:
    """A TCP port on the loopback interface that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port: int) -> bool:
    """Whether something accepts TCP connections on ``port`` of the loopback interface."""
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _stat_fields(pid: int | str) -> list[str]:
    """The fields of /proc/<pid>/stat (``pid``: also ``"<pid>/task/<tid>"``, a thread's)
    after the command name (which may hold spaces): the state is ``[0]``, the parent ``[1]``,
    user and system clock ticks ``[11]`` and ``[12]``."""
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()


def _cpu_of(fields: list[str]) -> float:
    """User + system CPU seconds from :func:`_stat_fields`."""
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def running(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie waiting to be reaped counts as gone)."""
    try:
        return _stat_fields(pid)[0] != "Z"
    except FileNotFoundError:
        return False


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (s), from /proc."""
    return _cpu_of(_stat_fields(pid))


def thread_cpu_seconds(pid: int) -> dict[str, float]:
    """User + system CPU time (s) of a process's live threads, summed by thread name (a
    thread gone before the read is not counted), from /proc/<pid>/task."""
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):  # the thread ended meanwhile
            name = (task / "comm").read_text().strip()
            out[name] = out.get(name, 0.0) + _cpu_of(_stat_fields(f"{pid}/task/{task.name}"))
    return out


@dataclass(frozen=True)
class TcpPorts:
    """A process's IPv4 TCP sockets by port: those it listens on, and the remote ports of
    those connected."""

    listening: frozenset[int]
    connected_to: frozenset[int]


def tcp_ports(pid: int) -> TcpPorts:
    """``pid``'s TCP sockets (its ``socket:[inode]`` descriptors found in /proc/net/tcp)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        with contextlib.suppress(OSError):  # closed meanwhile
            target = os.readlink(fd)
            if target.startswith("socket:["):
                inodes.add(target[len("socket:[") : -1])
    listening, connected_to = set(), set()
    for line in Path(f"/proc/{pid}/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        local, remote, state, inode = fields[1], fields[2], fields[3], fields[9]
        if inode not in inodes:
            continue
        if state == "0A":  # LISTEN
            listening.add(int(local.split(":")[1], 16))
        elif state == "01":  # ESTABLISHED
            connected_to.add(int(remote.split(":")[1], 16))
    return TcpPorts(frozenset(listening), frozenset(connected_to))


def rss_mib(pid: int) -> float:
    """Resident set size of ``pid`` (MiB) from /proc/<pid>/status."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise ValueError(f"pid {pid}: no VmRSS (a zombie?)")


def process_tree(root: int) -> set[int]:
    """``root`` and every live descendant (from each process's parent in /proc/*/stat)."""
    parents: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            fields = _stat_fields(int(entry))
        except OSError:
            continue
        if fields[0] != "Z":
            parents[int(entry)] = int(fields[1])
    tree = {root} if root in parents else set()
    grew = True
    while grew:
        more = {pid for pid, parent in parents.items() if parent in tree} - tree
        tree |= more
        grew = bool(more)
    return tree


def wait_until(what: str, done: Callable[[], Any], timeout: float, every: float = 0.05) -> Any:
    """Poll ``done()`` until it returns something true, and return that; TimeoutError naming
    ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = done()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(every)


def _child_env(env: Mapping[str, str] | None) -> dict[str, str]:
    """The environment of a started process: ours, headless MuJoCo unless told otherwise, and
    ``env``."""
    return {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), **(env or {})}


def aicub(
    args: Sequence[str], log: IO[bytes], env: Mapping[str, str] | None = None
) -> subprocess.Popen:
    """Start ``aicub ARGS`` (as ``python -m deploy.cli``) in its own session, output to
    ``log``."""
    return subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", *args],
        cwd=ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
        env=_child_env(env),
        start_new_session=True,
    )


def stop_process(proc: subprocess.Popen, first: signal.Signals, timeout: float) -> int:
    """Send ``first`` to ``proc``'s process group, then SIGKILL after ``timeout`` s; returns
    the exit code once it has ended."""
    if proc.poll() is None:
        os.killpg(proc.pid, first)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode


# --- deployment files --------------------------------------------------------------------------


@dataclass
class ComponentSpec:
    """One ``[[component]]`` of a deployment file. Only what is given is written, so that the
    file's ``[defaults]`` apply to the rest; ``settings`` holds any other field of
    ``deploy/deployment.py`` (``restart``, ``required``, ``start_timeout_s``, ``env``, …)."""

    name: str
    command: str | list[str]  #: an aicub subcommand, or a program's argv
    args: list[str] = field(default_factory=list)
    controls: list[str] = field(default_factory=list)
    controller: str | None = None
    autostart: bool = True
    depends_on: list[str] = field(default_factory=list)
    settings: dict[str, Any] = field(default_factory=dict)

    def table(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "command": self.command}
        if self.args:
            out["args"] = self.args
        if self.controls:
            out["controls"] = self.controls
        if self.controller:
            out["controller"] = self.controller
        if not self.autostart:
            out["autostart"] = False
        if self.depends_on:
            out["depends_on"] = self.depends_on
        return out | self.settings


def write_deployment(
    path: Path,
    name: str,
    components: Sequence[ComponentSpec],
    robot: str = keys.DEFAULT_ROBOT,
    **tables: Mapping[str, Any],
) -> Path:
    """Write a deployment file (the format is in ``deploy/deployment.py``) and return its path.
    ``tables``: its other tables by name (``router``, ``supervisor``, ``defaults``,
    ``security``)."""
    doc = {
        "name": name,
        "robot": robot,
        **tables,
        "component": [c.table() for c in components],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(tomli_w.dumps(doc))
    return path


# --- a deployment under its supervisor ---------------------------------------------------------


class Deployed:
    """``aicub up FILE --listen <endpoint>`` as a subprocess; ``close`` leaves nothing running.

    The record and the logs of the run go to ``runs_dir/run_id`` (the supervisor may pick
    another free name: :meth:`wait_up` reads it back), the supervisor's own output to
    ``console``.
    """

    def __init__(
        self,
        deployment: Path,
        runs_dir: Path,
        run_id: str,
        console: Path,
        *,
        port: int | None = None,
        scheme: str = "tcp",
        login: Mapping[str, Any] | None = None,
        quiet: bool = False,
    ) -> None:
        """``login``: BusOptions fields of our own session (user, password, TLS CA, or
        ``direct`` to link to the components as they do)."""
        self.path = deployment
        self.name: str = tomllib.loads(deployment.read_text())["name"]
        self.port = port or free_port()
        self.endpoint = f"{scheme}/127.0.0.1:{self.port}"
        self.runs_dir = runs_dir
        self.run_dir = runs_dir / run_id
        self.console = console
        argv = ["up", str(deployment), "--listen", self.endpoint]
        argv += ["--runs-dir", str(runs_dir), "--run-id", run_id]
        if quiet:
            argv.append("--quiet")
        self._console = console.open("wb")
        self.proc = aicub(argv, self._console)
        #: Every pid the supervisor reported, to kill whatever a broken supervisor left.
        self.seen_pids: set[int] = {self.proc.pid}
        self.login = dict(login or {})
        self._bus: Bus | None = None

    def __enter__(self) -> Deployed:
        try:
            self.wait_up()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def log(self) -> str:
        """The supervisor's output so far (it writes the file itself)."""
        return self.console.read_text(errors="replace")

    def _check_running(self) -> None:
        if self.proc.poll() is not None:
            raise StackError(f"aicub up exited ({self.proc.returncode}):\n{self.log()[-6000:]}")

    def bus(self, timeout: float = 60.0) -> Bus:
        """Our session (opened once the router is up; fails if ``aicub up`` exits)."""
        deadline = time.monotonic() + timeout
        while self._bus is None:
            self._check_running()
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
        """The supervisor's ``status`` (None if it does not answer within 2 s)."""
        answers = control.request(self.bus(), "status", self.name, timeout=2.0)
        if not answers:
            return None
        status = answers[0]
        self.seen_pids |= {u["pid"] for u in status["units"] if u["pid"]}
        return status

    def unit(self, name: str) -> dict[str, Any]:
        """One component's row of the status."""
        status = self.status()
        if status is None:
            raise StackError(f"supervisor does not answer:\n{self.log()[-3000:]}")
        return next(u for u in status["units"] if u["name"] == name)

    def wait_for(
        self, what: str, done: Callable[[dict[str, Any]], bool], timeout: float = 90.0
    ) -> dict[str, Any]:
        """Poll the status until ``done(status)``; fails naming ``what`` with the output."""

        def reached() -> dict[str, Any] | None:
            self._check_running()
            status = self.status()
            return status if status is not None and done(status) else None

        try:
            return wait_until(what, reached, timeout, every=0.2)
        except TimeoutError as exc:
            raise StackError(f"{exc}:\n{self.log()[-6000:]}") from None

    def wait_up(self, timeout: float = 120.0) -> dict[str, Any]:
        """Wait until start-up is over (every autostarted component live or failed), and
        take the run folder the supervisor chose."""
        status = self.wait_for("start-up", lambda s: s["busy"] is None, timeout)
        self.run_dir = Path(status["run_dir"])
        return status

    @staticmethod
    def states(status: dict[str, Any]) -> dict[str, str]:
        """Component name → state, from a status."""
        return {u["name"]: u["state"] for u in status["units"]}

    def wait_gone(self, pids: set[int], timeout: float = 30.0) -> set[int]:
        """The pids still running after ``timeout`` s."""
        with contextlib.suppress(TimeoutError):
            wait_until("the processes to end", lambda: not any(map(running, pids)), timeout, 0.1)
        return {p for p in pids if running(p)}

    def close_bus(self) -> None:
        if self._bus is not None:
            self._bus.close()
            self._bus = None

    def close(self) -> None:
        """Stop the supervisor with SIGINT (which stops every component and finishes the
        record), then kill whatever is left."""
        self.close_bus()
        stop_process(self.proc, signal.SIGINT, 60.0)
        for pid in self.seen_pids:
            if running(pid):
                os.kill(pid, signal.SIGKILL)
        self._console.close()


def start_deployment(
    folder: Path,
    name: str,
    components: Sequence[ComponentSpec],
    *,
    port: int | None = None,
    scheme: str = "tcp",
    login: Mapping[str, Any] | None = None,
    **tables: Mapping[str, Any],
) -> Deployed:
    """Write deployment ``name`` to ``folder/<name>.toml`` (see :func:`write_deployment`) and
    start it: its run in ``folder/runs/<name>``, the supervisor's output in
    ``folder/<name>.out``."""
    path = write_deployment(folder / f"{name}.toml", name, components, **tables)
    return Deployed(
        path, folder / "runs", name, folder / f"{name}.out", port=port, scheme=scheme, login=login
    )


# --- a router and components, without a supervisor ---------------------------------------------


class RouterStack:
    """A router plus components started with ``aicub``; every process is ended on close."""

    def __init__(self, log_dir: Path) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: dict[str, IO[bytes]] = {}
        self._buses: list[Bus] = []
        self.start("router", ["router", "--listen", self.endpoint], connect=False)
        wait_until("the router to listen", self._listening, 20.0)

    def _listening(self) -> bool:
        self.check_alive("router")
        return listening(self.port)

    def start(
        self,
        name: str,
        args: Sequence[str],
        connect: bool = True,
        env: Mapping[str, str] | None = None,
    ) -> subprocess.Popen:
        """Start ``aicub ARGS`` (connected to the router unless ``connect`` is false), its
        output to ``<log_dir>/<name>.log``."""
        argv = [*args, "--connect", self.endpoint] if connect else list(args)
        self._logs[name] = (self.log_dir / f"{name}.log").open("wb")
        self.procs[name] = aicub(argv, self._logs[name], env)
        return self.procs[name]

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text(errors="replace")

    def check_alive(self, name: str) -> None:
        code = self.procs[name].poll()
        if code is not None:
            raise StackError(f"{name} exited with {code}:\n{self.log(name)[-4000:]}")

    def bus(self) -> Bus:
        """A new session on the router, closed with the stack."""
        bus = Bus(BusOptions(connect=[self.endpoint]))
        self._buses.append(bus)
        return bus

    def wait_alive(self, component: str, timeout: float = 60.0) -> None:
        """Wait for a component's liveliness token (fails early if its process died)."""
        bus = self._buses[0] if self._buses else self.bus()

        def alive() -> bool:
            if component in self.procs:
                self.check_alive(component)
            return component in bus.alive_components(timeout=0.5)

        wait_until(f"{component} to come up", alive, timeout, every=0.1)

    def stop(self, name: str, timeout: float = 10.0) -> int:
        """End one process (SIGTERM, then SIGKILL); its exit code."""
        code = stop_process(self.procs.pop(name), signal.SIGTERM, timeout)
        self._logs.pop(name).close()
        return code

    def close(self) -> None:
        """Close our sessions, then stop the components and the router last; every step is
        taken even if one before it raised (a session that cannot close must not leave the
        processes running); an error is raised once all are taken."""
        with contextlib.ExitStack() as steps:  # run last-in first-out
            if "router" in self.procs:
                steps.callback(self.stop, "router")
            for name in reversed([n for n in self.procs if n != "router"]):
                steps.callback(self.stop, name)
            for bus in reversed(self._buses):
                steps.callback(bus.close)
            self._buses.clear()
