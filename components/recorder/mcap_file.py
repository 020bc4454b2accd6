"""A chunked MCAP file written with as little Python per message as the format allows.

The mcap library's ``Writer`` makes every message a dataclass, writes it field by field into
a ``BytesIO`` and updates its statistics and index message by message: about 10 µs a message,
1 % of a core at the system's thousand messages a second. Here a message is one
``struct.pack`` of its record header, copied with its payload into the chunk's buffer, and
two numbers appended to its channel's index. When the chunk closes, the buffer is checked
(CRC-32) and compressed as it is; each channel's message index is one ``struct.pack``; the
chunk's times and the per-channel counts come from those indexes. The buffer is kept from
chunk to chunk: a new one of several megabytes per chunk (what joining the records or a
``BytesIO`` makes) is fresh memory that the kernel faults in and zeroes page by page, some
3,000 page faults a second at the system's rate.

Every other record (header, metadata, schemas, channels, chunk, chunk and metadata indexes,
statistics, summary offsets, footer) is written by the mcap library's own record classes, in
the order its ``Writer`` uses: a schema and a channel go into the chunk of their channel's
first message (a file cut short still describes every channel it holds), metadata between
chunks, and on :meth:`McapFile.finish` the summary (schemas, channels, statistics, chunk
indexes, attachment indexes — none: attachments are not written —, metadata indexes), its
offsets and the footer. The bytes are the ``Writer``'s for the same calls (its defaults, zstd
or lz4): only how they are made differs.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Mapping, Sequence
from typing import BinaryIO

import lz4.frame
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC

#: The chunk compressions ``--compression`` offers (MCAP names them "zstd", "lz4" and "").
COMPRESSIONS = ("zstd", "lz4", "none")

#: A message record up to its payload: opcode, record length, channel id, sequence, log time,
#: publish time.
_MESSAGE = struct.Struct("<BQHIQQ")
#: A message index record up to its entries: opcode, record length, channel id, entry bytes.
_MESSAGE_INDEX = struct.Struct("<BQHI")
#: The footer's fields that its CRC covers (opcode, record length, the two offsets).
_FOOTER_START = struct.Struct("<BQQQ")
_OPCODE_MESSAGE = int(Opcode.MESSAGE)
_OPCODE_MESSAGE_INDEX = int(Opcode.MESSAGE_INDEX)


def _compressor(compression: str) -> Callable[[memoryview], bytes]:
    if compression == "zstd":
        # Level 3, as the mcap library's Writer: on rendered images the faster levels save
        # a fifth of the compression time for half as large a file again.
        return zstandard.ZstdCompressor(level=3).compress
    if compression == "lz4":
        return lz4.frame.compress
    if compression == "none":
        return bytes
    raise ValueError(f"compression {compression!r}: expected one of {list(COMPRESSIONS)}")


def _record_bytes(record: McapRecord) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


class McapFile:
    """An MCAP file being written to ``stream``: :meth:`add_message` into the open chunk,
    :meth:`flush` to close it, :meth:`finish` for the summary. Not thread-safe."""

    def __init__(self, stream: BinaryIO, library: str, compression: str, chunk_size: int) -> None:
        self._compress = _compressor(compression)
        self._compression = "" if compression == "none" else compression
        self._stream = stream
        self._chunk_size = chunk_size
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._message_counts: dict[int, int] = {}
        # The open chunk: its records (the first _records_size bytes of the buffer), and per
        # channel the flat list [log time, offset, log time, offset…] of its messages (its
        # message index).
        self._records = bytearray()
        self._records_size = 0
        self._index: dict[int, list[int]] = {}
        stream.write(MCAP0_MAGIC)
        stream.write(_record_bytes(Header(profile="", library=library)))

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        record = _record_bytes(Metadata(name=name, metadata=dict(data)))
        offset = self._stream.tell()
        self._stream.write(record)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(record), name=name))

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A new schema's id (from 1); its record goes into the open chunk."""
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._add_record(schema)
        return schema.id

    def add_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        """A new channel's id (from 1); its record goes into the open chunk."""
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            metadata={},
            schema_id=schema_id,
        )
        self._channels.append(channel)
        self._add_record(channel)
        return channel.id

    def _add_record(self, record: McapRecord) -> None:
        data = _record_bytes(record)
        end = self._records_size + len(data)
        self._records[self._records_size : end] = data
        self._records_size = end

    def add_message(
        self, channel_id: int, log_time: int, publish_time: int, sequence: int, data: bytes
    ) -> None:
        """Append one message to the open chunk (closed here once it exceeds the chunk
        size)."""
        start = self._records_size
        header_end = start + _MESSAGE.size
        end = header_end + len(data)
        # Within the buffer's length these overwrite in place; past it they extend it (what
        # lies beyond _records_size is a previous chunk's and is overwritten or ignored).
        self._records[start:header_end] = _MESSAGE.pack(
            _OPCODE_MESSAGE,
            _MESSAGE.size - 9 + len(data),  # the length excludes opcode and length
            channel_id,
            sequence,
            log_time,
            publish_time,
        )
        self._records[header_end:end] = data
        self._records_size = end
        index = self._index.get(channel_id)
        if index is None:
            index = self._index[channel_id] = []
        index += (log_time, start)
        if end > self._chunk_size:
            self._close_chunk()

    def _close_chunk(self) -> None:
        """Write the open chunk and its message indexes (nothing while it has no message:
        the schemas and channels in it wait for their first message)."""
        if not self._index:
            return
        # The views are released before the buffer may grow again (a bytearray with a view
        # on it cannot be resized).
        with memoryview(self._records) as buffer, buffer[: self._records_size] as records:
            crc = zlib.crc32(records)
            compressed = self._compress(records)
        start = min(min(index[0::2]) for index in self._index.values())
        end = max(max(index[0::2]) for index in self._index.values())
        chunk_offset = self._stream.tell()
        chunk = _record_bytes(
            Chunk(
                compression=self._compression,
                data=compressed,
                message_start_time=start,
                message_end_time=end,
                uncompressed_crc=crc,
                uncompressed_size=self._records_size,
            )
        )
        self._stream.write(chunk)
        indexes_offset = chunk_offset + len(chunk)
        index_offsets: dict[int, int] = {}
        indexes: list[bytes] = []
        indexes_size = 0
        for channel_id, index in self._index.items():
            entry_bytes = 8 * len(index)
            record = _MESSAGE_INDEX.pack(
                _OPCODE_MESSAGE_INDEX,
                _MESSAGE_INDEX.size - 9 + entry_bytes,
                channel_id,
                entry_bytes,
            ) + struct.pack(f"<{len(index)}Q", *index)
            index_offsets[channel_id] = indexes_offset + indexes_size
            indexes.append(record)
            indexes_size += len(record)
            self._message_counts[channel_id] = (
                self._message_counts.get(channel_id, 0) + len(index) // 2
            )
        self._stream.write(b"".join(indexes))
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start,
                message_end_time=end,
                chunk_start_offset=chunk_offset,
                chunk_length=len(chunk),
                message_index_offsets=index_offsets,
                message_index_length=indexes_size,
                compression=self._compression,
                compressed_size=len(compressed),
                uncompressed_size=self._records_size,
            )
        )
        self._records_size, self._index = 0, {}

    def flush(self) -> None:
        """Close the open chunk (if it has messages) and hand the bytes to the OS."""
        self._close_chunk()
        self._stream.flush()

    def _statistics(self) -> Statistics:
        chunks = self._chunk_indexes
        return Statistics(
            message_count=sum(self._message_counts.values()),
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(chunks),
            message_start_time=min((c.message_start_time for c in chunks), default=0),
            message_end_time=max((c.message_end_time for c in chunks), default=0),
            channel_message_counts=dict(self._message_counts),
        )

    def finish(self) -> None:
        """Close the open chunk, write the data end, the summary and the footer, and flush
        (the stream stays open)."""
        self._close_chunk()
        self._stream.write(_record_bytes(DataEnd(data_section_crc=0)))
        summary_start = self._stream.tell()
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []
        groups: list[tuple[Opcode, Sequence[McapRecord]]] = [
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [self._statistics()]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.ATTACHMENT_INDEX, []),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        for opcode, records in groups:  # every group, empty ones too, as the mcap Writer does
            group_start = builder.count
            for record in records:
                record.write(builder)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + group_start,
                    group_length=builder.count - group_start,
                )
            )
        summary_offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary = builder.end()
        # The footer's CRC covers the summary and the footer up to the CRC itself.
        footer_start = _FOOTER_START.pack(
            Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start
        )
        crc = zlib.crc32(footer_start, zlib.crc32(summary))
        self._stream.write(summary)
        footer = Footer(
            summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc
        )
        self._stream.write(_record_bytes(footer))
        self._stream.write(MCAP0_MAGIC)
        self._stream.flush()
