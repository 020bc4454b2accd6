"""``aicub info FILE``: what a record holds and whether the recorder finished it.

Prints the duration (first to last log time), each channel with its message count and mean
rate (count / duration, as ``mcap info`` does), the metadata, and whether the file was closed
cleanly — if not, how much of it could be recovered and that ``aicub repair`` rewrites it.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from components.records import failure
from components.records.digest import channel_digests, format_digests, record_digest
from components.records.reader import Recording


@dataclass(frozen=True)
class ChannelInfo:
    key: str
    schema: str
    count: int
    rate_hz: float


@dataclass(frozen=True)
class RecordInfo:
    path: str
    size_bytes: int
    closed_cleanly: bool
    #: For a file that was not closed: bytes up to the last complete record, and why it stops.
    recovered_bytes: int
    problem: str | None
    start_ns: int | None
    end_ns: int | None
    duration_s: float
    message_count: int
    channels: list[ChannelInfo]
    metadata: dict[str, dict[str, str]]


def describe(recording: Recording) -> RecordInfo:
    span = recording.time_range()
    duration = 0.0 if span is None else (span[1] - span[0]) / 1e9
    channels = [
        ChannelInfo(key, schema, count, count / duration if duration > 0 else 0.0)
        for key, (schema, count) in sorted(recording.channel_counts().items())
    ]
    scan = None if recording.closed_cleanly else recording.scan()
    return RecordInfo(
        path=str(recording.path),
        size_bytes=recording.size,
        closed_cleanly=recording.closed_cleanly,
        recovered_bytes=recording.size if scan is None else scan.good_bytes,
        problem=None if scan is None else scan.stopped or "no summary or chunk index",
        start_ns=None if span is None else span[0],
        end_ns=None if span is None else span[1],
        duration_s=duration,
        message_count=sum(c.count for c in channels),
        channels=channels,
        metadata=recording.metadata(),
    )


def _clock(ns: int) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(ns / 1e9)) + f".{ns % 10**9:09d}"[:4]


def format_info(info: RecordInfo) -> str:
    lines = [f"file:      {info.path} ({info.size_bytes / 1e6:.3f} MB)"]
    if info.closed_cleanly:
        lines.append("closed:    cleanly (summary and index present)")
    else:
        lines.append(f"closed:    NO — {info.problem}")
        lines.append(
            f"recovered: {info.recovered_bytes} of {info.size_bytes} bytes, "
            f"{info.message_count} messages (rewrite with: aicub repair {info.path})"
        )
    if info.start_ns is not None and info.end_ns is not None:
        lines.append(f"start:     {_clock(info.start_ns)}")
        lines.append(f"end:       {_clock(info.end_ns)}")
    lines.append(f"duration:  {info.duration_s:.3f} s")
    lines.append(f"messages:  {info.message_count}")
    lines.append(f"channels:  {len(info.channels)}")
    if info.channels:
        width = max(len(c.key) for c in info.channels)
        swidth = max([6, *(len(c.schema) for c in info.channels)])
        lines.append(f"  {'key':<{width}}  {'schema':<{swidth}}  {'count':>8}  {'rate Hz':>8}")
        for c in info.channels:
            lines.append(
                f"  {c.key:<{width}}  {c.schema or '-':<{swidth}}  {c.count:>8}  {c.rate_hz:>8.2f}"
            )
    for name, data in info.metadata.items():
        lines.append(f"metadata {name}:")
        for key, value in data.items():
            shown = value if "\n" not in value else f"({value.count(chr(10)) + 1} lines)"
            lines.append(f"  {key}: {shown}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aicub info", description=__doc__)
    parser.add_argument("file", type=Path, help="MCAP record")
    parser.add_argument("--json", action="store_true", help="print the facts as JSON")
    parser.add_argument(
        "--digest",
        action="store_true",
        help="one SHA-256 per channel over its payloads in order, then 'digest <hex>' over "
        "the deterministic channels (equal for two lockstep runs of the same seed)",
    )
    args = parser.parse_args(argv)
    try:
        recording = Recording(args.file)
        if args.digest:
            channels = channel_digests(recording)
            print(
                json.dumps(
                    {"channels": [asdict(c) for c in channels], "digest": record_digest(channels)},
                    indent=2,
                )
                if args.json
                else format_digests(channels)
            )
            return 0
        info = describe(recording)
    except Exception as exc:  # any record: a one-line reason, never a traceback
        return failure.report("aicub info", exc)
    print(json.dumps(asdict(info), indent=2) if args.json else format_info(info))
    return 0
