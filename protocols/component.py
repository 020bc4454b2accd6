"""The shell every component process runs in: logging, signals, a bus, a liveliness token.

A component is a short program around a session (as in the zenoh examples)::

    def serve(bus: Bus, stop: threading.Event) -> None:
        bus.subscribe(...)
        stop.wait()

    run_component("vision", options, serve)

SIGINT and SIGTERM set ``stop``; the bus is closed on the way out, which withdraws the
liveliness token so that the supervisor and the other components see the exit at once.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
from collections.abc import Callable

from protocols.bus import Bus, BusOptions


def setup_logging(name: str, level: str | None = None) -> logging.Logger:
    logging.basicConfig(
        level=(level or os.environ.get("AICUB_LOG", "INFO")).upper(),
        format=f"%(asctime)s {name} %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    return logging.getLogger(f"aicub.{name}")


def install_stop_signals(stop: threading.Event) -> None:
    def handler(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def run_component(
    name: str, options: BusOptions, serve: Callable[[Bus, threading.Event], None]
) -> int:
    """Open the bus, announce ``name``, run ``serve`` until stopped; returns an exit code."""
    log = setup_logging(name)
    stop = threading.Event()
    install_stop_signals(stop)
    bus = Bus(options)
    try:
        bus.announce(name)
        log.info("up (robot=%s, router=%s)", options.robot, ",".join(options.connect))
        serve(bus, stop)
    finally:
        bus.close()
        log.info("stopped")
    return 0
