"""Reading a recorded run, whether the recorder closed the file or was killed.

A cleanly closed file has a summary and index: it is read through the mcap seeking reader
(chunks in log-time order, only those a query needs). A file cut short — a killed recorder, a
full disk, a file still being written — has neither, and the indexed reader raises on it; it
is read linearly instead, record by record, stopping at the first record that is incomplete
(a chunk cut short fails decompression or its CRC). Everything up to the last complete chunk
is recovered; since the recorder closes a chunk every flush interval, that is all but the last
fraction of a second.

Typical use (plots, checks)::

    rec = Recording("run.mcap")
    for key, log_time, publish_time, msg in rec.messages(["icubSim/*/state"]):
        ...
"""

from __future__ import annotations

import contextlib
import logging
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import zenoh
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.summary import Summary
from mcap.writer import MCAP0_MAGIC as MCAP_MAGIC

from components.records.layout import decode_payload
from protocols.bus import key_expression_problem
from protocols.codec import ProtocolError

log = logging.getLogger("aicub.records")


class DamagedRecordError(ValueError):
    """A cleanly closed record whose content does not decode (bit rot, an edited file)."""


class RawMessage(NamedTuple):
    """One recorded message as it crossed the bus (for replay)."""

    key: str
    log_time: int  # ns, recorder's receive clock (Unix epoch)
    publish_time: int  # ns, the message's sim time t
    payload: bytes
    schema: str  # schema name, "" for a schema-less channel


class RecordedMessage(NamedTuple):
    """One recorded message, decoded into its protocol type."""

    key: str
    log_time: int
    publish_time: int
    message: Any


def plain_key_problem(text: str) -> str | None:
    """Why ``text`` is no concrete key (a component name's key, a remap prefix): not a key
    expression, or one with wildcards; None when it is a concrete key."""
    problem = key_expression_problem(text)
    if problem is None and ("*" in text or "$" in text):
        problem = f"{text!r} has wildcards: a concrete key is needed here"
    return problem


def key_options_problem(expressions: Iterable[str] | None, name: str, name_key: str) -> str | None:
    """Why a records process's ``--keys`` and ``--name`` are unusable (None: they are usable):
    a ``--keys`` entry that is no key expression, or a name whose key ``name_key`` (its
    queryable) is not concrete. Worded for ``parser.error``."""
    problem = KeyFilter.problem(expressions)
    if problem is not None:
        return f"--keys: {problem}"
    problem = plain_key_problem(name_key)
    return None if problem is None else f"--name {name!r}: {problem}"


class KeyFilter:
    """Which keys a query wants: zenoh key expressions (``icubSim/*/state``, ``vision/**``)."""

    @staticmethod
    def problem(expressions: Iterable[str] | None) -> str | None:
        """Why ``expressions`` (a ``--keys`` list) are not all key expressions (None: they
        are), checked before any session or file is opened on them."""
        for expression in expressions or ():
            problem = key_expression_problem(expression)
            if problem is not None:
                return problem
        return None

    def __init__(self, expressions: Iterable[str] | None) -> None:
        self.expressions = None if expressions is None else [zenoh.KeyExpr(e) for e in expressions]
        self._cache: dict[str, bool] = {}

    def __call__(self, key: str) -> bool:
        if self.expressions is None:
            return True
        hit = self._cache.get(key)
        if hit is None:
            try:
                k = zenoh.KeyExpr(key)
            except Exception:  # a recorded topic that is no valid key: never matches
                hit = False
            else:
                hit = any(e.intersects(k) for e in self.expressions)
            self._cache[key] = hit
        return hit


@dataclass
class Scan:
    """What a linear read found: records up to the first incomplete one."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: list[Attachment] = field(default_factory=list)
    message_count: int = 0
    start_time: int | None = None
    end_time: int | None = None
    footer: bool = False
    #: File offset just past the last complete record.
    good_bytes: int = 0
    #: Why reading stopped before a footer (None when the file ended properly).
    stopped: str | None = None


class Recording:
    """A recorded MCAP file (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise IsADirectoryError(f"{self.path}: is a directory, not an MCAP record")
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such file")
        self.size = self.path.stat().st_size
        if self.size == 0:
            raise ValueError(f"{self.path}: empty file (its writer stopped before writing)")
        with open(self.path, "rb") as f:
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise ValueError(f"{self.path}: not an MCAP file (no MCAP magic at its start)")
        self.summary = _indexed_summary(self.path)
        self._scan: Scan | None = None

    @property
    def closed_cleanly(self) -> bool:
        """True when the file has its summary and chunk index (the recorder finished it)."""
        return self.summary is not None

    # --- messages --------------------------------------------------------------------------

    def raw(
        self,
        keys: Iterable[str] | None = None,
        start: int | None = None,
        end: int | None = None,
    ) -> Iterator[RawMessage]:
        """Messages with ``start <= log_time < end`` (ns) on keys matching ``keys``, payloads as
        recorded; in log-time order (for a file that was not closed: in file order, which is
        log-time order for the recorder's files)."""
        wanted = KeyFilter(keys)
        if self.summary is not None:
            with open(self.path, "rb") as f, self._damage("its chunks"):
                topics = [c.topic for c in self.summary.channels.values() if wanted(c.topic)]
                for schema, channel, message in make_reader(f).iter_messages(
                    topics=topics, starting_at=start, ending_before=end
                ):
                    yield RawMessage(
                        channel.topic,
                        message.log_time,
                        message.publish_time,
                        message.data,
                        schema.name if schema is not None else "",
                    )
            return
        channels: dict[int, Channel] = {}
        schemas: dict[int, Schema] = {}
        for record in linear_records(self.path, Scan()):
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None or not wanted(channel.topic):
                    continue
                if (start is not None and record.log_time < start) or (
                    end is not None and record.log_time >= end
                ):
                    continue
                schema = schemas.get(channel.schema_id)
                yield RawMessage(
                    channel.topic,
                    record.log_time,
                    record.publish_time,
                    record.data,
                    schema.name if schema is not None else "",
                )

    def messages(
        self,
        keys: Iterable[str] | None = None,
        start: int | None = None,
        end: int | None = None,
    ) -> Iterator[RecordedMessage]:
        """Like :meth:`raw`, decoded into protocol messages (plain msgpack data on schema-less
        channels). A payload that does not decode is logged and skipped: the recorder keeps
        bad input as it was sent."""
        for m in self.raw(keys, start, end):
            try:
                decoded = decode_payload(m.schema, m.payload)
            except ProtocolError as exc:
                log.warning("%s at %d: skipped undecodable payload: %s", m.key, m.log_time, exc)
                continue
            yield RecordedMessage(m.key, m.log_time, m.publish_time, decoded)

    # --- what the file holds ---------------------------------------------------------------

    def scan(self) -> Scan:
        """A full linear read (cached): channels, counts, times, metadata, where it stops."""
        if self._scan is None:
            scan = Scan()
            for record in linear_records(self.path, scan):
                _account(scan, record)
            self._scan = scan
        return self._scan

    def time_range(self) -> tuple[int, int] | None:
        """(first, last) log time in ns, None for a file without messages."""
        if self.summary is not None and self.summary.statistics is not None:
            stats = self.summary.statistics
            if not stats.message_count:
                return None
            return stats.message_start_time, stats.message_end_time
        scan = self.scan()
        if scan.start_time is None or scan.end_time is None:
            return None
        return scan.start_time, scan.end_time

    def start_time(self) -> int | None:
        """First log time (ns); reads only the first chunk of a truncated file."""
        if self.summary is not None:
            span = self.time_range()
            return None if span is None else span[0]
        return next((m.log_time for m in self.raw()), None)

    def metadata(self) -> dict[str, dict[str, str]]:
        if self.summary is None:
            return self.scan().metadata
        with open(self.path, "rb") as f, self._damage("its metadata"):
            return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}

    @contextlib.contextmanager
    def _damage(self, what: str) -> Iterator[None]:
        """Turns the mcap library's errors on a closed file whose content is damaged (a chunk
        that fails decompression or its CRC, a bad record) into :class:`DamagedRecordError`."""
        try:
            yield
        except Exception as exc:
            raise DamagedRecordError(
                f"{self.path}: {what} do not decode ({type(exc).__name__}: {exc}); the file is "
                f"damaged: aicub repair --force keeps the records before the damage"
            ) from exc

    def channel_counts(self) -> dict[str, tuple[str, int]]:
        """key → (schema name, message count)."""
        if self.summary is not None and self.summary.statistics is not None:
            channels, schemas = self.summary.channels, self.summary.schemas
            counts = self.summary.statistics.channel_message_counts
        else:
            scan = self.scan()
            channels, schemas, counts = scan.channels, scan.schemas, scan.counts
        out = {}
        for channel_id, channel in channels.items():
            schema = schemas.get(channel.schema_id)
            out[channel.topic] = (schema.name if schema else "", counts.get(channel_id, 0))
        return out


def _indexed_summary(path: Path) -> Summary | None:
    """The summary of a cleanly closed file (statistics, and a chunk index when it has
    messages), else None."""
    with open(path, "rb") as f:
        try:
            summary = make_reader(f).get_summary()
        except Exception:  # truncated: no footer, bad magic, garbage where the footer should be
            return None
    if summary is None or summary.statistics is None:
        return None
    if summary.statistics.message_count and not summary.chunk_indexes:
        return None
    return summary


def linear_records(path: Path, scan: Scan) -> Iterator[Any]:
    """Every complete record, chunks unpacked, until the footer or the first bad record.

    Sets ``scan.good_bytes``, ``scan.footer`` and ``scan.stopped`` as it goes.
    """
    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True)
        records = reader.records
        while True:
            try:
                record = next(records)
                # A chunk cut short fails here (decompression or CRC), before any of its
                # messages is yielded, so recovery is chunk-granular and never half a chunk.
                if isinstance(record, Chunk):
                    contents = breakup_chunk(record, validate_crc=True)
                else:
                    contents = [record]
            except StopIteration:
                return
            except (EndOfFile, struct.error):
                size = os.fstat(f.fileno()).st_size
                where = "after its last record" if size == scan.good_bytes else "inside a record"
                scan.stopped = f"no footer: the file ends {where} ({scan.good_bytes} of {size} B)"
                return
            except Exception as exc:  # a chunk cut short: zstd, lz4 or CRC errors, bad strings
                problem = f"{type(exc).__name__}: {exc}"
                scan.stopped = f"bad record after byte {scan.good_bytes} ({problem})"
                return
            scan.good_bytes = f.tell()
            yield from contents
            if isinstance(record, Footer):
                scan.footer = True
                with contextlib.suppress(Exception):
                    next(records)  # reads the closing magic
                scan.good_bytes = f.tell()
                return


def _account(scan: Scan, record: Any) -> None:
    if isinstance(record, Schema):
        scan.schemas[record.id] = record
    elif isinstance(record, Channel):
        scan.channels[record.id] = record
    elif isinstance(record, Message):
        scan.counts[record.channel_id] = scan.counts.get(record.channel_id, 0) + 1
        scan.message_count += 1
        t = record.log_time
        scan.start_time = t if scan.start_time is None else min(scan.start_time, t)
        scan.end_time = t if scan.end_time is None else max(scan.end_time, t)
    elif isinstance(record, Metadata):
        scan.metadata[record.name] = dict(record.metadata)
    elif isinstance(record, Attachment):
        scan.attachments.append(record)
