"""Poking the running robot from a shell, as ``ros2 topic pub``, ``ros2 service call``,
``ros2 param set`` and ``yarp rpc`` do.

- ``pub KEY JSON``: publish a message, checked against the key's message type first.
- ``call KEY JSON``: send any rpc request, print the reply as JSON.
- ``param list|get|set COMPONENT [NAME [VALUE]]``: a running controller's parameters.
- ``target CONTROLLER|PART X Y Z``: a reaching target (the shortcut for ``pub`` on the
  controller's target key), ``object X Y Z``: put the object there (the world's
  ``set_object``).
- ``fault KIND …``, ``fault clear [--id N]``, ``fault list``: inject a sensor fault in the
  robot server, end it, list the active ones (the world's ``inject_fault``, ``clear_fault``,
  ``info``).

Bad input (JSON that is not the key's type, an unknown operation or argument, a key nobody
serves, an unknown parameter or a value out of its range) is one line on standard error
naming what was wrong, exit status 1, and nothing sent to the robot, or refused by it.
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from deploy.tools import bus_parser, connect, describe
from protocols import keys
from protocols.arguments import number_above, whole_number
from protocols.bus import Bus
from protocols.codec import Message, ProtocolError
from protocols.joints import PARTS
from protocols.messages import ARMS, EYES, FAULT_KINDS, Belief, JointCommand, ParameterChange
from protocols.rpc import Request, RpcError, encode_request
from protocols.services import (
    PARAMS,
    SUPERVISOR,
    WORLD_RPC,
    Parameter,
    service_for,
)

#: Seconds ``aicub param set`` waits to see the change applied at a tick.
APPLIED_WAIT_S = 2.0


class ShellError(Exception):
    """Bad input or a refusal: the one line the tool prints before it exits with 1."""


def _run(prog: str, body: Callable[[], int]) -> int:
    try:
        return body()
    except ShellError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130  # as a shell reports a command ended by Ctrl-C


def _json_object(text: str, what: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ShellError(f"{what}: not JSON ({exc})") from None
    if not isinstance(value, dict):
        raise ShellError(f"{what}: expected a JSON object {{...}}, got {type(value).__name__}")
    return value


def _as_json(value: Any) -> str:
    return json.dumps(value, default=lambda v: v.hex() if isinstance(v, bytes) else str(v))


def robot_time(bus: Bus) -> float | None:
    """The robot's sim time now (its world's ``get_truth``), None if no robot answers."""
    try:
        truth = bus.call(keys.world_rpc(bus.robot), encode_request("get_truth"), timeout=2.0)
    except RpcError:
        return None
    return float(truth["t"])


# --- aicub pub --------------------------------------------------------------------------------


def message_from_json(key: str, fields: dict[str, Any]) -> tuple[type[Message], dict[str, Any]]:
    """The key's message type and ``fields`` checked against it (``t`` and ``seq`` may be
    missing: they are filled per message); raises ShellError naming what is wrong."""
    kind = keys.message_type_for(key)
    if kind is None:
        raise ShellError(f"{key}: no message type is declared for this key (protocols/keys.py)")
    known = {name for name in kind.json_schema()["properties"] if name != "v"}
    unknown = sorted(set(fields) - known - {"v"})
    if unknown:
        raise ShellError(
            f"{key}: {kind.__name__} has no field(s) {', '.join(map(repr, unknown))} "
            f"(its fields: {', '.join(sorted(known))})"
        )
    fields = {k: v for k, v in fields.items() if k != "v"}
    try:  # checked now, so that nothing is sent unless every message would be valid
        message = kind.from_dict({"t": 0.0, "seq": 0, **fields})
        if isinstance(message, JointCommand):  # as the robot checks it, or it is refused there
            keys.check_command(key, message)
    except ProtocolError as exc:
        raise ShellError(f"{key}: not a valid {kind.__name__}: {exc}") from None
    return kind, fields


def publish(
    bus: Bus, key: str, kind: type[Message], fields: dict[str, Any], count: int, rate: float | None
) -> int:
    """Publish ``count`` messages (0: until Ctrl-C) at ``rate`` Hz, each printed; ``t`` and
    ``seq`` filled where ``fields`` has none. Returns how many were sent."""
    sent = 0
    period = None if rate is None else 1.0 / rate
    next_at = time.monotonic()
    with contextlib.suppress(KeyboardInterrupt):
        while count == 0 or sent < count:
            t = fields.get("t")
            if t is None:
                t = robot_time(bus) or 0.0
            seq = fields["seq"] + sent if "seq" in fields else sent + 1
            message = kind.from_dict({**fields, "t": t, "seq": seq})
            bus.publish(key, message)
            sent += 1
            print(f"{key}: {describe(message)}", flush=True)
            if period is not None and (count == 0 or sent < count):
                next_at += period
                time.sleep(max(0.0, next_at - time.monotonic()))
    return sent


def main_pub(argv: list[str] | None = None) -> int:
    parser = bus_parser(
        "aicub pub",
        "Publish a message on KEY, checked against the key's message type (like ros2 topic "
        "pub). Omitted 't' is the robot's sim time when each message is sent (its world rpc "
        "get_truth; 0 if no robot answers); omitted 'seq' counts 1, 2, … (a given 'seq' is the "
        "first, the next ones count on from it). Example: aicub pub "
        'controllers/arm_ai/target \'{"space": "3d", "position": [-0.3, 0.1, 0.1]}\'',
    )
    parser.add_argument("key", help="the key, e.g. controllers/arm_ai/target")
    parser.add_argument("json", help="the message's fields as a JSON object")
    parser.add_argument("--rate", type=number_above(0, unit="Hz"), help="publish at this rate (Hz)")
    parser.add_argument(
        "--count",
        type=whole_number,
        help="messages to send (default 1; with --rate, 0: until Ctrl-C, the default)",
    )
    args = parser.parse_args(argv)

    def body() -> int:
        if any(c in args.key for c in "*$#?"):
            raise ShellError(f"{args.key}: a key to publish on has no wildcards")
        kind, fields = message_from_json(args.key, _json_object(args.json, "JSON"))
        count = args.count if args.count is not None else (0 if args.rate else 1)
        with connect(parser.prog, args) as bus:
            publish(bus, args.key, kind, fields, count, args.rate)
        return 0

    return _run(parser.prog, body)


# --- aicub call -------------------------------------------------------------------------------


def request_from_json(key: str, fields: dict[str, Any]) -> bytes:
    """The request's bytes, checked against the key's service when one is declared for it
    (another key's request goes as it is); raises ShellError naming what is wrong."""
    op = fields.get("op")
    if not isinstance(op, str):
        raise ShellError('JSON: expected an "op", e.g. \'{"op": "info"}\'')
    args = {k: v for k, v in fields.items() if k != "op"}
    service = service_for(key)
    if service is not None:
        try:
            service.parse(Request(op, args))
        except ProtocolError as exc:
            raise ShellError(f"{key}: {exc}") from None
    return encode_request(op, **args)


def call(bus: Bus, key: str, payload: bytes, timeout: float) -> dict[str, Any]:
    """The reply's map; raises ShellError with the server's refusal or nobody's answer."""
    started = time.monotonic()
    try:
        return bus.call(key, payload, timeout=timeout)
    except RpcError as exc:
        message = str(exc)
        # zenoh ends a query at once when no queryable matches the key, before the timeout.
        if _no_reply(exc) and time.monotonic() - started < timeout:
            message = "nobody serves this key (is the component running? aicub topics, aicub ps)"
        raise ShellError(message if message.startswith(key) else f"{key}: {message}") from None


def _no_reply(exc: RpcError) -> bool:
    """Whether the call got no reply at all (rather than a refusal): Bus.call's wording."""
    return "no reply within" in str(exc)


def main_call(argv: list[str] | None = None) -> int:
    parser = bus_parser(
        "aicub call",
        "Send an rpc request to KEY and print the reply as JSON on standard output (like ros2 "
        "service call, yarp rpc). The request is a JSON object with its 'op' and arguments; on "
        "a key of protocols/services.py it is checked before it is sent. Example: aicub call "
        'icubSim/right_arm/rpc \'{"op": "info"}\'',
    )
    parser.add_argument("key", help="the service's key, e.g. icubSim/world/rpc")
    parser.add_argument("json", help='the request, e.g. \'{"op": "get_truth"}\'')
    parser.add_argument(
        "--timeout", type=number_above(0, unit="seconds"), default=10.0, help="seconds to wait"
    )
    args = parser.parse_args(argv)

    def body() -> int:
        payload = request_from_json(args.key, _json_object(args.json, "JSON"))
        with connect(parser.prog, args) as bus:
            reply = call(bus, args.key, payload, args.timeout)
        print(_as_json(reply))
        return 0

    return _run(parser.prog, body)


# --- aicub param ------------------------------------------------------------------------------


def _parameter_line(p: Parameter) -> str:
    return f"{p.name:<26} {p.value:<12.6g} {p.unit:<10} {p.range_text():<10} {p.description}"


def _param_call(bus: Bus, component: str, op: str, **args: Any) -> dict[str, Any]:
    key = keys.params(component)
    try:
        return bus.call(key, encode_request(op, **args), timeout=5.0)
    except RpcError as exc:
        if _no_reply(exc):
            raise ShellError(
                f"no controller {component!r} answers on {key} (is it running? aicub ps)"
            ) from None
        raise ShellError(f"{component}: {str(exc).removeprefix(f'{key}: ')}") from None


def main_param(argv: list[str] | None = None) -> int:
    parser = bus_parser(
        "aicub param",
        "A running controller's parameters (like ros2 param): list them, get one, set one. "
        "A change is checked (a declared name, a number in its range) and takes effect at the "
        "controller's next tick (with --at T: its first tick at or after sim time T), is "
        "logged by the controller and published on controllers/<name>/param_changes, so it is "
        "in the record. In lockstep, use --at (or a paused clock) for a change at a known tick.",
    )
    parser.add_argument("action", choices=("list", "get", "set"))
    parser.add_argument("component", help="the controller's component name, e.g. arm_ai")
    parser.add_argument("name", nargs="?", help="the parameter (get, set)")
    parser.add_argument("value", nargs="?", help="its new value, a number (set)")
    parser.add_argument(
        "--at",
        type=number_above(0, inclusive=True, unit="seconds"),
        help="set: at the first tick at or after this sim time (s)",
    )
    args = parser.parse_args(argv)
    if args.action in ("get", "set") and args.name is None:
        parser.error(f"{args.action} needs the parameter's NAME")
    if args.action == "set" and args.value is None:
        parser.error("set needs NAME and VALUE")
    if args.action != "set" and (args.value is not None or args.at is not None):
        parser.error(f"{args.action} takes no VALUE or --at")

    def body() -> int:
        value = None
        if args.action == "set":
            try:
                value = float(args.value)
            except ValueError:
                raise ShellError(f"{args.name}: {args.value!r} is not a number") from None
            if not math.isfinite(value):
                raise ShellError(f"{args.name}: {args.value!r} is not a finite number")
        with connect(parser.prog, args) as bus:
            if args.action == "list":
                reply = PARAMS.parse_reply("list", _param_call(bus, args.component, "list"))
                if not reply.parameters:
                    print(f"{args.component} has no runtime parameters")
                for p in reply.parameters:
                    print(_parameter_line(p))
            elif args.action == "get":
                got = _param_call(bus, args.component, "get", name=args.name)
                reply = PARAMS.parse_reply("get", got)
                pending = f"  (pending: {reply.pending})" if reply.pending else ""
                print(_parameter_line(reply.parameter) + pending)
            else:
                set_parameter(bus, args.component, args.name, value, args.at)
        return 0

    return _run(parser.prog, body)


def set_parameter(bus: Bus, component: str, name: str, value: float, at: float | None) -> None:
    """Send the change, then say at which tick it was applied (seen on the change key)."""
    applied: list[ParameterChange] = []
    seen = threading.Event()

    def on_change(_key: str, change: ParameterChange) -> None:
        if change.name == name and change.value == value and not seen.is_set():
            applied.append(change)
            seen.set()

    bus.subscribe(keys.param_changes(component), ParameterChange, on_change)
    args = (
        {"name": name, "value": value} if at is None else {"name": name, "value": value, "at": at}
    )
    reply = PARAMS.parse_reply("set", _param_call(bus, component, "set", **args))
    when = f"at its first tick at or after t={at:g} s" if at is not None else "at its next tick"
    after = "" if reply.after is None else f" (after t={reply.after:.3f} s)"
    print(f"{component}: {name} {reply.previous:g} → {value:g} accepted, {when}{after}")
    if seen.wait(APPLIED_WAIT_S if at is None else 0.0):
        print(f"{component}: {name} = {value:g} from the tick at t={applied[0].t:.3f} s")
    elif at is None:
        print(f"{component}: not applied yet (no tick within {APPLIED_WAIT_S:g} s: clock paused?)")


# --- shortcuts: aicub target, aicub object ----------------------------------------------------


def controllers_of(bus: Bus, part: str) -> list[str]:
    """Every component a running deployment has controlling ``part`` (its supervisors'
    status); raises ShellError if no supervisor answers."""
    replies = bus.call_all(keys.SUPERVISOR_RPC_ALL, encode_request("status"), timeout=3.0)
    names: list[str] = []
    for reply in replies:
        if isinstance(reply, RpcError):
            continue
        status = SUPERVISOR.parse_reply("status", reply)
        names += [u.name for u in status.units if part in u.controls and u.name not in names]
    if not names:
        raise ShellError(
            f"no running deployment says which controllers command {part} (aicub up): "
            "name the controller instead, e.g. arm_ai"
        )
    return names


def _check_running(bus: Bus, name: str) -> None:
    """ShellError unless a component ``name`` is alive (a target to nobody is lost)."""
    alive = bus.alive_components()
    if name not in alive:
        raise ShellError(
            f"no component {name!r} is running (running: {', '.join(alive) or 'none'}; "
            f"or give a part: {', '.join(PARTS)})"
        )


def _check_space(bus: Bus, name: str, space: str, wait_s: float = 1.0) -> None:
    """ShellError if controller ``name``'s Beliefs say it works in another space than the
    target's (it would refuse the target); nothing to check when none comes within
    ``wait_s`` (a paused clock)."""
    beliefs: list[Belief] = []
    sub = bus.subscribe(keys.belief(name), Belief, lambda _key, b: beliefs.append(b))
    deadline = time.monotonic() + wait_s
    while not beliefs and time.monotonic() < deadline:
        time.sleep(0.02)
    sub.undeclare()
    if beliefs and beliefs[-1].space in ("3d", "2d") and beliefs[-1].space != space:
        want = "X Y Z (m)" if beliefs[-1].space == "3d" else "U V (px)"
        raise ShellError(
            f"{name} reaches in {beliefs[-1].space}: give {want}, not a {space} target"
        )


def main_target(argv: list[str] | None = None) -> int:
    parser = bus_parser(
        "aicub target",
        "Give an arm a reaching target: a Target on controllers/<name>/target (t: the robot's "
        "sim time now). NAME is a controller (arm_ai) or a part (right_arm: every "
        "controller of the running deployment that commands it, so that a swap keeps the "
        "target). Three numbers are a root-frame point in m (3-D), two a left-eye pixel (2-D).",
    )
    parser.add_argument("name", help="controller component or part, e.g. right_arm")
    parser.add_argument("position", nargs="+", type=float, help="X Y Z (m) or U V (px)")
    parser.add_argument(
        "--duration", type=number_above(0, unit="seconds"), help="how long the move should take"
    )
    args = parser.parse_args(argv)

    def body() -> int:
        if len(args.position) not in (2, 3):
            raise ShellError(f"position: expected X Y Z or U V, got {len(args.position)} numbers")
        fields: dict[str, Any] = {
            "space": "3d" if len(args.position) == 3 else "2d",
            "position": args.position,
        }
        if args.duration is not None:
            fields["duration"] = args.duration
        with connect(parser.prog, args) as bus:
            names = controllers_of(bus, args.name) if args.name in PARTS else [args.name]
            if args.name not in PARTS:
                _check_running(bus, args.name)
            for name in names:
                _check_space(bus, name, fields["space"])
                key = keys.target(name)
                kind, checked = message_from_json(key, fields)
                publish(bus, key, kind, checked, count=1, rate=None)
        return 0

    return _run(parser.prog, body)


def main_object(argv: list[str] | None = None) -> int:
    parser = bus_parser(
        "aicub object",
        "Put the object at X Y Z (root frame, m): the world's set_object. For a path, "
        'aicub call <robot>/world/rpc \'{"op": "set_object", "waypoints": [...], '
        '"times": [...]}\'.',
    )
    for axis in ("x", "y", "z"):
        parser.add_argument(axis, type=float, help=f"{axis} of the object's centre (m)")
    args = parser.parse_args(argv)

    def body() -> int:
        with connect(parser.prog, args) as bus:
            key = keys.world_rpc(bus.robot)
            request = {"op": "set_object", "position": [args.x, args.y, args.z]}
            print(_as_json(call(bus, key, request_from_json(key, request), timeout=10.0)))
        return 0

    return _run(parser.prog, body)


# --- aicub fault --------------------------------------------------------------------------------


def fault_request(args: Any) -> dict[str, Any]:
    """``aicub fault KIND``'s world request (SI units), checked as the robot checks it;
    raises ShellError naming what is wrong."""
    fields: dict[str, Any] = {"kind": args.kind}
    if args.joints:
        fields["joints"] = [j if "/" in j else f"{args.part}/{j}" for j in args.joints]
    if args.eyes:
        fields["eyes"] = args.eyes
    if args.arms:
        fields["arms"] = args.arms
    for name in ("bias", "sigma"):
        degrees = getattr(args, f"{name}_deg")
        if degrees is not None:
            if not math.isfinite(degrees):
                raise ShellError(f"--{name}-deg {degrees}: not a finite angle")
            fields[name] = math.radians(degrees)
    if args.duration is not None:
        fields["duration"] = args.duration
    try:
        WORLD_RPC.parse(Request("inject_fault", fields))
    except ProtocolError as exc:
        raise ShellError(str(exc)) from None
    return fields


def main_fault(argv: list[str] | None = None) -> int:
    parser = bus_parser(
        "aicub fault",
        "Inject a sensor fault in the robot server from its next physics step, for --duration "
        "sim seconds or until cleared: encoder_stuck, encoder_bias (--bias-deg), "
        "encoder_noise (--sigma-deg) on --joints; eye_black, eye_frozen on --eyes; "
        "marker_hidden (the hand marker unseen by both eyes). 'aicub fault clear [--id N]' ends "
        "one or all, 'aicub fault list' shows the active ones. Each onset and end is a "
        "SensorFault on <robot>/world/faults, in the record. Example: aicub fault "
        "encoder_stuck --joints elbow --duration 2",
    )
    parser.add_argument("kind", choices=(*FAULT_KINDS, "clear", "list"))
    parser.add_argument("--joints", nargs="+", metavar="JOINT", help="joints of --part, or ids")
    parser.add_argument(
        "--part", default="right_arm", choices=PARTS, help="the part of bare joint names"
    )
    parser.add_argument("--eyes", nargs="+", choices=EYES, help="eye faults: which eyes")
    parser.add_argument("--arms", nargs="+", choices=ARMS, help="marker_hidden: whose marker")
    parser.add_argument("--bias-deg", type=float, help="encoder_bias: the offset (deg)")
    parser.add_argument("--sigma-deg", type=float, help="encoder_noise: σ of the burst (deg)")
    parser.add_argument("--duration", type=float, help="sim seconds (default: until cleared)")
    parser.add_argument("--id", type=int, help="clear: the fault to end (default: all)")
    args = parser.parse_args(argv)

    def body() -> int:
        if args.kind == "clear":
            request = {"op": "clear_fault", **({} if args.id is None else {"id": args.id})}
        elif args.kind == "list":
            request = {"op": "info"}
        else:
            request = {"op": "inject_fault", **fault_request(args)}
        with connect(parser.prog, args) as bus:
            key = keys.world_rpc(bus.robot)
            reply = call(bus, key, request_from_json(key, request), timeout=10.0)
        if args.kind == "list":
            for fault in reply["faults"]:
                print(_as_json(fault))
        elif args.kind == "clear":
            print(f"ended {reply['cleared'] or 'none'} at the step after t={reply['t']:.3f} s")
        else:
            print(f"fault {reply['id']} ({args.kind}) from the step after t={reply['t']:.3f} s")
        return 0

    return _run(parser.prog, body)
