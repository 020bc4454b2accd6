"""The shell every component process runs in: logging, signals, a bus, a liveliness token.

A component is a short program around a session (as in the zenoh examples)::

    def serve(bus: Bus, stop: threading.Event) -> None:
        bus.subscribe(...)
        stop.wait()

    run_component("vision", options, serve)

SIGINT and SIGTERM set ``stop``; the bus is closed on the way out, which withdraws the
liveliness token so that the supervisor and the other components see the exit at once.

The token means "serving": it is declared once setup is done, i.e. when ``serve`` first asks
whether to stop (``stop.wait()`` or ``stop.is_set()``), or earlier if it calls
``stop.ready()``. So a peer that sees the token can rely on the component's queryables and
subscribers being declared.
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


class Lifecycle(threading.Event):
    """The stop flag of a component, which also declares its liveliness token when ready."""

    def __init__(self, on_ready: Callable[[], None]) -> None:
        super().__init__()
        self._on_ready: Callable[[], None] | None = on_ready
        self._ready_lock = threading.Lock()

    def ready(self) -> None:
        """Announce the component (idempotent)."""
        with self._ready_lock:
            announce, self._on_ready = self._on_ready, None
        if announce is not None:
            announce()

    def is_set(self) -> bool:
        self.ready()
        return super().is_set()

    def requested(self) -> bool:
        """Whether a stop was asked, without announcing the component (for setup steps that
        wait, such as joining the lockstep clock)."""
        return super().is_set()

    def wait(self, timeout: float | None = None) -> bool:
        self.ready()
        return super().wait(timeout)


def run_component(name: str, options: BusOptions, serve: Callable[[Bus, Lifecycle], None]) -> int:
    """Open the bus, announce ``name``, run ``serve`` until stopped; returns an exit code."""
    log = setup_logging(name)
    # A component waits for its router as long as it takes (its supervisor decides when to
    # give up): say what it is waiting for.
    log.info("connecting to the router at %s", ", ".join(options.connect))
    bus = Bus(options)

    def announce() -> None:
        bus.announce(name)
        log.info("up (robot=%s, router=%s)", options.robot, ",".join(options.connect))

    stop = Lifecycle(announce)
    install_stop_signals(stop)
    try:
        serve(bus, stop)
    finally:
        bus.close()
        log.info("stopped")
    return 0
