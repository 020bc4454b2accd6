"""``aicub ps|start|stop|restart|swap|down``: steer a running supervisor from another terminal.

Each command sends one request to ``supervisor/<deployment>/rpc`` (every running supervisor
on the bus unless ``--deployment`` names one) and prints the answer. Bus options as for any
component (``--connect``, ``--user``, ``--password-file``, ``--tls-root-ca``), or ``-f FILE`` to
take the router endpoint, TLS files and (with ``--user``) the password from a deployment,
and to address that deployment's supervisor only (unless ``--deployment`` says otherwise).
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from deploy import security
from deploy.clock import one_line
from deploy.deployment import DeploymentError, load, resolve
from protocols import keys
from protocols.bus import Bus, BusOptions, RouterUnreachableError, connect_within, password_of
from protocols.codec import ProtocolError
from protocols.lockstep import ClockError, clock_call
from protocols.rpc import RpcError, encode_request
from protocols.services import SUPERVISOR, ComponentReply, DownReply, StatusReply, SwapReply

#: Seconds to wait for the answer: starting a component waits until it is live.
TIMEOUTS = {
    "status": 10.0,
    "stop": 30.0,
    "down": 30.0,
    "start": 180.0,
    "restart": 180.0,
    "swap": 180.0,
}


def _parser(prog: str, description: str, op: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=f"aicub {prog}", description=description)
    BusOptions.add_arguments(parser)
    parser.add_argument(
        "-f", "--file", help="take the bus settings and the deployment from this deployment file"
    )
    parser.add_argument(
        "--deployment", help="the supervisor of this deployment (default: -f's, else all)"
    )
    parser.add_argument(
        "--timeout", type=float, default=TIMEOUTS[op], help=f"s to wait (default {TIMEOUTS[op]:g})"
    )
    return parser


def _options(args: argparse.Namespace) -> tuple[BusOptions, str | None]:
    """The bus options, and the deployment whose supervisor to ask (None: every one)."""
    if not args.file:
        return BusOptions.from_args(args), args.deployment
    try:
        d = load(resolve(args.file))
    except DeploymentError as exc:
        raise SystemExit(f"aicub: {exc}") from None
    options = security.client_options(d, args.user, args.connect or d.router.client_endpoints())
    if args.password_file is not None or (args.user and options.password is None):
        # Not in the deployment's users file (or another one asked for): --password-file or
        # the terminal.
        options.password = password_of(args.user, args.password_file)
    return options, args.deployment or d.name


def connect(options: BusOptions, timeout_s: float = 5.0) -> Bus:
    """A session to the router, or SystemExit saying that it cannot be reached."""
    try:
        return connect_within(options, timeout_s)
    except RouterUnreachableError as exc:
        raise SystemExit(f"aicub: {exc}") from None


def request(
    bus: Bus, op: str, deployment: str | None, timeout: float, **fields: Any
) -> list[dict[str, Any]]:
    """Send ``op`` to the supervisor(s); every answer as a map (``ok`` false: ``error``)."""
    key = keys.supervisor_rpc(deployment) if deployment else keys.SUPERVISOR_RPC_ALL
    outcomes = bus.call_all(key, encode_request(op, **fields), timeout)
    return [{"ok": False, "error": str(o)} if isinstance(o, RpcError) else o for o in outcomes]


def _run(prog: str, description: str, op: str, argv: list[str] | None, **extra: Any) -> int:
    parser = _parser(prog, description, op)
    for name, help_text in extra.items():
        parser.add_argument(name, help=help_text)
    args = parser.parse_args(argv)
    fields = {name: getattr(args, name) for name in extra}
    options, deployment = _options(args)
    with connect(options) as bus:
        answers = request(bus, op, deployment, args.timeout, **fields)
        clock = robot_clock(bus) if op == "status" and answers else None
    if not answers:
        print(f"aicub {prog}: no supervisor answered (is `aicub up` running?)", file=sys.stderr)
        return 1
    ok = [a for a in answers if a["ok"]]
    for answer in ok or answers:
        _print(op, answer)
    if clock is not None:
        print(clock)
    return 0 if ok else 1


def robot_clock(bus: Bus) -> str:
    """One line on the robot's clock: its mode, sim time, pace and whom it waits on."""
    try:
        return one_line(clock_call(bus, "status", timeout=2.0))
    except ClockError as exc:
        return f"clock: no answer from the robot ({exc})"


def _print(op: str, answer: dict[str, Any]) -> None:
    if not answer["ok"]:
        print(f"error: {answer['error']}", file=sys.stderr)
        return
    try:
        reply = SUPERVISOR.parse_reply(op, answer)
    except ProtocolError as exc:  # a supervisor of another version
        print(f"error: unexpected reply ({exc})", file=sys.stderr)
        return
    match reply:
        case StatusReply():
            print(format_status(reply))
        case SwapReply():
            print(
                f"{reply.deployment}: {', '.join(reply.parts)}: {reply.previous} → {reply.to} "
                f"(new controller live after {reply.start_s:.2f} s, state estimate after "
                f"{reply.estimate_s:.2f} s more, handover {1000 * reply.handover_s:.0f} ms)"
            )
        case DownReply():
            print(f"{reply.deployment}: stopping (pids {reply.pids})")
        case ComponentReply(component=c):
            print(f"{reply.deployment}: {c.name} {c.state}" + (f" (pid {c.pid})" if c.pid else ""))
            if reply.parts_without_controller:
                print(f"  no controller now for: {', '.join(reply.parts_without_controller)}")


def format_status(status: StatusReply) -> str:
    lines = [
        f"deployment {status.deployment}  run {status.run_dir}  supervisor pid "
        f"{status.pid}" + (f"  ({status.busy})" if status.busy else "")
    ]
    rows = [("NAME", "STATE", "PID", "ALIVE", "RESTARTS", "UPTIME", "PARTS", "LAST EXIT")]
    for u in status.units:
        alive = "-" if u.alive is None else ("yes" if u.alive else "no")
        uptime = f"{u.uptime_s:.1f}s" if u.uptime_s is not None else "-"
        parts = [p + ("*" if status.in_charge.get(p) == u.name else "") for p in u.controls]
        rows.append(
            (
                u.name,
                u.state,
                str(u.pid or "-"),
                alive,
                str(u.restarts),
                uptime,
                ",".join(parts) or "-",
                u.failure or u.last_exit or "",
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]) - 1)]
    for r in rows:
        lines.append("  ".join(f"{x:<{w}}" for x, w in zip(r, widths, strict=False)) + "  " + r[-1])
    lines.append("(* = active source of that part)")
    return "\n".join(lines)


def main_ps(argv: list[str] | None = None) -> int:
    return _run("ps", "show the processes of the running deployment(s)", "status", argv)


def main_start(argv: list[str] | None = None) -> int:
    return _run(
        "start",
        "start a stopped component and wait until it is live",
        "start",
        argv,
        name="component name",
    )


def main_stop(argv: list[str] | None = None) -> int:
    return _run(
        "stop", "stop a component (SIGINT → SIGTERM → SIGKILL)", "stop", argv, name="component name"
    )


def main_restart(argv: list[str] | None = None) -> int:
    return _run(
        "restart", "stop a component and start it again", "restart", argv, name="component name"
    )


def main_swap(argv: list[str] | None = None) -> int:
    return _run(
        "swap",
        "hand a part to another controller while the robot runs",
        "swap",
        argv,
        part="the part, e.g. right_arm",
        controller="controller kind or component name",
    )


def main_down(argv: list[str] | None = None) -> int:
    """Stop the deployment and wait until its supervisor is gone."""
    parser = _parser("down", "stop every process of the running deployment(s)", "down")
    args = parser.parse_args(argv)
    options, deployment = _options(args)
    with connect(options) as bus:
        answers = request(bus, "down", deployment, args.timeout)
        if not answers:
            print("aicub down: no supervisor answered (is `aicub up` running?)", file=sys.stderr)
            return 1
        for answer in answers:
            _print("down", answer)
        # The supervisor stops its router last: no answer (or no router) means it is done.
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            if not request(bus, "status", deployment, timeout=1.0):
                return 0
            time.sleep(0.2)
    print("aicub down: a supervisor is still answering after 60 s", file=sys.stderr)
    return 1
