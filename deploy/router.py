"""``aicub router``: a zenoh session in router mode (no zenohd binary is needed)."""

from __future__ import annotations

import argparse
import threading

import zenoh

from protocols.bus import DEFAULT_ENDPOINT, BusOptions
from protocols.component import install_stop_signals, setup_logging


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
