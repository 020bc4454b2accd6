"""``aicub repair FILE [-o OUT]``: rewrite a record that was not closed into an indexed one.

Reads FILE linearly up to its last complete record (see :mod:`components.records.reader`) and
writes every schema, channel, message (payload, log and publish time, sequence), metadata and
attachment found into OUT with a summary and index, plus a ``repair`` metadata record saying
where it came from and what was cut. FILE itself is never modified.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from components.records.reader import Recording, Scan, linear_records

META_REPAIR = "repair"


def default_output(path: Path) -> Path:
    return path.with_name(f"{path.stem}.repaired{path.suffix or '.mcap'}")


def repair(source: Path, output: Path) -> Scan:
    """Write the recoverable part of ``source`` into ``output`` (atomically); returns the scan."""
    if output.resolve() == source.resolve():
        raise ValueError(f"{output}: the output must differ from the file being repaired")
    Recording(source)  # fails early on a missing or non-MCAP file
    scan = Scan()
    partial = output.with_name(output.name + ".part")
    try:
        _rewrite(source, partial, scan)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    os.replace(partial, output)
    return scan


def _rewrite(source: Path, partial: Path, scan: Scan) -> None:
    with open(partial, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(library="aicub-repair")
        schema_ids = {0: 0}
        channel_ids: dict[int, int] = {}
        for record in linear_records(source, scan):
            if isinstance(record, Schema) and record.id not in schema_ids:
                schema_ids[record.id] = writer.register_schema(
                    record.name, record.encoding, record.data
                )
            elif isinstance(record, Channel) and record.id not in channel_ids:
                channel_ids[record.id] = writer.register_channel(
                    record.topic,
                    record.message_encoding,
                    schema_ids.get(record.schema_id, 0),
                    dict(record.metadata),
                )
            elif isinstance(record, Message) and record.channel_id in channel_ids:
                writer.add_message(
                    channel_ids[record.channel_id],
                    record.log_time,
                    record.data,
                    record.publish_time,
                    record.sequence,
                )
                scan.message_count += 1
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
            elif isinstance(record, Attachment):
                writer.add_attachment(
                    record.create_time, record.log_time, record.name, record.media_type, record.data
                )
        writer.add_metadata(
            META_REPAIR,
            {
                "source": str(source),
                "source_bytes": str(source.stat().st_size),
                "recovered_bytes": str(scan.good_bytes),
                "messages": str(scan.message_count),
                "problem": scan.stopped or "none",
            },
        )
        writer.finish()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aicub repair", description=__doc__)
    parser.add_argument("file", type=Path, help="MCAP record that was not closed")
    parser.add_argument("-o", "--output", type=Path, help="default FILE stem + .repaired.mcap")
    parser.add_argument("--force", action="store_true", help="rewrite even a clean file")
    args = parser.parse_args(argv)
    output = args.output or default_output(args.file)
    try:
        if Recording(args.file).closed_cleanly and not args.force:
            print(f"{args.file} was closed cleanly: nothing to repair (--force rewrites it)")
            return 0
        scan = repair(args.file, output)
    except (OSError, ValueError) as exc:
        print(f"aicub repair: {exc}", file=sys.stderr)
        return 1
    print(
        f"wrote {output}: {scan.message_count} messages from {scan.good_bytes} of "
        f"{args.file.stat().st_size} bytes ({scan.stopped or 'file was complete'})"
    )
    return 0
