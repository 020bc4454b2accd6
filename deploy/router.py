"""``aicub router``: a zenoh session in router mode (no zenohd binary is needed).

Its log has zenoh's own lines for each accepted connection (with the client's address) and
each refused login (wrong user or password), so that an intrusion attempt leaves a trace;
``RUST_LOG`` replaces that filter.

With access control on, it also logs each message the access control drops, naming the key,
the user and the kind of message, at most once a second per key and user (the lines in
between are counted, ``+N more since last report``). zenoh reports its decisions only at
trace level, one line for every message it checks, allowed or not: the router turns its own
standard output (where zenoh writes) into a pipe, keeps the denials and passes every other
line through unchanged.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import os
import re
import threading
from collections.abc import Callable
from dataclasses import replace

import zenoh

from protocols.bus import DEFAULT_ENDPOINT, BusOptions, Rejections, endpoint_argument, zenoh_reason
from protocols.component import install_stop_signals, setup_logging

#: zenoh's log filter: errors, plus connections accepted and logins refused.
ZENOH_LOG = "error,zenoh_transport::unicast::establishment::accept=debug"
#: zenoh's access-control decisions and drops (trace: a line for each message checked).
ACL_LOG = "zenoh::net::routing::interceptor=trace"
#: A zenoh log line (NO_COLOR): time, level, thread, target, text.
LOG_LINE = re.compile(
    r"^\S+\s+(?P<level>[A-Z]+)\s+(?P<thread>.*?ThreadId\(\d+\))\s+(?P<target>[\w:]+): (?P<text>.*)$"
)
#: A decision, per subject ("<zid> on Interface(lo)+Username(u)+… is unauthorized to Put
#: (ingress) on <key>") or cached for the client's declared key ("Using cached result: <zid>
#: is unauthorized to …"). A subject's "unauthorized" is not the verdict: another subject of
#: the same user may allow the message. Only "Msg intercepted!" right after it, on the same
#: thread, says that the message was dropped.
DECISION = re.compile(
    r"^(?:Using cached result: )?(?P<zid>[0-9a-f]+)(?: on (?P<subject>\S+))? is "
    r"(?P<verdict>authorized|unauthorized) to (?P<message>.+?) on (?P<key>\S+)$"
)
USERNAME = re.compile(r"Username\((?P<user>[^)]*)\)")
INTERCEPTOR = "zenoh::net::routing::interceptor"
DROPPED = "Msg intercepted!"
#: Distinct (key, user) pairs with their own count; beyond, a user's denials are counted
#: together (an intruder putting on ever new keys must not grow the router's memory).
MAX_DENIED_KEYS = 1000
#: Client ids remembered with their user name (the oldest are forgotten first).
MAX_CLIENTS = 4096
#: Bytes zenoh may write ahead of the reader before it blocks (≈ 4000 lines).
PIPE_BYTES = 1 << 20


class DenialLog:
    """Reads zenoh's access-control trace and logs each dropped message, rate-limited per key
    and user (``Rejections``: once a second, then ``+N more since last report``).

    A dropped message is the last decision line of its thread before "Msg intercepted!"; its
    user is in that line (per-subject decision) or was learnt from an earlier line naming the
    same client id (a cached decision names only the id).
    """

    def __init__(self, interval: float = 1.0, max_keys: int = MAX_DENIED_KEYS) -> None:
        self.rejections = Rejections(interval)
        self.max_keys = max_keys
        self._users: dict[str, str] = {}  # client zid → user name
        self._last: dict[str, re.Match[str] | None] = {}  # thread → its last decision

    def line(self, text: str) -> bool:
        """Take one line of zenoh's log; True if it was access-control trace (consumed)."""
        found = LOG_LINE.match(text.rstrip())
        if (
            found is None
            or found["level"] != "TRACE"
            or not found["target"].startswith(INTERCEPTOR)
        ):
            return False
        thread, body = found["thread"], found["text"]
        if body == DROPPED:
            decision = self._last.pop(thread, None)
            if decision is not None and decision["verdict"] == "unauthorized":
                self._dropped(decision)
            return True
        decision = DECISION.match(body)
        self._last[thread] = decision
        if decision is not None and decision["subject"]:
            user = USERNAME.search(decision["subject"])
            if user is not None and decision["zid"] not in self._users:
                if len(self._users) >= MAX_CLIENTS:
                    del self._users[next(iter(self._users))]
                self._users[decision["zid"]] = user["user"]
        return True

    def _dropped(self, decision: re.Match[str]) -> None:
        user = self._users.get(decision["zid"])
        who = f"user {user!r}" if user is not None else f"client {decision['zid']}"
        label = f"{decision['key']} from {who}"
        counts = self.rejections.counts
        if label not in counts and len(counts) >= self.max_keys:
            label = f"(other keys) from {who}"
        self.rejections.reject(label, f"access control denies {decision['message']}")


def filter_zenoh_log(denials: DenialLog) -> Callable[[], None]:
    """Route zenoh's log (fd 1) through ``denials``; returns the function that undoes it.

    Access-control trace goes to ``denials``, every other line is copied to the original
    standard output. Undoing restores fd 1 and waits for the last lines.
    """
    original = os.dup(1)
    sink = os.dup(1)
    read_end, write_end = os.pipe()
    with contextlib.suppress(OSError):  # above /proc/sys/fs/pipe-max-size: keep 64 KiB
        fcntl.fcntl(write_end, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
    os.dup2(write_end, 1)
    os.close(write_end)

    def copy() -> None:
        with open(read_end, "rb") as pipe, open(sink, "wb", buffering=0) as out:
            for line in pipe:
                if not denials.line(line.decode(errors="replace")):
                    out.write(line)

    thread = threading.Thread(target=copy, name="zenoh-log", daemon=True)
    thread.start()

    def restore() -> None:
        os.dup2(original, 1)  # closes the pipe's last write end: the copy ends at its EOF
        os.close(original)
        thread.join(timeout=5.0)

    return restore


def router_options(zenoh_config: list[str]) -> BusOptions:
    """The router's bus options: its ``--zenoh-config`` entries, and no router to connect to.

    A component's options default to the default router's endpoint; a router given that would
    join whatever router listens there, and two deployments on one host would bridge."""
    options = BusOptions.from_args(
        argparse.Namespace(
            connect=None,
            robot="",
            user=None,
            password_file=None,
            tls_root_ca=None,
            direct=False,
            zenoh_config=zenoh_config,
        )
    )
    return replace(options, connect=[])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="aicub router",
        description="Run the zenoh router every aicub component connects to (its client, or a"
        " peer it introduces to the others).",
    )
    parser.add_argument(
        "--listen",
        action="append",
        type=endpoint_argument,
        metavar="ENDPOINT",
        help=f"endpoint to listen on (repeatable; default {DEFAULT_ENDPOINT})",
    )
    parser.add_argument(
        "--zenoh-config",
        action="append",
        default=[],
        metavar="PATH=JSON",
        help="extra zenoh config entry (authentication, access control, TLS)",
    )
    args = parser.parse_args(argv)
    log = setup_logging("router")
    os.environ.setdefault("NO_COLOR", "1")  # plain text in log files
    access_control = any(entry.startswith("access_control=") for entry in args.zenoh_config)
    restore = None
    if access_control and "RUST_LOG" not in os.environ:
        restore = filter_zenoh_log(DenialLog())
        zenoh.init_log_from_env_or(f"{ZENOH_LOG},{ACL_LOG}")
    else:
        zenoh.init_log_from_env_or(ZENOH_LOG)
    options = router_options(args.zenoh_config)
    listen = args.listen or [DEFAULT_ENDPOINT]
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        session = zenoh.open(options.zenoh_config(mode="router", listen=listen))
    except zenoh.ZError as exc:  # e.g. "Address already in use"
        log.error("cannot listen on --listen %s: %s", ", ".join(listen), zenoh_reason(exc))
        if restore is not None:
            restore()
        return 1
    log.info("router %s listening on %s", session.info.zid(), ", ".join(listen))
    try:
        stop.wait()
    finally:
        session.close()
        if restore is not None:
            restore()
    return 0
