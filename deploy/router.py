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

import zenoh

from protocols.bus import DEFAULT_ENDPOINT, BusOptions, Rejections
from protocols.component import install_stop_signals, setup_logging

#: zenoh's log filter: errors, plus connections accepted and logins refused.
ZENOH_LOG = "error,zenoh_transport::unicast::establishment::accept=debug"
#: zenoh's access-control decisions (trace: each message checked, allowed or denied).
ACL_LOG = "zenoh::net::routing::interceptor::access_control=trace"
#: A decision line: "<zid> on Interface(lo)+Username(viewer)+… is unauthorized to Put
#: (ingress) on icubSim/right_arm/command".
DENIAL = re.compile(r" on (?P<subject>\S+) is unauthorized to (?P<message>.+?) on (?P<key>\S+)$")
USERNAME = re.compile(r"Username\((?P<user>[^)]*)\)")
ALLOWED = b" is authorized to "
#: Distinct (key, user) pairs with their own count; beyond, a user's denials are counted
#: together (an intruder putting on ever new keys must not grow the router's memory).
MAX_DENIED_KEYS = 1000
#: Bytes zenoh may write ahead of the reader before it blocks (≈ 4000 lines).
PIPE_BYTES = 1 << 20


def denial(line: str) -> tuple[str, str, str] | None:
    """(key, user, message kind) of an access-control denial line, or None.

    The user is ``?`` for a client that logged in without a user name.
    """
    found = DENIAL.search(line.rstrip())
    if found is None:
        return None
    user = USERNAME.search(found["subject"])
    return found["key"], user["user"] if user else "?", found["message"]


class DenialLog:
    """Counts and logs access-control denials, rate-limited per key and user (``Rejections``)."""

    def __init__(self, interval: float = 1.0, max_keys: int = MAX_DENIED_KEYS) -> None:
        self.rejections = Rejections(interval)
        self.max_keys = max_keys

    def line(self, text: str) -> bool:
        """Take one line of zenoh's log; True if it was a denial (counted and maybe logged)."""
        found = denial(text)
        if found is None:
            return False
        key, user, message = found
        label = f"{key} from user {user!r}"
        counts = self.rejections.counts
        if label not in counts and len(counts) >= self.max_keys:
            label = f"(other keys) from user {user!r}"
        self.rejections.reject(label, f"access control denies {message}")
        return True


def filter_zenoh_log(denials: DenialLog) -> Callable[[], None]:
    """Route zenoh's log (fd 1) through ``denials``; returns the function that undoes it.

    Allowed-message lines are dropped, denials go to ``denials``, every other line is copied
    to the original standard output. Undoing restores fd 1 and waits for the last lines.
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
                if ALLOWED in line:
                    continue
                if not denials.line(line.decode(errors="replace")):
                    out.write(line)

    thread = threading.Thread(target=copy, name="zenoh-log", daemon=True)
    thread.start()

    def restore() -> None:
        os.dup2(original, 1)  # closes the pipe's last write end: the copy ends at its EOF
        os.close(original)
        thread.join(timeout=5.0)

    return restore


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aicub router", description=__doc__)
    parser.add_argument(
        "--listen",
        action="append",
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
    options = BusOptions.from_args(
        argparse.Namespace(
            connect=[],
            robot="",
            user=None,
            password=None,
            tls_root_ca=None,
            zenoh_config=args.zenoh_config,
        )
    )
    listen = args.listen or [DEFAULT_ENDPOINT]
    stop = threading.Event()
    install_stop_signals(stop)
    session = zenoh.open(options.zenoh_config(mode="router", listen=listen))
    log.info("router %s listening on %s", session.info.zid(), ", ".join(listen))
    try:
        stop.wait()
    finally:
        session.close()
        if restore is not None:
            restore()
    return 0
