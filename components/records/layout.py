"""How a run maps onto an MCAP file: channels, schemas, times and metadata names.

One channel per zenoh key, ``message_encoding = "msgpack"``, the payload bytes exactly as they
crossed the bus. A key's message type follows from its shape
(:func:`protocols.keys.message_type_for`).

The type's JSON Schema is the channel's schema (``encoding = "jsonschema"``, named after the
type); any other key gets a schema-less channel. Liveliness changes (components coming and
going) are not bus data: they go on one extra channel, :data:`LIVELINESS_TOPIC`.

Times are integer nanoseconds. ``log_time`` is the recorder's receive clock on the Unix epoch;
``publish_time`` is the message's own ``t`` (simulation time), or the log time when the payload
carries none (as the MCAP specification asks).
"""

from __future__ import annotations

import json
import math
from typing import Any

from protocols.codec import ProtocolError, unpack
from protocols.messages import MESSAGE_TYPES

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"

#: The channel of liveliness events: msgpack maps ``{component, alive}``.
LIVELINESS_TOPIC = "aicub/liveliness"
LIVELINESS_SCHEMA_NAME = "Liveliness"
LIVELINESS_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": LIVELINESS_SCHEMA_NAME,
    "description": "A component's liveliness token appeared (alive) or vanished.",
    "type": "object",
    "properties": {"component": {"type": "string"}, "alive": {"type": "boolean"}},
    "required": ["component", "alive"],
}

#: Metadata record names.
META_VERSIONS = "aicub"
META_RUN = "run"
META_DEPLOYMENT = "deployment"
META_RECORDER = "recorder"


def schema_bytes(schema: dict[str, Any]) -> bytes:
    return json.dumps(schema, sort_keys=True).encode()


def seconds_to_ns(t: float) -> int:
    return round(t * 1e9)


def message_times(payload: bytes, log_time: int) -> tuple[int, int]:
    """(publish_time ns, sequence) read from a payload's ``t`` (s) and ``seq``.

    Falls back to (log_time, 0) for a payload that is not a msgpack map with a finite,
    non-negative ``t``: the recorder stores bad input too, it only cannot date it.
    """
    try:  # bounded: a payload of nested lists must not cost the recorder a gigabyte
        data = unpack(payload, "payload")
    except ProtocolError:
        return log_time, 0
    if not isinstance(data, dict):
        return log_time, 0
    t, seq = data.get("t"), data.get("seq")
    publish = log_time
    if isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t) and t >= 0:
        publish = seconds_to_ns(t)
    sequence = seq & 0xFFFFFFFF if isinstance(seq, int) and not isinstance(seq, bool) else 0
    return publish, sequence


def decode_payload(schema_name: str, payload: bytes) -> Any:
    """A recorded payload as its message type (by the channel's schema name), or as plain
    msgpack data for schema-less channels. Raises ProtocolError on a bad payload."""
    message_type = MESSAGE_TYPES.get(schema_name)
    if message_type is not None:
        return message_type.decode(payload)
    return unpack(payload, schema_name or "payload")
