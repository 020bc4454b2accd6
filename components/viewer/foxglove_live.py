"""``aicub view --foxglove``: the bus on Foxglove's WebSocket protocol (``foxglove-sdk``).

The channels are the Foxglove export's (``components/analysis/foxglove.py``): images and
their calibrations, joint states, the robot's frames (``tf``), markers, every protocol message
as JSON with its schema, logged live into a WebSocket server; the viewer's notes (components
coming and going) go to ``events`` as ``foxglove.Log``.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator

import foxglove
from foxglove import channels as fc
from foxglove import messages as fm

from components.analysis.foxglove import FoxgloveChannels, stamp
from components.viewer.ports import PortInUseError
from components.viewer.scene import Note
from kinematics import nominal_model
from protocols.codec import Message

log = logging.getLogger("aicub.view")

EVENTS_TOPIC = "events"


class FoxgloveLive:
    """Decoded bus messages onto the channels of one context."""

    def __init__(self, context: foxglove.Context) -> None:
        self.channels = FoxgloveChannels(context, nominal_model())
        self.events = fc.LogChannel(EVENTS_TOPIC, context=context)
        self.last_t = 0.0

    def message(self, key: str, message: Message, wall: float) -> None:
        self.last_t = max(self.last_t, message.t)
        self.channels.add(key, message)

    def note(self, note: Note) -> None:
        log_time = round(self.last_t * 1e9)
        entry = fm.Log(
            timestamp=stamp(self.last_t), level=fm.LogLevel.Info, message=note.text, name="view"
        )
        self.events.log(entry, log_time=log_time)


@contextlib.contextmanager
def foxglove_server(port: int, host: str) -> Iterator[FoxgloveLive]:
    """A Foxglove WebSocket server on ``host:port`` and the channels it serves."""
    context = foxglove.Context()
    try:
        server = foxglove.start_server(name="aicub", host=host, port=port, context=context)
    except RuntimeError as exc:
        raise PortInUseError(f"port {port} on {host}: {exc}") from None
    log.info("serving Foxglove's WebSocket protocol at ws://%s:%d", host, server.port)
    try:
        yield FoxgloveLive(context)
    finally:
        server.stop()
