"""``aicub up FILE``: start a deployment, keep it running, stop it all on Ctrl-C.

Start-up: the router first (its own ``aicub router`` process, ready when its port accepts),
then each component in list order, each waited for until its liveliness token
``aicub/alive/<name>`` appears (``start_timeout_s``). A required component that cannot come
up stops the whole deployment with an error naming it; an optional one is marked failed.

Watching: a component is dead when its process ends *or* its liveliness token goes away
while the process still runs (a hung or SIGSTOPped process: the token expires after the
lease, ``router.lease_ms``), which is then killed. A dead component is restarted according
to its policy after ``min(backoff_max_s, backoff_s·2^k)`` seconds, k being its restarts in
the last ``restart_window_s``; once ``max_restarts`` fall in that window it is marked failed.
A lost router is restarted too; the components' tokens are given time to come back.

Active sources: a component with ``controls`` becomes the active source of those parts on
the robot server once it is live (part rpc ``set_active_source``), so the robot obeys it
alone; the claims are re-applied whenever a component (e.g. the robot server) comes back.

Control: a queryable ``supervisor/<deployment>/rpc`` answers ``status``, ``start``,
``stop``, ``restart``, ``swap`` and ``down`` (``aicub ps|start|stop|restart|swap|down``).
Everything runs on the main thread (zenoh callbacks only enqueue events), which also
starts every child: the children's parent-death signal is tied to that thread.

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
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from deploy import security
from deploy.deployment import (
    Component,
    Deployment,
    DeploymentError,
    RestartPolicy,
    load,
    resolve,
)
from deploy.processes import Child, Console, describe_exit, stop_all
from protocols import keys
from protocols.bus import Bus, RouterUnreachableError, connect_within, endpoint_argument
from protocols.codec import ProtocolError
from protocols.component import setup_logging
from protocols.joints import PARTS
from protocols.messages import Belief
from protocols.rpc import (
    Request,
    RpcError,
    decode_reply,
    decode_request,
    encode_reply,
    encode_request,
)

log = logging.getLogger("aicub.supervisor")

#: A token may vanish just before its process exits on its own: wait this long for the exit.
TOKEN_LOSS_GRACE_S = 0.5
#: After a router restart, how long the components get to reconnect and re-announce.
RECONNECT_GRACE_S = 15.0
#: How long the supervisor retries claiming a part whose robot server is not answering yet.
CLAIM_RETRY_S = 10.0
#: How long a swap waits for the new controller's first command on every part.
HANDOVER_TIMEOUT_S = 3.0


def rpc_key(deployment: str) -> str:
    return f"supervisor/{deployment}/rpc"


RPC_ALL = "supervisor/*/rpc"


class StartError(RuntimeError):
    """A component that did not come up; the message names it and says why."""


@dataclass
class Unit:
    """A supervised process (the router or a component) and what the supervisor knows of it."""

    name: str
    policy: RestartPolicy
    start_timeout_s: float
    spec: Component | None = None  # None: the router
    state: str = "stopped"  # stopped starting running backoff failed exited
    wanted: bool = False
    child: Child | None = None
    restart_times: list[float] = field(default_factory=list)
    restarts: int = 0
    next_start: float | None = None
    alive: bool = False
    token_lost_at: float | None = None
    belief_seen: bool = False
    last_exit: str | None = None
    failure: str | None = None

    def status(self, now: float) -> dict[str, Any]:
        child = self.child
        return {
            "name": self.name,
            "state": self.state,
            "pid": child.pid if child else None,
            "alive": self.alive if self.spec else None,
            "restarts": self.restarts,
            "uptime_s": round(now - child.started, 3) if child else None,
            "last_exit": self.last_exit,
            "failure": self.failure,
            "controls": list(self.spec.controls) if self.spec else [],
            "controller": self.spec.controller if self.spec else None,
        }

    def why(self) -> str:
        """What went wrong, with the process's last line of output."""
        return self.failure or self.last_exit or self.state


class Supervisor:
    def __init__(self, deployment: Deployment, run_dir: Path, console: Console) -> None:
        self.d = deployment
        self.run_dir = run_dir
        self.console = console
        self.events: queue.Queue[tuple[Any, ...]] = queue.Queue()
        self.stopping = threading.Event()
        self.busy: str | None = None
        self.bus: Bus | None = None
        self.router_epoch = 0.0  # monotonic time the current router came up
        self.in_charge: dict[str, str] = {}  # part → component that is its active source
        self.pending_claims: dict[str, float] = {}  # part → give-up time
        self._last_claim_try = 0.0
        self._declared: list[Any] = []
        self.units: dict[str, Unit] = {}
        if deployment.router.start:
            self.units["router"] = Unit("router", deployment.router.restart, start_timeout_s=20.0)
        for c in deployment.components:
            self.units[c.name] = Unit(c.name, c.restart, c.start_timeout_s, spec=c)
        self.ops: dict[str, Callable[[Request], dict[str, Any]]] = {
            "status": self._op_status,
            "start": self._op_start,
            "stop": self._op_stop,
            "restart": self._op_restart,
            "swap": self._op_swap,
            "down": self._op_down,
        }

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
                self._start(self.units["router"])
            self._open_bus()
            for unit in self.units.values():
                if unit.spec is None or not unit.spec.autostart:
                    continue
                if self.stopping.is_set():
                    return 130
                try:
                    self._start(unit)
                except StartError as exc:
                    if self.stopping.is_set():
                        return 130
                    if unit.spec.required:
                        log.error("deployment %s did not start: %s", self.d.name, exc)
                        return 1
                    log.error("%s (not required: going on without it)", exc)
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
        session = self.bus.session
        self._declared.append(
            session.liveliness().declare_subscriber(keys.ALIVE_ALL, self._on_token, history=True)
        )
        self._declared.append(
            session.declare_queryable(rpc_key(self.d.name), lambda q: self.events.put(("query", q)))
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).removeprefix(keys.alive(""))
        self.events.put(("token", name, sample.kind == zenoh.SampleKind.PUT, time.monotonic()))

    # --- the event loop --------------------------------------------------------------------

    def pump(self, timeout: float) -> None:
        """Handle the events of up to ``timeout`` seconds, then check every process."""
        try:
            event = self.events.get(timeout=timeout)
            while True:
                self._handle(event)
                event = self.events.get_nowait()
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

    def _handle(self, event: tuple[Any, ...]) -> None:
        kind = event[0]
        if kind == "token":
            self._token(*event[1:])
        elif kind == "belief":
            unit = self.units.get(event[1])
            if unit is not None:
                unit.belief_seen = True
        elif kind == "query":
            self._answer(event[1])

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
                self._claim_all()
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
        if self.pending_claims and now - self._last_claim_try > 0.5:
            self._retry_claims(now)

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
            proto, _, address = endpoint.partition("/")
            host, _, port = address.rpartition(":")
            if proto not in ("tcp", "tls"):
                continue
            with socket.socket(socket.AF_INET6 if host.startswith("[") else socket.AF_INET) as s:
                s.settimeout(0.2)
                accepting.append(s.connect_ex((host.strip("[]"), int(port))) == 0)
        return accepting

    def _router_listening(self) -> bool:
        return all(self._router_ports())

    # --- processes -------------------------------------------------------------------------

    def _argv(self, unit: Unit) -> list[str]:
        base = [sys.executable, "-m", "deploy.cli"]
        if unit.spec is None:
            args = ["router"]
            for endpoint in self.d.router.listen:
                args += ["--listen", endpoint]
            for path, value in security.router_config(self.d).items():
                args += ["--zenoh-config", f"{path}={json.dumps(value)}"]
            return base + args
        c = unit.spec
        connect = list(c.connect) or self.d.router.client_endpoints()
        options = security.client_options(self.d, self.d.user_of(c), connect)
        return base + c.argv(self.run_dir, self.d.directory) + security.command_line(options)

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
        unit.belief_seen = False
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

    def _start(self, unit: Unit) -> None:
        """Start a unit and wait until it is live; raises StartError naming it."""
        if unit.child is not None:
            raise StartError(f"{unit.name} is already running (pid {unit.child.pid})")
        for dep in unit.spec.depends_on if unit.spec else ():
            if self.units[dep].state != "running":
                raise StartError(f"{unit.name} depends on {dep}, which is {self.units[dep].state}")
        unit.wanted = True
        unit.restart_times.clear()
        unit.failure = None
        self._spawn(unit)
        first = time.monotonic()
        ok = self.wait_until(
            lambda: unit.state in ("running", "failed", "exited", "stopped"),
            unit.start_timeout_s + 1.0,
        )
        if unit.state == "running":
            if unit.spec is not None:
                for part in unit.spec.controls:
                    self.in_charge.setdefault(part, unit.name)
                self._claim_all()
            return
        if self.stopping.is_set() and not ok:
            raise StartError(f"{unit.name}: start-up interrupted")
        if unit.state in ("failed", "exited", "stopped"):
            why = unit.why()
        else:
            waited = time.monotonic() - first
            why = f"no liveliness token after {waited:.0f} s"
            why += f" (last: {unit.last_exit})" if unit.last_exit else ""
        self._stop(unit)
        unit.state, unit.failure = "failed", why
        raise StartError(f"{unit.name} did not come up ({unit.restarts} restarts): {why}")

    def _stop(self, unit: Unit) -> None:
        unit.wanted = False
        if unit.child is not None:
            stop_all(
                [unit.child], self.d.supervisor.stop_timeout_s, self.d.supervisor.kill_timeout_s
            )
            self._reap(unit)
        unit.state = "stopped"
        unit.next_start = None

    # --- active sources --------------------------------------------------------------------

    def _claim_all(self) -> None:
        """(Re)apply every part's active source, e.g. after the robot server came back."""
        deadline = time.monotonic() + CLAIM_RETRY_S
        for part, name in self.in_charge.items():
            if self.units[name].state == "running":
                self.pending_claims[part] = deadline
        self._retry_claims(time.monotonic())

    def _retry_claims(self, now: float) -> None:
        self._last_claim_try = now
        for part, give_up in list(self.pending_claims.items()):
            name = self.in_charge[part]
            try:
                self._set_active_source(part, name, timeout=0.5)
            except RpcError as exc:
                if now > give_up:
                    del self.pending_claims[part]
                    log.error("could not make %s the active source of %s: %s", name, part, exc)
                continue
            del self.pending_claims[part]
            log.info("%s is the active source of %s", name, part)

    def _hand_over(self, parts: list[str], old: Unit | None, new: Unit) -> list[str]:
        """Make ``new`` the active source of ``parts`` with the robot's handover: the old
        controller stays obeyed until the new one's first command, which switches the part
        (``set_active_source`` with ``handover``), so the handover adds no gap beyond the
        old controller's own command interval and no period obeys both. Waits until every
        part has switched. If a part refuses, or the new controller never commands it, the
        parts are given back to the old controller and RpcError says why.
        """
        errors = self._set_active_sources(parts, new.name, handover=True)
        if all(e is None for e in errors.values()):
            errors = self._wait_switched(parts, new.name, timeout=HANDOVER_TIMEOUT_S)
        switched = [p for p in parts if errors[p] is None]
        for p in switched:
            self.in_charge[p] = new.name
        refused = {p: e for p, e in errors.items() if e is not None}
        if refused:
            for p in parts:  # the old one back in charge, and no handover left pending
                self._restore(p, old)
            self._stop(new)
            detail = "; ".join(f"{p}: {e}" for p, e in refused.items())
            raise RpcError(f"{self._kept(old)}: set_active_source failed: {detail}")
        return switched

    def _set_active_sources(
        self, parts: list[str], source: str, handover: bool = False
    ) -> dict[str, str | None]:
        """Send ``set_active_source`` to every part at once; part → error (None: done)."""
        assert self.bus is not None
        payload = encode_request("set_active_source", source=source, handover=handover)
        pending = {
            p: self.bus.session.get(keys.part_rpc(self.d.robot, p), payload=payload, timeout=2.0)
            for p in parts
        }
        errors: dict[str, str | None] = {}
        for p, replies in pending.items():
            errors[p] = "no reply (is the robot server running?)"
            for reply in replies:
                try:
                    if reply.ok is None:
                        raise RpcError(reply.err.payload.to_bytes().decode(errors="replace"))
                    decode_reply(reply.ok.payload.to_bytes())
                    errors[p] = None
                except RpcError as exc:
                    errors[p] = str(exc)
                break
        return errors

    def _wait_switched(
        self, parts: list[str], source: str, timeout: float
    ) -> dict[str, str | None]:
        """Poll the parts until ``source`` is active on each; part → error (None: switched)."""
        deadline = time.monotonic() + timeout
        waiting = set(parts)
        while waiting and time.monotonic() < deadline:
            for p in sorted(waiting):
                try:
                    info = self.bus.call(
                        keys.part_rpc(self.d.robot, p), encode_request("info", log=0), timeout=1.0
                    )
                except RpcError:
                    continue
                if info.get("active_source") == source:
                    waiting.discard(p)
            if waiting:
                time.sleep(0.01)
        return {
            p: f"{source} sent no command to {p} within {timeout:.0f} s" if p in waiting else None
            for p in parts
        }

    def _set_active_source(self, part: str, source: str, timeout: float = 2.0) -> dict[str, Any]:
        assert self.bus is not None
        key = keys.part_rpc(self.d.robot, part)
        return self.bus.call(key, encode_request("set_active_source", source=source), timeout)

    # --- control requests ------------------------------------------------------------------

    def _answer(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        busy = self.busy
        try:
            request = decode_request(payload)
            op = self.ops.get(request.op)
            if op is None:
                raise RpcError(f"unknown op {request.op!r} (ops: {', '.join(self.ops)})")
            if request.op not in ("status", "down") and busy:
                raise RpcError(f"busy ({busy}); try again")
            reply = encode_reply(True, deployment=self.d.name, **op(request))
        except (ProtocolError, RpcError, StartError) as exc:
            reply = encode_reply(False, error=f"{self.d.name}: {exc}")
        except Exception as exc:
            log.exception("control request failed")
            reply = encode_reply(False, error=f"{self.d.name}: internal error: {exc}")
        finally:
            self.busy = busy
        query.reply(query.key_expr, reply)
        query.drop()

    def _unit(self, request: Request) -> Unit:
        name = request.string("name")
        unit = self.units.get(name)
        if unit is None or unit.spec is None:
            known = ", ".join(n for n, u in self.units.items() if u.spec)
            raise RpcError(f"no component {name!r} (components: {known})")
        return unit

    def _op_status(self, _request: Request) -> dict[str, Any]:
        now = time.monotonic()
        return {
            "run_dir": str(self.run_dir),
            "pid": os.getpid(),
            "busy": self.busy,
            "in_charge": dict(self.in_charge),
            "units": [u.status(now) for u in self.units.values()],
        }

    def _op_start(self, request: Request) -> dict[str, Any]:
        unit = self._unit(request)
        self.busy = f"starting {unit.name}"
        self._start(unit)
        return {"component": unit.status(time.monotonic())}

    def _op_stop(self, request: Request) -> dict[str, Any]:
        unit = self._unit(request)
        self.busy = f"stopping {unit.name}"
        if unit.state == "stopped":
            raise RpcError(f"{unit.name} is not running")
        self._stop(unit)
        orphaned = [part for part, name in self.in_charge.items() if name == unit.name]
        return {"component": unit.status(time.monotonic()), "parts_without_controller": orphaned}

    def _op_restart(self, request: Request) -> dict[str, Any]:
        unit = self._unit(request)
        self.busy = f"restarting {unit.name}"
        self._stop(unit)
        self._start(unit)
        return {"component": unit.status(time.monotonic())}

    def _op_down(self, _request: Request) -> dict[str, Any]:
        self.stopping.set()
        return {"pids": [u.child.pid for u in self.units.values() if u.child]}

    def _op_swap(self, request: Request) -> dict[str, Any]:
        part = request.string("part")
        kind = request.string("controller")
        if part not in PARTS:
            raise RpcError(f"unknown part {part!r} (parts: {', '.join(PARTS)})")
        self.busy = f"swapping {part} to {kind}"
        return self.swap(part, kind)

    def swap(self, part: str, kind: str) -> dict[str, Any]:
        """Hand ``part`` (and every other part the new controller commands) to the
        controller of ``kind`` (a ``controller`` label or a component name).

        The new controller is started and must be live and publishing its Belief (it has a
        state estimate) before the robot's active source changes; the old one is stopped
        only after. If the new one fails, the old one stays in charge and the error says why.
        """
        candidates = [
            u
            for u in self.units.values()
            if u.spec and part in u.spec.controls and kind in (u.spec.controller, u.name)
        ]
        if not candidates:
            kinds = sorted(
                {
                    u.spec.controller or u.name
                    for u in self.units.values()
                    if u.spec and part in u.spec.controls
                }
            )
            raise RpcError(f"no controller {kind!r} for {part} (this deployment has: {kinds})")
        new = candidates[0]
        assert new.spec is not None
        old = self.units.get(self.in_charge.get(part, ""))
        if old is new:
            raise RpcError(f"{new.name} is already in charge of {part}")
        if old is not None and old.spec is not None:
            left = [p for p in old.spec.controls if p not in new.spec.controls]
            if left:
                raise RpcError(
                    f"{new.name} does not command {left}: {old.name} would leave "
                    "them without a controller"
                )
        t0 = time.monotonic()
        belief = self.bus.subscribe(  # type: ignore[union-attr]
            keys.belief(new.name), Belief, lambda _k, _m: self.events.put(("belief", new.name))
        )
        try:
            if new.child is None:
                try:
                    self._start(new)
                except StartError as exc:
                    raise RpcError(f"{self._kept(old)}: {exc}") from None
            live = time.monotonic()
            new.belief_seen = False
            if not self.wait_until(
                lambda: new.belief_seen or new.state != "running", new.start_timeout_s
            ):
                self._stop(new)
                raise RpcError(
                    f"{self._kept(old)}: {new.name} published no belief "
                    f"(state estimate) on {keys.belief(new.name)} within "
                    f"{new.start_timeout_s:g} s"
                )
            if new.state != "running":
                why = new.why()
                self._stop(new)
                raise RpcError(f"{self._kept(old)}: {new.name} died: {why}")
        finally:
            belief.undeclare()
        ready = time.monotonic()
        switched = self._hand_over(list(new.spec.controls), old, new)
        handed = time.monotonic()
        if old is not None:
            self._stop(old)
        log.info(
            "swap %s: %s → %s (start %.2f s, estimate %.2f s, handover %.3f s)",
            part,
            old.name if old else None,
            new.name,
            live - t0,
            ready - live,
            handed - ready,
        )
        return {
            "from": old.name if old else None,
            "to": new.name,
            "parts": switched,
            "start_s": live - t0,
            "estimate_s": ready - live,
            "handover_s": handed - ready,
            "stop_old_s": time.monotonic() - handed,
        }

    def _restore(self, part: str, old: Unit | None) -> None:
        self.in_charge.pop(part, None)
        if old is None:
            return
        self.in_charge[part] = old.name
        try:
            self._set_active_source(part, old.name)
        except RpcError as exc:
            log.error("could not give %s back to %s: %s", part, old.name, exc)

    @staticmethod
    def _kept(old: Unit | None) -> str:
        return f"swap aborted, {old.name} stays in charge" if old else "swap aborted"


# --- command line ----------------------------------------------------------------------------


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
    args = parser.parse_args(argv)
    setup_logging("supervisor")
    try:
        deployment = load(resolve(args.file))
        if args.listen:
            deployment = deployment.with_router(listen=tuple(args.listen))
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
