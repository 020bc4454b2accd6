"""The bus: a zenoh session with typed publish/subscribe/rpc and counted bad input.

Every component reaches one router (``aicub router``), multicast scouting off, explicit
endpoints: as a zenoh *client*, every message through the router, or with ``direct`` (a
deployment on one host without authentication does it) as a *peer* that also links straight
to the other peers, as YARP ports connect to each other once the name server introduced them:
the router then introduces the peers (gossip) and serves the clients, and a message between
two peers crosses no third process.

Quality of service per key kind: commands travel at real-time priority and are never dropped;
states, observations and beliefs are interactive and never dropped either; images are bulk
data that may be dropped under congestion so that nothing waits behind them.
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import json
import logging
import re
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import Future
from dataclasses import dataclass, field, replace
from typing import Any, TypeVar

import zenoh

from protocols import keys, secrets
from protocols.codec import Message, ProtocolError
from protocols.keys import is_clock_key
from protocols.lockstep import Ledger
from protocols.rpc import Request, RpcError, decode_reply, decode_request, encode_reply

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: Transmission queue sizes (batches) per zenoh priority, raised from the default of 2.
TX_QUEUE_BATCHES = {"real_time": 8, "interactive_high": 16, "data": 16}
#: Samples an :class:`Inbox` holds per subscription by default (about 10 s of a 100 Hz state).
INBOX_CAPACITY = 1024

log = logging.getLogger("aicub.bus")
M = TypeVar("M", bound=Message)

#: Where a peer listens for the other peers' direct links: loopback only, on a port the kernel
#: picks (the router tells the others where).
PEER_LISTEN = "tcp/127.0.0.1:0"

#: ``<protocol>/<address>:<port>``, e.g. tcp/127.0.0.1:7447, tls/robot.lan:7447, tcp/[::1]:7447.
_ENDPOINT = re.compile(r"^[a-z0-9]+/.+:(?P<port>\d+)$")


def endpoint_problem(text: str) -> str | None:
    """Why ``text`` is not a zenoh endpoint ``<protocol>/<address>:<port>`` (None: it is one).

    For command-line and configuration checks, before a session is opened on it (zenoh itself
    accepts almost any ``<protocol>/<anything>`` and fails only when it connects).
    """
    found = _ENDPOINT.match(text)
    if found is None or int(found["port"]) > 65535:
        return f"{text!r} is not a zenoh endpoint like {DEFAULT_ENDPOINT}"
    return None


def endpoint_address(endpoint: str) -> tuple[str, str, str]:
    """An endpoint's protocol, host (an IPv6 address without its brackets) and port."""
    protocol, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    return protocol, host.strip("[]"), port


def is_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` is on this host's loopback (tcp/127.0.0.1:7447, tcp/[::1]:7447,
    tcp/localhost:7447)."""
    host = endpoint_address(endpoint)[1]
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name
        return False


#: zenoh config paths whose entries secure a session: beside them a session stays a client.
SECURING_CONFIG = ("transport/auth", "transport/link/tls")


def direct_links_problem(connect: list[str], secured: bool) -> str | None:
    """Why a session may not link directly to the other peers (None: it may).

    Direct links are for one host and an open bus: the router's authentication, TLS and
    access control (``secured``) see only what passes through the router, and the peers listen
    on plain TCP on loopback.
    """
    if secured:
        return (
            "direct links would bypass the router's authentication, TLS and access control"
            " (with those every message goes through the router)"
        )
    far = [e for e in connect if not (e.startswith("tcp/") and is_loopback(e))]
    if far:
        return f"direct links are for one host: {far[0]!r} is not a tcp/ loopback endpoint"
    return None


def endpoint_argument(text: str) -> str:
    """An argparse ``type`` for endpoint options: the endpoint, or the reason it is not one."""
    problem = endpoint_problem(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return text


def zenoh_reason(exc: zenoh.ZError) -> str:
    """zenoh's message without the Rust source location it appends."""
    return str(exc).split(" at /")[0]


def key_expression_problem(text: str) -> str | None:
    """Why ``text`` is not a zenoh key expression (None: it is one).

    For command-line and configuration checks, before a session is opened on it: zenoh's own
    parser decides (its message without the source location it appends).
    """
    try:
        zenoh.KeyExpr(text)
    except zenoh.ZError as exc:
        return f"{text!r} is not a zenoh key expression ({zenoh_reason(exc)})"
    return None


class RouterUnreachableError(ConnectionError):
    """No router accepted the session in time; the message names the endpoints and why."""


@dataclass
class BusOptions:
    """How a component reaches the bus (from the CLI or a deployment file)."""

    connect: list[str] = field(default_factory=lambda: [DEFAULT_ENDPOINT])
    robot: str = keys.DEFAULT_ROBOT
    user: str | None = None
    password: str | None = None
    tls_root_ca: str | None = None
    #: A peer linked straight to the other peers of this host (see the module's docstring).
    direct: bool = False
    #: Extra zenoh config entries, path → JSON value (e.g. ``{"transport/link/tx/lease": 1000}``).
    extra: dict[str, Any] = field(default_factory=dict)

    @staticmethod
    def add_arguments(parser: argparse.ArgumentParser) -> None:
        parser.add_argument(
            "--connect",
            action="append",
            type=endpoint_argument,
            metavar="ENDPOINT",
            help=f"zenoh router endpoint (repeatable; default {DEFAULT_ENDPOINT})",
        )
        parser.add_argument("--robot", default=keys.DEFAULT_ROBOT, help="robot key prefix")
        parser.add_argument("--user", help="zenoh user name (usrpwd authentication)")
        parser.add_argument(
            "--password-file",
            metavar="FILE",
            help="file holding --user's zenoh password, readable by its owner only (mode 0600);"
            " without it the password is asked on the terminal (never give it as an argument:"
            " every local user can read a command line)",
        )
        # Declared so that it is refused as itself (argparse would take it as an abbreviation
        # of --password-file), without echoing the password.
        parser.add_argument("--password", action=_RefusedPassword, help=argparse.SUPPRESS)
        parser.add_argument("--tls-root-ca", help="root CA certificate for tls/ endpoints")
        parser.add_argument(
            "--direct",
            action="store_true",
            help="link straight to the other peers on this host (the router introduces them)"
            " instead of sending every message through the router; loopback endpoints and no"
            " --user or TLS only",
        )
        parser.add_argument(
            "--zenoh-config",
            action="append",
            default=[],
            metavar="PATH=JSON",
            help="extra zenoh config entry, e.g. transport/link/tx/lease=1000",
        )

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> BusOptions:
        extra: dict[str, Any] = {}
        for item in args.zenoh_config:
            path, sep, value = item.partition("=")
            if not sep:
                raise SystemExit(f"--zenoh-config {item!r}: expected PATH=JSON")
            try:
                extra[path] = json.loads(value)
            except json.JSONDecodeError as exc:
                raise SystemExit(f"--zenoh-config {item!r}: value is not JSON ({exc})") from None
            try:  # zenoh's own check of the path and the value's type, on a scratch config
                zenoh.Config().insert_json5(path, json.dumps(extra[path]))
            except zenoh.ZError as exc:
                raise SystemExit(f"--zenoh-config {item!r}: {zenoh_reason(exc)}") from None
        if "transport/auth/usrpwd/password" in extra:
            raise SystemExit(
                "--zenoh-config transport/auth/usrpwd/password: a password on the command line"
                " is readable by every local user; give --password-file FILE"
            )
        connect = args.connect or [DEFAULT_ENDPOINT]
        if args.direct and (
            problem := direct_links_problem(
                connect,
                secured=bool(args.user or args.tls_root_ca)
                or any(path.startswith(SECURING_CONFIG) for path in extra),
            )
        ):
            raise SystemExit(f"--direct: {problem}")
        return cls(
            connect=connect,
            robot=args.robot,
            user=args.user,
            password=password_of(args.user, args.password_file),
            tls_root_ca=args.tls_root_ca,
            direct=args.direct,
            extra=extra,
        )

    def zenoh_config(
        self, mode: str | None = None, listen: list[str] | None = None
    ) -> zenoh.Config:
        """The session's config: a client, or a peer with ``direct`` (listening on
        :data:`PEER_LISTEN`). A ``mode`` given (the router's, a test's own peer) is used as it
        is, with ``listen``, and ``direct`` is not looked at."""
        if mode is None:
            mode = "peer" if self.direct else "client"
            listen = [PEER_LISTEN] if self.direct else None
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        # Gossip is how the router tells the peers of each other.
        conf.insert_json5("scouting/gossip/enabled", "false" if mode == "client" else "true")
        if listen is not None:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        if mode != "router":
            # Keep retrying the router forever: a component outlives a router restart.
            conf.insert_json5("connect/timeout_ms", "-1")
            conf.insert_json5("connect/exit_on_failure", "false")
        # All parts' states go out in the same instant, and a camera frame is ~4 batches:
        # zenoh's default queues (2 batches) drop such bursts on a loaded machine.
        for queue, batches in TX_QUEUE_BATCHES.items():
            conf.insert_json5(f"transport/link/tx/queue/size/{queue}", str(batches))
        if self.user is not None:
            conf.insert_json5("transport/auth/usrpwd/user", json.dumps(self.user))
            conf.insert_json5("transport/auth/usrpwd/password", json.dumps(self.password or ""))
        if self.tls_root_ca is not None:
            conf.insert_json5(
                "transport/link/tls/root_ca_certificate", json.dumps(self.tls_root_ca)
            )
        for path, value in self.extra.items():
            conf.insert_json5(path, json.dumps(value))
        return conf


class _RefusedPassword(argparse.Action):
    def __call__(self, parser: argparse.ArgumentParser, *_args: object, **_kw: object) -> None:
        parser.error(
            "--password is not accepted (every local user can read a command line):"
            " give --password-file FILE, or none to be asked on the terminal"
        )


def password_of(user: str | None, password_file: str | None) -> str | None:
    """``user``'s password from ``password_file``, else asked on the terminal (None without a
    user); SystemExit naming the file or the user when there is none to be had."""
    try:
        if password_file is not None:
            return secrets.read_password_file(password_file)
        return None if user is None else secrets.ask_password(user)
    except secrets.SecretFileError as exc:
        raise SystemExit(str(exc)) from None


class Rejections:
    """Counts bad input per key and logs it at most once per ``interval`` seconds per key."""

    def __init__(self, interval: float = 1.0) -> None:
        self.interval = interval
        self.counts: dict[str, int] = {}
        self._last_log: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._lock = threading.Lock()

    def reject(self, key: str, reason: str) -> None:
        now = time.monotonic()
        with self._lock:
            self.counts[key] = self.counts.get(key, 0) + 1
            if now - self._last_log.get(key, -1e9) < self.interval:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                return
            suppressed = self._suppressed.pop(key, 0)
            self._last_log[key] = now
        more = f" (+{suppressed} more since last report)" if suppressed else ""
        log.error("rejected message on %s: %s%s", key, reason, more)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)


def qos_for(key: str) -> dict[str, Any]:
    """Publisher QoS by key kind (see the module docstring)."""
    if "/command/" in key:
        return {
            "priority": zenoh.Priority.REAL_TIME,
            "congestion_control": zenoh.CongestionControl.BLOCK,
            "express": True,
        }
    if "/cam/" in key:
        return {"priority": zenoh.Priority.DATA, "congestion_control": zenoh.CongestionControl.DROP}
    # States, observations and beliefs are small: losing one costs a controller a cycle,
    # while waiting for room costs microseconds. Only bulk images may be dropped. Not express:
    # zenoh then batches what is published together (the robot's seven readings of an
    # instant, a controller's belief and done) into one frame, which costs every receiver
    # one wake-up instead of several; a message published alone goes out at once either way
    # (docs/PERFORMANCE.md, "Batching").
    return {
        "priority": zenoh.Priority.INTERACTIVE_HIGH,
        "congestion_control": zenoh.CongestionControl.BLOCK,
    }


class Bus:
    """A component's zenoh session with typed helpers. Close it (or use ``with``)."""

    def __init__(self, options: BusOptions, session: zenoh.Session | None = None) -> None:
        self.options = options
        self.robot = options.robot
        self.session = session or zenoh.open(options.zenoh_config())
        self.rejections = Rejections()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list[Any] = []
        self._lock = threading.Lock()
        #: Lockstep delivery accounting (:mod:`protocols.lockstep`); None in realtime.
        self.ledger: Ledger | None = None
        self._listening: list[str] = []

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for entity in reversed(self._declared):
            with contextlib.suppress(Exception):  # already gone with the session
                entity.undeclare()
        self._declared.clear()
        self._publishers.clear()
        self.session.close()

    # --- publish / subscribe ---------------------------------------------------------------

    def lockstep(self, producer: str) -> Ledger:
        """Number what this session publishes and track what it receives, as ``producer``
        (the lockstep clock's delivery accounting); from then on nothing is dropped."""
        with self._lock:
            if self.ledger is None:
                self.ledger = Ledger(producer)
                for expression in self._listening:
                    self.ledger.listen(expression)
            return self.ledger

    def _listen(self, key: str) -> None:
        with self._lock:
            self._listening.append(key)
            if self.ledger is not None:
                self.ledger.listen(key)

    def _received(self, sample: zenoh.Sample) -> None:
        if self.ledger is not None:
            attachment = sample.attachment
            self.ledger.received(
                str(sample.key_expr), None if attachment is None else attachment.to_bytes()
            )

    def publisher(self, key: str) -> zenoh.Publisher:
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                qos = qos_for(key)
                if self.ledger is not None:  # in lockstep a dropped image stalls the clock
                    qos["congestion_control"] = zenoh.CongestionControl.BLOCK
                pub = self.session.declare_publisher(key, **qos)
                self._publishers[key] = pub
                self._declared.append(pub)
            return pub

    def publish(self, key: str, message: Message | bytes) -> None:
        """Publish on ``key``; in lockstep numbered (the clock's own traffic is not)."""
        payload = message if isinstance(message, bytes) else message.encode()
        publisher = self.publisher(key)
        ledger = self.ledger
        if ledger is None or is_clock_key(key):
            publisher.put(payload)
            return
        with ledger.send_lock:
            publisher.put(payload, attachment=ledger.stamp(key))

    def subscribe(
        self,
        key: str,
        message_type: type[M],
        callback: Callable[[str, M], None],
        validate: Callable[[str, M], None] | None = None,
        inbox: Inbox | None = None,
    ) -> zenoh.Subscriber:
        """Decode every sample on ``key`` as ``message_type`` and pass good ones to ``callback``.

        A sample that fails to decode, or that ``validate`` rejects with ProtocolError, is
        counted and logged (rate-limited) and never reaches the callback. The callback runs in
        zenoh-python's callback thread as each sample arrives, or, with ``inbox``, in the
        thread that calls :meth:`Inbox.take` (see there).
        """

        def handle(sample: zenoh.Sample) -> None:
            k = str(sample.key_expr)
            try:
                msg = message_type.decode(sample.payload.to_bytes())
                if validate is not None:
                    validate(k, msg)
            except ProtocolError as exc:
                self.rejections.reject(k, str(exc))
                return
            try:
                callback(k, msg)
            except Exception:
                log.exception("handler for %s failed", k)

        return self._declare(key, handle, inbox)

    def subscribe_raw(
        self, key: str, callback: Callable[[zenoh.Sample], None], inbox: Inbox | None = None
    ) -> zenoh.Subscriber:
        """Pass every sample on ``key`` to ``callback`` as it is (with ``inbox``: at its take)."""
        return self._declare(key, callback, inbox)

    def _declare(
        self, key: str, handle: Callable[[zenoh.Sample], None], inbox: Inbox | None
    ) -> zenoh.Subscriber:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                handle(sample)
            finally:  # received only once handled: a lockstep tick then sees it stored
                self._received(sample)

        if inbox is None:
            sub = self.session.declare_subscriber(key, on_sample)
        else:
            sub = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(inbox.capacity))
            inbox.add(sub, on_sample)
        self._declared.append(sub)
        self._listen(key)
        return sub

    # --- rpc -------------------------------------------------------------------------------

    def serve(
        self, key: str, handler: Callable[[Request], dict[str, Any] | Future[dict[str, Any]]]
    ) -> zenoh.Queryable:
        """Answer requests on ``key``: the handler's dict becomes an ``ok`` reply; a
        ProtocolError or RpcError it raises becomes ``ok: false`` with the message. A handler
        whose work runs elsewhere (the robot server's physics thread) returns a Future: the
        reply goes out when it completes, so zenoh's receive task never waits for it."""

        def respond(
            query: zenoh.Query, outcome: Callable[[], dict[str, Any] | Future[dict[str, Any]]]
        ) -> None:
            k = str(query.key_expr)
            try:
                answer = outcome()
                if isinstance(answer, Future):
                    answer.add_done_callback(lambda done: respond(query, done.result))
                    return
                reply = encode_reply(True, **answer)
            except (ProtocolError, RpcError) as exc:
                self.rejections.reject(k, str(exc))
                reply = encode_reply(False, error=str(exc))
            except Exception as exc:
                log.exception("rpc handler for %s failed", k)
                reply = encode_reply(False, error=f"internal error: {exc}")
            # zenoh sends the querier its "final" only when the query is dropped; left to
            # Python, an exception's traceback cycle keeps it until the cyclic GC, and the
            # caller (consolidating replies until the final) waits seconds or times out.
            with query:
                query.reply(query.key_expr, reply)

        def on_query(query: zenoh.Query) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            respond(query, lambda: handler(decode_request(payload)))

        queryable = self.session.declare_queryable(key, on_query)
        self._declared.append(queryable)
        return queryable

    def call(self, key: str, payload: bytes, timeout: float = 2.0) -> dict[str, Any]:
        """Send a request and return the first reply's map; raises RpcError."""
        outcome = self.call_each({key: payload}, timeout)[key]
        if isinstance(outcome, RpcError):
            raise outcome
        return outcome

    def call_each(
        self, requests: Mapping[str, bytes], timeout: float = 2.0
    ) -> dict[str, dict[str, Any] | RpcError]:
        """Send each key its request, all at once (so that their servers work in parallel),
        then wait for every first reply: key → the reply's map, or the RpcError it came to."""
        pending = {
            key: self.session.get(key, payload=payload, timeout=timeout)
            for key, payload in requests.items()
        }
        outcomes: dict[str, dict[str, Any] | RpcError] = {}
        for key, replies in pending.items():
            outcomes[key] = RpcError(
                f"{key}: no reply within {timeout} s (is the component running?)"
            )
            for reply in replies:
                outcomes[key] = _outcome(key, reply)
                break
        return outcomes

    def call_all(self, key: str, payload: bytes, timeout: float) -> list[dict[str, Any] | RpcError]:
        """Send a request to every queryable on ``key`` (e.g. every supervisor of
        ``supervisor/*/rpc``, not only the nearest) and gather all their replies until
        ``timeout``: each reply's map, or the RpcError it came to."""
        replies = self.session.get(
            key,
            payload=payload,
            timeout=timeout,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
        )
        return [_outcome(key, reply) for reply in replies]

    # --- liveliness ------------------------------------------------------------------------

    def announce(self, component: str) -> zenoh.LivelinessToken:
        token = self.session.liveliness().declare_token(keys.alive(component))
        self._declared.append(token)
        return token

    def alive_components(self, timeout: float = 1.0) -> list[str]:
        prefix = keys.alive("")
        names = []
        for reply in self.session.liveliness().get(keys.ALIVE_ALL, timeout=timeout):
            if reply.ok is not None:
                names.append(str(reply.ok.key_expr).removeprefix(prefix))
        return sorted(names)


class Inbox:
    """Samples that wait in zenoh's ring channels until their consumer's thread takes them.

    Why: a plain subscription (:meth:`Bus.subscribe` without ``inbox``) wakes zenoh-python's
    callback thread and hands it Python's lock for every sample: about half of the ~45 µs of
    CPU a message costs a Python subscriber (docs/PERFORMANCE.md, "CPU budget").
    Here zenoh's own receive thread only appends each sample to its subscription's channel
    (no Python runs), and the consumer handles everything waiting in one go, in its own
    thread, once per unit of its work: a control tick, an image pair, a recorder's take.

    Subscribe into it with ``Bus.subscribe(..., inbox=inbox)`` or ``Bus.subscribe_raw``;
    :meth:`take` then decodes, checks and hands on each sample exactly as the subscription
    would have on arrival, each subscription's in arrival order, and only then counts it as
    received for the lockstep clock (:class:`~protocols.lockstep.Ledger`): a tick's inputs
    are in once they are taken, so a participant takes its inbox while it waits for them
    (``Participant.next_tick(..., take=inbox.take)``).

    A consumer that stops taking holds nobody back: once a subscription's channel holds
    ``capacity`` samples, each new one pushes out its oldest. A channel that waited for room
    instead (a FIFO) made zenoh's receive thread wait, and with it the router's traffic to
    every session, publishers that block on congestion (states, commands) included, until
    zenoh closed the stuck link ~5 s later: one hung controller froze the robot. Size it for
    many times what arrives between two takes (a tick, a pair: a handful per key), so that a
    consumer that takes loses nothing; in lockstep a lost sample would show as a tick's input
    that never arrives (the ledger's delivery timeout), never as a different result. What a
    subscription holds when it is undeclared is gone with it.

    Take it from one thread at a time (a lock makes sure).
    """

    def __init__(self, capacity: int = INBOX_CAPACITY) -> None:
        if capacity <= 0:
            raise ValueError("capacity must be positive")
        self.capacity = capacity
        self._subscriptions: list[tuple[Any, Callable[[zenoh.Sample], None]]] = []
        self._lock = threading.Lock()

    def add(self, subscriber: zenoh.Subscriber, handle: Callable[[zenoh.Sample], None]) -> None:
        """A subscriber declared on a ``RingChannel(self.capacity)`` and what a sample of it
        is handed to (:meth:`Bus.subscribe` calls this)."""
        with self._lock:
            self._subscriptions.append((subscriber.handler, handle))

    def take(self) -> int:
        """Handle, in this thread, the samples waiting in every subscription, oldest first,
        at most ``capacity`` of each (so that a take ends however fast they come); returns
        how many. An exception from a raw callback ends the take (the sample counted as
        received, the rest still waiting) and reaches the caller."""
        taken = 0
        with self._lock:
            for channel, handle in self._subscriptions:
                receive = channel.try_recv
                for _ in range(self.capacity):
                    try:
                        sample = receive()
                    except zenoh.ZError:  # undeclared
                        break
                    if sample is None:
                        break
                    taken += 1
                    handle(sample)
        return taken


def _outcome(key: str, reply: zenoh.Reply) -> dict[str, Any] | RpcError:
    """A reply's map, or the RpcError it is (``ok: false``, or an error from zenoh)."""
    try:
        if reply.ok is None:
            raise RpcError(f"{key}: {reply.err.payload.to_bytes().decode(errors='replace')}")
        return decode_reply(reply.ok.payload.to_bytes())
    except RpcError as exc:
        return exc


def connect_within(options: BusOptions, timeout_s: float) -> Bus:
    """A bus on the router, or RouterUnreachableError once ``timeout_s`` passed without one.

    For tools and the supervisor, which have nothing to do without a router; a component
    (``Bus(options)``) waits for its router forever instead.
    """
    give_up = {"connect/timeout_ms": round(1000 * timeout_s), "connect/exit_on_failure": True}
    config = replace(options, extra=options.extra | give_up).zenoh_config()
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        where = ", ".join(options.connect)
        raise RouterUnreachableError(
            f"cannot reach the router at {where} ({zenoh_reason(exc)})"
        ) from None
    return Bus(options, session)
