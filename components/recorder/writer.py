"""Writing a run into MCAP files: channels on first use, chunks closed on a timer, rotation.

The file (:class:`~components.recorder.mcap_file.McapFile`) keeps the open chunk in memory
until it reaches ``chunk_size``; a process killed with SIGKILL loses that chunk.
:meth:`RecordWriter.flush` closes the chunk whatever its size and hands it to the OS, so calling
it every ``flush_interval`` seconds bounds the loss of a kill -9 to that interval (plus what is
still queued). The OS page cache survives the process,
so no fsync is needed for that guarantee (only against a power cut, which is not the case here).
:meth:`RecordWriter.close` writes the summary and indexes that make the file seekable.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path

import msgpack

from components.recorder.mcap_file import COMPRESSIONS, McapFile
from components.records.layout import (
    LIVELINESS_SCHEMA,
    LIVELINESS_SCHEMA_NAME,
    LIVELINESS_TOPIC,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    message_times,
    schema_bytes,
)
from protocols.keys import message_type_for

#: Large enough that chunks are normally closed by the flush timer, not by size.
DEFAULT_CHUNK_SIZE = 16 * 1024 * 1024

Metadata = Mapping[str, Mapping[str, str]]


def liveliness_payload(component: str, alive: bool) -> bytes:
    return msgpack.packb({"component": component, "alive": alive})


class RecordWriter:
    """One MCAP file being written. Not thread-safe: one writer thread owns it."""

    def __init__(
        self,
        path: str | Path,
        metadata: Metadata | None = None,
        compression: str = "zstd",
        chunk_size: int = DEFAULT_CHUNK_SIZE,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression {compression!r}: expected one of {list(COMPRESSIONS)}")
        self.path = Path(path)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._mcap = McapFile(
            self._file, f"aicub-recorder/{version('aicub')}", compression, chunk_size
        )
        for name, data in (metadata or {}).items():
            self._mcap.add_metadata(name, dict(data))
        self.flush()  # a file killed from here on is a readable (if empty) record
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.first_log_time: int | None = None
        self.closed = False

    def _schema_id(self, key: str) -> int:
        if key == LIVELINESS_TOPIC:
            name, schema = LIVELINESS_SCHEMA_NAME, LIVELINESS_SCHEMA
        else:
            message_type = message_type_for(key)
            if message_type is None:
                return 0  # schema-less channel
            name, schema = message_type.__name__, message_type.json_schema()
        if name not in self._schemas:
            self._schemas[name] = self._mcap.add_schema(name, SCHEMA_ENCODING, schema_bytes(schema))
        return self._schemas[name]

    def _channel_id(self, key: str) -> int:
        channel = self._channels.get(key)
        if channel is None:
            channel = self._mcap.add_channel(key, MESSAGE_ENCODING, self._schema_id(key))
            self._channels[key] = channel
        return channel

    def write(self, key: str, log_time: int, payload: bytes) -> None:
        """Append one message: the payload as received, publish time from its ``t``."""
        publish_time, sequence = message_times(payload, log_time)
        self._mcap.add_message(self._channel_id(key), log_time, publish_time, sequence, payload)
        if self.first_log_time is None:
            self.first_log_time = log_time

    def flush(self) -> None:
        """Close the open chunk (if it has messages) and hand the bytes to the OS."""
        self._mcap.flush()

    @property
    def size(self) -> int:
        """Bytes written to the file so far (the open chunk not included)."""
        return self._file.tell()

    def close(self, metadata: Metadata | None = None) -> None:
        """Add closing metadata, write the summary and index, close the file."""
        if self.closed:
            return
        for name, data in (metadata or {}).items():
            self._mcap.add_metadata(name, dict(data))
        self._mcap.finish()
        self._file.close()
        self.closed = True


@dataclass(frozen=True)
class Rotation:
    """Start a new file when the current one reaches ``max_bytes`` or spans ``max_seconds``."""

    max_bytes: int | None = None
    max_seconds: float | None = None

    @property
    def enabled(self) -> bool:
        return self.max_bytes is not None or self.max_seconds is not None

    def due(self, writer: RecordWriter, log_time: int) -> bool:
        if self.max_bytes is not None and writer.size >= self.max_bytes:
            return True
        if self.max_seconds is None or writer.first_log_time is None:
            return False
        return log_time - writer.first_log_time >= self.max_seconds * 1e9


class RotatingWriter:
    """A run written as one file, or as ``<stem>_000.mcap``, ``<stem>_001.mcap``… with rotation.

    Every file is complete on its own: it repeats the run metadata and starts with the
    liveliness of the components alive at that moment.
    """

    def __init__(
        self,
        path: str | Path,
        metadata: Metadata | None = None,
        rotation: Rotation = Rotation(),
        compression: str = "zstd",
        chunk_size: int = DEFAULT_CHUNK_SIZE,
    ) -> None:
        self.base = Path(path)
        self.metadata = metadata or {}
        self.rotation = rotation
        self.compression = compression
        self.chunk_size = chunk_size
        self.paths: list[Path] = []
        self.counts: dict[str, int] = {}
        self.bytes_closed = 0
        self._alive: set[str] = set()
        self.current = self._open()

    def _open(self) -> RecordWriter:
        if self.rotation.enabled:
            path = self.base.with_name(f"{self.base.stem}_{len(self.paths):03d}{self.base.suffix}")
        else:
            path = self.base
        path.parent.mkdir(parents=True, exist_ok=True)
        self.paths.append(path)
        return RecordWriter(path, self.metadata, self.compression, self.chunk_size)

    def write(self, key: str, log_time: int, payload: bytes) -> None:
        if self.rotation.enabled and self.rotation.due(self.current, log_time):
            self.bytes_closed += self._close_current()
            self.current = self._open()
            for component in sorted(self._alive):
                self.current.write(LIVELINESS_TOPIC, log_time, liveliness_payload(component, True))
        if key == LIVELINESS_TOPIC:
            event = msgpack.unpackb(payload)
            (self._alive.add if event["alive"] else self._alive.discard)(event["component"])
        self.current.write(key, log_time, payload)
        self.counts[key] = self.counts.get(key, 0) + 1

    def flush(self) -> None:
        self.current.flush()

    @property
    def size(self) -> int:
        """Bytes written over all files of the run."""
        return self.bytes_closed + (0 if self.current.closed else self.current.size)

    def _close_current(self, metadata: Metadata | None = None) -> int:
        self.current.close(metadata)
        return self.current.path.stat().st_size

    def close(self, metadata: Metadata | None = None) -> None:
        if not self.current.closed:
            self.bytes_closed += self._close_current(metadata)
