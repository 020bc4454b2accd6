"""``aicub router``: a zenoh session in router mode (no zenohd binary is needed).

Its log has zenoh's own lines for each accepted connection (with the client's address) and
each refused login (wrong user or password), so that an intrusion attempt leaves a trace;
``RUST_LOG`` replaces that filter. (zenoh reports access-control denials only at trace
level, along with every message it lets through: too many to log.)
"""

from __future__ import annotations

import argparse
import os
import threading

import zenoh

from protocols.bus import DEFAULT_ENDPOINT, BusOptions
from protocols.component import install_stop_signals, setup_logging

#: zenoh's log filter: errors, plus connections accepted and logins refused.
ZENOH_LOG = "error,zenoh_transport::unicast::establishment::accept=debug"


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
    return 0
