"""``aicub view``: the robot live in a browser (aicub's own page), or a record, or Foxglove.

- ``aicub view --connect EP --port PORT``: subscribes to the bus and serves the page at
  ``http://127.0.0.1:PORT/`` (any address of the machine with ``--host 0.0.0.0``), its data
  on the same port (``web.py``); it runs until interrupted.
- ``aicub view RECORD.mcap --port PORT``: the same from a record, with a timeline slider to
  scrub it; a record cut short (a killed recorder) is shown up to where it ends, with a note.
- ``aicub view --foxglove --connect EP --foxglove-port PORT``: the bus over Foxglove's
  WebSocket protocol (the channels of ``aicub export --foxglove``), for Foxglove or Lichtblick.

Nothing here holds up the bus: zenoh's callbacks only hand the bytes to an :class:`Inbox`
(images latest only), and one thread decodes, maps (``scene.py``) and hands the drawings to
the page's server (``web.py``), which never waits for a browser. A message that does not
decode is counted and skipped (its key named in a rate-limited log line); the counts are
logged at exit with what was dropped, and shown on the page.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Protocol

import zenoh

from components.records.reader import Recording
from components.viewer.inbox import Delivery, Inbox
from components.viewer.ports import PortInUseError
from components.viewer.scene import Frame, Note, Scene, liveliness
from components.viewer.web import WebSink, web_server
from protocols import keys
from protocols.bus import Bus, BusOptions, Rejections
from protocols.codec import Message, ProtocolError
from protocols.component import Lifecycle, install_stop_signals, run_component, setup_logging

log = logging.getLogger("aicub.view")

DEFAULT_PORT = 9090
DEFAULT_FOXGLOVE_PORT = 8765
#: The event path of a record's note that it was cut short.
RECORD_NOTE = "events/record"


def subscriptions(robot: str) -> list[str]:
    """Every key the viewer reads (each decoded by its type, ``keys.message_type_for``)."""
    return [f"{robot}/**", "vision/*", "controllers/*/*", "experiments/*/events"]


def is_image(key: str) -> bool:
    return "/cam/" in key


def decode(key: str, payload: bytes) -> Message | None:
    """The message on ``key`` (None for a key without a message type, such as the clock's);
    ProtocolError if it does not decode."""
    message_type = keys.message_type_for(key)
    return None if message_type is None else message_type.decode(payload)


class Consumer(Protocol):
    """Where decoded messages go: the page (:class:`SceneView`) or Foxglove's channels."""

    def message(self, key: str, message: Message, wall: float) -> None: ...

    def note(self, note: Note) -> None: ...


class SceneView:
    """Messages through the scene (``scene.py``) into drawings, shown by ``show``."""

    def __init__(self, show: Callable[[Frame], None]) -> None:
        self.scene = Scene()
        self.show = show

    def message(self, key: str, message: Message, wall: float) -> None:
        self.show(self.scene.draw(key, message, wall))

    def note(self, note: Note) -> None:
        self.show(Frame(self.scene.last_t or 0.0, (note,)))


class Pipeline:
    """Decode deliveries and hand them on, one at a time, on the viewer's thread."""

    def __init__(self, consumer: Consumer, rejections: Rejections) -> None:
        self.consumer = consumer
        self.rejections = rejections
        self.shown = 0

    def deliver(self, delivery: Delivery) -> Message | None:
        try:
            message = decode(delivery.key, delivery.payload)
        except ProtocolError as exc:
            self.rejections.reject(delivery.key, str(exc))
            return None
        if message is not None:
            self.consumer.message(delivery.key, message, delivery.wall)
            self.shown += 1
        return message


# --- live ------------------------------------------------------------------------------------


class TokenChanges:
    """Liveliness tokens that came or went, from zenoh's callback to the viewer's thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._changes: list[tuple[str, bool]] = []

    def put(self, sample: zenoh.Sample) -> None:
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            self._changes.append((str(sample.key_expr).rsplit("/", 1)[-1], alive))

    def take(self) -> list[tuple[str, bool]]:
        with self._lock:
            taken, self._changes = self._changes, []
        return taken


def serve_live(bus: Bus, stop: Lifecycle, pipeline: Pipeline, inbox: Inbox) -> None:
    """Subscribe, then draw what arrives (through ``inbox``) until ``stop``."""

    def on_sample(sample: zenoh.Sample) -> None:
        inbox.put(Delivery(str(sample.key_expr), sample.payload.to_bytes(), time.time()))

    for expression in subscriptions(bus.robot):
        bus.subscribe_raw(expression, on_sample)
    tokens = TokenChanges()
    token_subscriber = bus.session.liveliness().declare_subscriber(keys.ALIVE_ALL, tokens.put)
    try:
        stop.ready()
        while not stop.is_set():
            for delivery in inbox.take(0.1):
                pipeline.deliver(delivery)
            for component, alive in tokens.take():
                pipeline.consumer.note(liveliness(component, alive))
    finally:
        token_subscriber.undeclare()


def run_live(
    options: BusOptions,
    consumer: Callable[[Callable[[], dict[str, int]]], contextlib.AbstractContextManager[Consumer]],
    name: str,
) -> int:
    """Run the live view as component ``name`` until interrupted; ``consumer`` is given
    what the view dropped (``dropped``) and rejected as malformed (``rejected``) so far."""

    def serve(bus: Bus, stop: Lifecycle) -> None:
        inbox = Inbox(is_image)

        def counts() -> dict[str, int]:
            return {"dropped": sum(inbox.dropped.values()), "rejected": bus.rejections.total}

        with consumer(counts) as sink:
            pipeline = Pipeline(sink, bus.rejections)
            serve_live(bus, stop, pipeline, inbox)
        log.info(
            "shown %d messages; dropped (not drawn in time) %s; rejected %s",
            pipeline.shown,
            inbox.dropped or "none",
            bus.rejections.snapshot() or "none",
        )

    return run_component(name, options, serve)


# --- a record --------------------------------------------------------------------------------


def show_record(recording: Recording, view: SceneView) -> Pipeline:
    """Every message of the record, in order, at its sim time (wall: its log time)."""
    pipeline = Pipeline(view, Rejections())
    for raw in recording.raw():
        pipeline.deliver(Delivery(raw.key, raw.payload, raw.log_time / 1e9))
    if not recording.closed_cleanly:
        scan = recording.scan()
        end = view.scene.last_t or 0.0
        why = scan.stopped or "no summary or chunk index"
        view.note(Note(RECORD_NOTE, f"the record ends at {end:.2f} s: it was cut short ({why})"))
        log.warning("%s was not closed (%s): shown up to %.2f s", recording.path, why, end)
    return pipeline


# --- the command line ------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="aicub view", description=__doc__.split("\n\n")[0])
    parser.add_argument("record", nargs="?", type=Path, help="an MCAP record to show instead")
    parser.add_argument(
        "--port", type=int, default=DEFAULT_PORT, help=f"the page's port ({DEFAULT_PORT})"
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (127.0.0.1)")
    parser.add_argument("--foxglove", action="store_true", help="serve Foxglove's protocol")
    parser.add_argument(
        "--foxglove-port",
        type=int,
        default=DEFAULT_FOXGLOVE_PORT,
        help=f"Foxglove WebSocket port ({DEFAULT_FOXGLOVE_PORT})",
    )
    parser.add_argument("--name", default="view", help="component name (view)")
    BusOptions.add_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    for option in ("port", "foxglove_port"):
        if not 0 < getattr(args, option) < 65534:
            parser.error(f"--{option.replace('_', '-')}: {getattr(args, option)} is not a port")
    try:
        if args.foxglove:
            from components.viewer.foxglove_live import foxglove_server

            if args.record is not None:
                parser.error("--foxglove shows the bus; for a record use aicub export --foxglove")
            return run_live(
                BusOptions.from_args(args),
                lambda _counts: foxglove_server(args.foxglove_port, args.host),
                args.name,
            )
        if args.record is not None:
            return view_record(args.record, args.port, args.host)
        return run_live(
            BusOptions.from_args(args),
            lambda counts: _web_live(args.port, args.host, counts),
            args.name,
        )
    except PortInUseError as exc:
        print(f"aicub view: {exc}", file=sys.stderr)
        return 1


@contextlib.contextmanager
def _web_live(port: int, host: str, counts: Callable[[], dict[str, int]]) -> Iterator[SceneView]:
    with web_server(WebSink(live=True, counts=counts), port, host) as sink:
        yield SceneView(sink.show)


def view_record(path: Path, port: int, host: str) -> int:
    setup_logging("view")
    try:
        recording = Recording(path)
    except (OSError, ValueError) as exc:
        print(f"aicub view: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()
    install_stop_signals(stop)
    sink = WebSink(live=False)
    pipeline = show_record(recording, SceneView(sink.show))
    notes = [e.text for e in sink.timeline.state_at(math.inf).events if e.path == RECORD_NOTE]
    sink.note = notes[-1] if notes else ""
    with web_server(sink, port, host):
        log.info("%s: %d messages shown; until interrupted", path, pipeline.shown)
        stop.wait()
    return 0
