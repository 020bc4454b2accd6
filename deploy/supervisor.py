"""``aicub up FILE``: start a deployment, keep it running, stop it all on Ctrl-C.

Start-up: the router first (its own ``aicub router`` process, ready when its port accepts),
then every component as soon as the ones it ``depends_on`` are live (the others at once, so
that their start-ups overlap), each waited for until its liveliness token
``aicub/alive/<name>`` appears (``start_timeout_s``). A required component that cannot come
up stops the whole deployment with an error naming it; an optional one is marked failed.

Watching: a component is dead when its process ends *or* its liveliness token goes away
while the process still runs (a hung or SIGSTOPped process: the token expires after the
lease, ``router.lease_ms``), which is then killed. A dead component is restarted according
to its policy after ``min(backoff_max_s, backoff_s·2^k)`` seconds, k being its restarts in
the last ``restart_window_s``; once ``max_restarts`` fall in that window it is marked failed.
A lost router is restarted too; the components' tokens are given time to come back.

Active sources: which controller commands which part (claims, handover, swap) is the
arbiter's (:mod:`deploy.arbiter`); the supervisor tells it when components come and go.

Control: ``supervisor/<deployment>/rpc`` answers the operations of
:data:`protocols.services.SUPERVISOR` (``aicub ps|start|stop|restart|swap|down``).
Everything runs on the main thread (zenoh callbacks only enqueue jobs, and a request's reply
is a future the main thread completes), which also starts every child: the children's
parent-death signal is tied to that thread.

Logs: ``<runs>/<run-id>/logs/<name>.log`` per process (and ``supervisor.log``); the console
shows every line prefixed with the process name.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import zenoh

from components.control.node import SpecError, load_controller, parts_argument
from components.viewer.process import DEFAULT_PORT as VIEW_PORT
from deploy import security
from deploy.arbiter import Arbiter
from deploy.deployment import AICUB, CONTROL, Deployment, DeploymentError, load, resolve
from deploy.processes import Child, Console, describe_exit, stop_all
from deploy.units import StartError, Unit
from protocols import keys, secrets
from protocols.bus import (
    Bus,
    RouterUnreachableError,
    connect_within,
    endpoint_address,
    endpoint_argument,
)
from protocols.codec import ProtocolError, Record
from protocols.component import setup_logging
from protocols.rpc import Request, RpcError
from protocols.services import (
    SUPERVISOR,
    ComponentReply,
    Down,
    DownReply,
    Restart,
    Start,
    Status,
    StatusReply,
    Stop,
    Swap,
)

log = logging.getLogger("aicub.supervisor")

#: A token may vanish just before its process exits on its own: wait this long for the exit.
TOKEN_LOSS_GRACE_S = 0.5
#: After a router restart, how long the components get to reconnect and re-announce.
RECONNECT_GRACE_S = 15.0


class Supervisor:
    """Keeps the deployment's processes running: start, liveliness, restarts, stop."""

    def __init__(self, deployment: Deployment, run_dir: Path, console: Console) -> None:
        self.d = deployment
        self.run_dir = run_dir
        self.console = console
        #: Jobs for the main thread, from zenoh's callbacks.
        self.events: queue.Queue[Callable[[], None]] = queue.Queue()
        self.stopping = threading.Event()
        self.busy: str | None = None
        self.bus: Bus | None = None
        self.router_epoch = 0.0  # monotonic time the current router came up
        self._declared: list[Any] = []
        self.units: dict[str, Unit] = {}
        if deployment.router.start:
            self.units["router"] = Unit("router", deployment.router.restart, start_timeout_s=20.0)
        for c in deployment.components:
            self.units[c.name] = Unit(c.name, c.restart, c.start_timeout_s, spec=c)
        self.arbiter = Arbiter(self, deployment.name, deployment.robot)

    # --- lifecycle -------------------------------------------------------------------------

    def up(self) -> int:
        """Run the deployment until stopped; returns the exit code."""
        t0 = time.monotonic()
        try:
            self.busy = "starting up"
            if "router" in self.units:
                if any(self._router_ports()):
                    where = ", ".join(self.d.router.listen)
                    raise StartError(f"router: {where} is already in use (another deployment?)")
                self.start(self.units["router"])
            self._open_bus()
            autostart = [u for u in self.units.values() if u.spec is not None and u.spec.autostart]
            for unit, exc in self.start_together(autostart):
                if self.stopping.is_set():
                    return 130
                assert unit.spec is not None
                if unit.spec.required:
                    log.error("deployment %s did not start: %s", self.d.name, exc)
                    return 1
                log.error("%s (not required: going on without it)", exc)
            if self.stopping.is_set():
                return 130
            self.busy = None
            failed = [u.name for u in self.units.values() if u.state == "failed"]
            log.info(
                "deployment %s: up in %.2f s%s (run %s)",
                self.d.name,
                time.monotonic() - t0,
                f", without {', '.join(failed)}" if failed else ", all live",
                self.run_dir,
            )
            while not self.stopping.is_set():
                self.pump(0.1)
            return 0
        finally:
            self.shutdown()

    def shutdown(self) -> None:
        """Stop every component (all at once), then close the bus, then stop the router."""
        components = [u for u in self.units.values() if u.spec is not None]
        for unit in components:
            unit.wanted = False
        stop_all(
            [u.child for u in reversed(components) if u.child],
            self.d.supervisor.stop_timeout_s,
            self.d.supervisor.kill_timeout_s,
        )
        for unit in components:
            self._reap(unit)
        if self.bus is not None:
            for entity in self._declared:
                entity.undeclare()
            self.bus.close()
            self.bus = None
        router = self.units.get("router")
        if router is not None:
            router.wanted = False
            if router.child:
                stop_all([router.child], self.d.supervisor.stop_timeout_s, 2.0)
            self._reap(router)
        shutil.rmtree(self.credentials, ignore_errors=True)
        log.info("deployment %s stopped", self.d.name)

    def _open_bus(self) -> None:
        options = security.client_options(
            self.d,
            self.d.supervisor.user if self.d.security.users_file else None,
            self.d.router.client_endpoints(),
        )
        # Fail (rather than wait forever) if the router refuses the supervisor's login.
        try:
            self.bus = connect_within(options, timeout_s=10.0)
        except RouterUnreachableError as exc:
            raise StartError(f"the supervisor {exc}") from None
        self.arbiter.bus = self.bus
        self._declared.append(
            self.bus.session.liveliness().declare_subscriber(
                keys.ALIVE_ALL, self._on_token, history=True
            )
        )
        self.bus.serve(keys.supervisor_rpc(self.d.name), self._on_request)

    def _on_token(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).removeprefix(keys.alive(""))
        alive, when = sample.kind == zenoh.SampleKind.PUT, time.monotonic()
        self.call_soon(lambda: self._token(name, alive, when))

    # --- the event loop --------------------------------------------------------------------

    def call_soon(self, job: Callable[[], None]) -> None:
        """Run ``job`` on the main thread (from any thread)."""
        self.events.put(job)

    def pump(self, timeout: float) -> None:
        """Run the jobs of up to ``timeout`` seconds, then check every process."""
        try:
            job = self.events.get(timeout=timeout)
            while True:
                job()
                job = self.events.get_nowait()
        except queue.Empty:
            pass
        self._check()

    def wait_until(self, done: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() >= deadline or self.stopping.is_set():
                return done()
            self.pump(0.05)
        return True

    def _token(self, name: str, alive: bool, when: float) -> None:
        unit = self.units.get(name)
        if unit is None or unit.spec is None:
            return  # another deployment's component
        unit.alive = alive
        if alive:
            unit.token_lost_at = None
            if unit.state == "starting" and unit.child is not None:
                unit.state = "running"
                log.info("%s is live (%.2f s after start)", name, when - unit.child.started)
                self.arbiter.claim_all()
        elif unit.state == "running" and unit.wanted:
            unit.token_lost_at = when

    def _check(self) -> None:
        now = time.monotonic()
        for unit in self.units.values():
            child = unit.child
            if child is not None:
                code = child.poll()
                if code is not None:
                    self._ended(unit, describe_exit(code), code)
                elif unit.state == "starting" and now - child.started > unit.start_timeout_s:
                    self._kill(unit, f"not live within {unit.start_timeout_s:g} s")
                elif unit.spec is None and unit.state == "starting" and self._router_listening():
                    unit.state = "running"
                    self.router_epoch = now
                    log.info("router is listening (%.2f s after start)", now - child.started)
                elif self._token_lost(unit, now):
                    self._kill(unit, "liveliness token lost (hung or stopped?)")
            elif unit.state == "backoff" and unit.next_start is not None and now >= unit.next_start:
                unit.restart_times.append(now)
                unit.restarts += 1
                self._spawn(unit)
        self.arbiter.retry_claims_due(now)

    def _token_lost(self, unit: Unit, now: float) -> bool:
        if unit.token_lost_at is None or now - unit.token_lost_at < TOKEN_LOSS_GRACE_S:
            return False
        router = self.units.get("router")
        # A token that went with the router comes back once the component has reconnected.
        with_router = router is not None and (
            router.state != "running" or unit.token_lost_at < self.router_epoch
        )
        return not (with_router and now - self.router_epoch < RECONNECT_GRACE_S)

    def _router_ports(self) -> list[bool]:
        """For each tcp/ or tls/ router endpoint, whether it accepts connections (other
        transports, e.g. udp or quic, cannot be probed this way and are left out)."""
        accepting = []
        for endpoint in self.d.router.client_endpoints():
            proto, host, port = endpoint_address(endpoint)
            if proto not in ("tcp", "tls"):
                continue
            with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
                s.settimeout(0.2)
                accepting.append(s.connect_ex((host, int(port))) == 0)
        return accepting

    def _router_listening(self) -> bool:
        return all(self._router_ports())

    # --- processes -------------------------------------------------------------------------

    def _argv(self, unit: Unit) -> list[str]:
        if unit.spec is None:
            args = [*AICUB, "router"]
            for endpoint in self.d.router.listen:
                args += ["--listen", endpoint]
            for path, value in security.router_config(self.d).items():
                args += ["--zenoh-config", f"{path}={json.dumps(value)}"]
            return args
        c = unit.spec
        connect = list(c.connect) or self.d.router.client_endpoints()
        options = security.client_options(
            self.d, self.d.user_of(c), connect, direct_if_allowed=True
        )
        program = c.program(self.run_dir, self.d.directory, self.d.clock)
        password_file = None
        if options.user is not None:  # the password in a file of the run, never in argv
            password_file = self.credentials / c.name
            secrets.write_password_file(password_file, options.password or "")
        return program + security.command_line(options, password_file)

    @property
    def credentials(self) -> Path:
        """The folder (0700) of the components' password files (0600), removed at stop."""
        return self.run_dir / "credentials"

    def _spawn(self, unit: Unit) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1", **(unit.spec.env if unit.spec else {})}
        log_path = self.run_dir / "logs" / f"{unit.name}.log"
        try:
            unit.child = Child(unit.name, self._argv(unit), env, log_path, self.console)
        except OSError as exc:
            unit.child = None
            unit.state, unit.failure = "failed", f"cannot start: {exc}"
            log.error("%s: %s", unit.name, unit.failure)
            return
        unit.state = "starting"
        unit.alive = False
        unit.token_lost_at = None
        unit.next_start = None
        log.info("started %s (pid %d)", unit.name, unit.child.pid)

    def _ended(self, unit: Unit, reason: str, code: int | None) -> None:
        """A process ended (or was killed as hung): restart it, or mark it exited or failed."""
        child = unit.child
        unit.child = None
        unit.alive = False
        unit.token_lost_at = None
        words = f"{reason}; last output: {child.last_words()}" if child else reason
        unit.last_exit = words
        if not unit.wanted:
            unit.state = "stopped"
            return
        if unit.spec is None:
            self.router_epoch = time.monotonic()
        now = time.monotonic()
        if not unit.policy.wants_restart(code):
            unit.state = "exited" if code == 0 else "failed"
            unit.failure = None if code == 0 else words
            log.warning(
                "%s ended (%s), not restarted (restart = %s)", unit.name, words, unit.policy.mode
            )
        elif unit.policy.exhausted(unit.restart_times, now):
            unit.state = "failed"
            unit.failure = (
                f"{words}; gave up after {unit.policy.max_restarts} restarts within "
                f"{unit.policy.window_s:g} s"
            )
            log.error("%s failed: %s", unit.name, unit.failure)
        else:
            delay = unit.policy.delay(unit.restart_times, now)
            unit.state, unit.next_start = "backoff", now + delay
            log.warning("%s died (%s); restarting in %.2f s", unit.name, words, delay)

    def _kill(self, unit: Unit, reason: str) -> None:
        """End a process that is there but not working; it counts as a death."""
        child = unit.child
        assert child is not None
        child.signal(signal.SIGKILL)
        try:
            child.popen.wait(timeout=5.0)
        except subprocess.TimeoutExpired:  # uninterruptible sleep: go on all the same
            log.error("%s (pid %d) did not die on SIGKILL", unit.name, child.pid)
        child.poll()
        self._ended(unit, reason, None)

    def _reap(self, unit: Unit) -> None:
        if unit.child is not None and unit.child.poll() is not None:
            self._ended(
                unit, describe_exit(unit.child.popen.returncode), unit.child.popen.returncode
            )

    def start(self, unit: Unit) -> None:
        """Start a unit and wait until it is live; raises StartError naming it."""
        for _, exc in self.start_together([unit]):
            raise exc
        if self.stopping.is_set() and unit.state != "running":
            raise StartError(f"{unit.name}: start-up interrupted")

    def start_together(self, units: list[Unit]) -> Iterator[tuple[Unit, StartError]]:
        """Start ``units``, each as soon as its ``depends_on`` are live (so their imports and
        connections overlap: a deployment comes up in the time of its longest dependency
        chain, not of its sum), and wait until each is live, telling the arbiter of each as
        it comes up. Yields each one that does not come up, with a StartError naming it, as
        soon as that is known (a dependant of it then fails, naming it); stops early when the
        supervisor is stopping."""
        waiting = list(units)
        starting: dict[str, tuple[float, float]] = {}  # launched, not yet live: when, deadline
        settled = ("running", "failed", "exited", "stopped")
        while (waiting or starting) and not self.stopping.is_set():
            blocked = {u.name for u in waiting} | set(starting)
            for unit in [u for u in waiting if not blocked & set(self._depends_on(u))]:
                waiting.remove(unit)
                try:
                    self._launch(unit)
                except StartError as exc:
                    yield unit, exc
                    continue
                now = time.monotonic()
                starting[unit.name] = (now, now + unit.start_timeout_s + 1.0)
            if not starting:
                continue
            self.wait_until(
                lambda: any(self.units[n].state in settled for n in starting),
                max(0.0, min(d for _, d in starting.values()) - time.monotonic()),
            )
            now = time.monotonic()
            for name, (first, deadline) in list(starting.items()):
                unit = self.units[name]
                if unit.state not in settled and now < deadline:
                    continue
                del starting[name]
                if unit.state == "running":
                    if unit.spec is not None:
                        self.arbiter.started(unit)
                    continue
                if unit.state in settled:
                    why = unit.why()
                else:
                    why = f"no liveliness token after {now - first:.0f} s"
                    why += f" (last: {unit.last_exit})" if unit.last_exit else ""
                self.stop(unit)
                unit.state, unit.failure = "failed", why
                yield (
                    unit,
                    StartError(f"{unit.name} did not come up ({unit.restarts} restarts): {why}"),
                )

    @staticmethod
    def _depends_on(unit: Unit) -> tuple[str, ...]:
        return unit.spec.depends_on if unit.spec is not None else ()

    def _launch(self, unit: Unit) -> None:
        """Spawn a unit that is not running and whose dependencies run; raises StartError."""
        if unit.child is not None:
            raise StartError(f"{unit.name} is already running (pid {unit.child.pid})")
        for dep in self._depends_on(unit):
            if self.units[dep].state != "running":
                unit.failure = f"depends on {dep}, which is {self.units[dep].state}"
                unit.state = "failed"
                raise StartError(f"{unit.name} {unit.failure}")
        unit.wanted = True
        unit.restart_times.clear()
        unit.failure = None
        self._spawn(unit)

    def stop(self, unit: Unit) -> None:
        unit.wanted = False
        if unit.child is not None:
            stop_all(
                [unit.child], self.d.supervisor.stop_timeout_s, self.d.supervisor.kill_timeout_s
            )
            self._reap(unit)
        unit.state = "stopped"
        unit.next_start = None

    # --- control requests ------------------------------------------------------------------

    def _on_request(self, request: Request) -> Future[dict[str, Any]]:
        """From zenoh's thread: the main thread answers, between two of its jobs."""
        reply: Future[dict[str, Any]] = Future()
        self.call_soon(lambda: self._answer(request, reply))
        return reply

    def _answer(self, request: Request, reply: Future[dict[str, Any]]) -> None:
        """Run a request and complete its reply; every error names the deployment, since
        ``aicub ps`` and the like may ask every supervisor on the bus at once."""
        busy = self.busy
        try:
            call = SUPERVISOR.parse(request)
            if busy and not isinstance(call, (Status, Down)):
                raise RpcError(f"busy ({busy}); try again")
            reply.set_result(self._run(call).to_dict())
        except (ProtocolError, RpcError, StartError) as exc:
            reply.set_exception(RpcError(f"{self.d.name}: {exc}"))
        except Exception as exc:
            log.exception("control request failed")
            reply.set_exception(RpcError(f"{self.d.name}: internal error: {exc}"))
        finally:
            self.busy = busy

    def _run(self, call: Record) -> Record:
        name, now = self.d.name, time.monotonic
        match call:
            case Status():
                return StatusReply(
                    deployment=name,
                    run_dir=str(self.run_dir),
                    pid=os.getpid(),
                    busy=self.busy,
                    in_charge=dict(self.arbiter.in_charge),
                    units=[u.status(now()) for u in self.units.values()],
                )
            case Start(name=component):
                unit = self._component(component)
                self.busy = f"starting {unit.name}"
                self.start(unit)
                return ComponentReply(name, unit.status(now()))
            case Stop(name=component):
                unit = self._component(component)
                self.busy = f"stopping {unit.name}"
                if unit.state == "stopped":
                    raise RpcError(f"{unit.name} is not running")
                self.stop(unit)
                return ComponentReply(name, unit.status(now()), self.arbiter.parts_of(unit.name))
            case Restart(name=component):
                unit = self._component(component)
                self.busy = f"restarting {unit.name}"
                self.stop(unit)
                self.start(unit)
                return ComponentReply(name, unit.status(now()))
            case Swap(part=part, controller=kind):
                self.busy = f"swapping {part} to {kind}"
                return self.arbiter.swap(part, kind)
            case Down():
                self.stopping.set()
                return DownReply(name, [u.child.pid for u in self.units.values() if u.child])
        raise AssertionError(f"{type(call).__name__} is declared but not served")

    def _component(self, name: str) -> Unit:
        unit = self.units.get(name)
        if unit is None or unit.spec is None:
            known = ", ".join(n for n, u in self.units.items() if u.spec)
            raise RpcError(f"no component {name!r} (components: {known})")
        return unit


# --- command line ----------------------------------------------------------------------------


def check_controller_classes(d: Deployment) -> None:
    """Build every user's controller class the deployment names (``controller =
    "MODULE:CLASS"``) as its ``aicub control`` will, so that one that cannot run is refused
    before anything starts rather than restarted until it fails; raises DeploymentError."""
    if os.getcwd() not in sys.path:  # where its process, started from here, looks first
        sys.path.insert(0, os.getcwd())
    for c in d.components:
        if c.command != CONTROL:
            continue
        parts = c.args[c.args.index("--parts") + 1] if "--parts" in c.args[:-1] else None
        try:
            load_controller(c.controller or "", parts_argument(parts) if parts else None)
        except (SpecError, argparse.ArgumentTypeError) as exc:
            raise DeploymentError(
                f"{d.path} [component {c.name!r}]: field 'controller': {exc}"
            ) from None


def new_run_dir(runs: Path, name: str, run_id: str | None) -> Path:
    base = run_id or f"{time.strftime('%Y%m%d-%H%M%S')}-{name}"
    run_dir, n = runs / base, 1
    while run_dir.exists():
        n += 1
        run_dir = runs / f"{base}-{n}"
    (run_dir / "logs").mkdir(parents=True)
    return run_dir.resolve()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aicub up", description=__doc__.split("\n\n")[0])
    parser.add_argument("file", help="deployment file, or the name of a shipped one (reach)")
    parser.add_argument(
        "--listen",
        action="append",
        type=endpoint_argument,
        metavar="ENDPOINT",
        help="router endpoint instead of the file's (repeatable)",
    )
    parser.add_argument("--runs-dir", type=Path, default=Path("runs"), help="default: runs")
    parser.add_argument("--run-id", help="default: <date>-<time>-<deployment>")
    parser.add_argument("--quiet", action="store_true", help="do not echo the processes' output")
    parser.add_argument(
        "--view",
        nargs="?",
        type=int,
        const=VIEW_PORT,
        metavar="PORT",
        help=f"also start the live view (aicub view) on PORT (default {VIEW_PORT})",
    )
    args = parser.parse_args(argv)
    setup_logging("supervisor")
    try:
        deployment = load(resolve(args.file))
        if args.listen:
            deployment = deployment.with_router(listen=tuple(args.listen))
        if args.view is not None:
            deployment = deployment.with_view(args.view)
        check_controller_classes(deployment)
    except DeploymentError as exc:
        log.error("%s", exc)
        return 2
    run_dir = new_run_dir(args.runs_dir, deployment.name, args.run_id)
    shutil.copy(deployment.path, run_dir / "deployment.toml")
    handler = logging.FileHandler(run_dir / "logs" / "supervisor.log")
    handler.setFormatter(logging.getLogger().handlers[0].formatter)
    logging.getLogger().addHandler(handler)
    width = max(len(n) for n in ["router", *(c.name for c in deployment.components)])
    supervisor = Supervisor(deployment, run_dir, Console(width, quiet=args.quiet))

    def on_signal(signum: int, _frame: object) -> None:
        log.info("%s: stopping everything", signal.Signals(signum).name)
        supervisor.stopping.set()

    # SIGHUP: the terminal closed (the children are in their own sessions: it reaches only us).
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, on_signal)
    try:
        return supervisor.up()
    except StartError as exc:
        log.error("deployment %s did not start: %s", deployment.name, exc)
        return 1
