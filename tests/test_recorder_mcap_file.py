"""The recorder's MCAP writer against the mcap library's ``Writer``: the same calls, the same
bytes (so every MCAP reader reads the recorder's files as it reads the library's)."""

from __future__ import annotations

import io

import pytest
from mcap.writer import CompressionType, Writer

from components.recorder.mcap_file import COMPRESSIONS, McapFile

LIBRARY_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


class Both:
    """Makes each call on the library's Writer and on an McapFile."""

    def __init__(self, compression: str, chunk_size: int) -> None:
        self.theirs, self.ours = io.BytesIO(), io.BytesIO()
        self.writer = Writer(
            self.theirs, chunk_size=chunk_size, compression=LIBRARY_COMPRESSION[compression]
        )
        self.writer.start(library="test/1")
        self.file = McapFile(self.ours, "test/1", compression, chunk_size)

    def channel(self, topic: str, schema: bytes | None) -> int:
        schema_id = 0
        if schema is not None:
            schema_id = self.writer.register_schema(topic.upper(), "jsonschema", schema)
            assert self.file.add_schema(topic.upper(), "jsonschema", schema) == schema_id
        channel_id = self.writer.register_channel(topic, "msgpack", schema_id)
        assert self.file.add_channel(topic, "msgpack", schema_id) == channel_id
        return channel_id

    def message(self, channel_id: int, log_time: int, publish_time: int, seq: int, data: bytes):
        self.writer.add_message(channel_id, log_time, data, publish_time, seq)
        self.file.add_message(channel_id, log_time, publish_time, seq, data)

    def finish(self) -> tuple[bytes, bytes]:
        self.writer.finish()
        self.file.finish()
        return self.theirs.getvalue(), self.ours.getvalue()


def test_the_compressions_are_the_libraries():
    assert set(COMPRESSIONS) == set(LIBRARY_COMPRESSION)


@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_same_bytes_as_the_mcap_writer(compression):
    """Metadata before and between chunks, channels with and without a schema appearing
    mid-run, chunks closed by size and by flush, log times out of order, a sequence
    number at its largest, a file flushed twice in a row."""
    both = Both(compression, chunk_size=50_000)
    for target in (both.writer, both.file):
        target.add_metadata("run", {"experiment": "unit", "seed": "7"})
    image = both.channel("cam/left", b'{"type": "object"}')
    state = both.channel("arm/state", b'{"type": "object"}')
    payload = bytes(range(256))
    for n in range(400):
        both.message(state, 10_000 + 10 * n, 5 * n, n, payload[: 20 + n % 200])
        if n % 30 == 0:
            both.message(image, 10_000 + 10 * n + 3, 5 * n, n, payload * (40 + n % 7))
        if n == 150:
            raw = both.channel("junk/raw", None)
            both.message(raw, 9_000, 9_000, 2**32 - 1, b"\xc1")  # earlier than the chunk
            both.writer.flush()
            both.file.flush()
            both.writer.flush()
            both.file.flush()
            both.writer.add_metadata("later", {"k": "v"})
            both.file.add_metadata("later", {"k": "v"})
    theirs, ours = both.finish()
    assert ours == theirs


@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_same_bytes_without_messages(compression):
    both = Both(compression, chunk_size=1024)
    both.channel("cam/left", b"{}")  # a channel with no message: its chunk is never written
    both.writer.add_metadata("recorder", {"dropped": "0"})
    both.file.add_metadata("recorder", {"dropped": "0"})
    theirs, ours = both.finish()
    assert ours == theirs
