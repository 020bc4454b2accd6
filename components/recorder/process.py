"""``aicub record``: record everything on the bus (or the given keys) into an MCAP file.

Subscribes to ``**`` (or ``--keys``) and to liveliness changes, hands every sample to the
:class:`~components.recorder.recorder.Recorder`, and answers ``recorder/<name>/status``
(:data:`protocols.services.RECORDER_STATUS`) with its counters and the bad status requests it
refused, per key (declared after the subscriptions: a reply means the recorder is listening).
SIGINT/SIGTERM finish the file with its summary and index; SIGKILL loses at most about
``--flush-interval`` seconds. An existing record is never overwritten: a recorder restarted
with the same ``-o`` writes ``<stem>-1.mcap`` (then ``-2``…) next to it.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import platform
import shlex
import socket
import sys
import threading
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import zenoh

from components.recorder.recorder import Recorder
from components.recorder.writer import COMPRESSIONS, DEFAULT_CHUNK_SIZE, RotatingWriter, Rotation
from components.records.layout import META_DEPLOYMENT, META_RUN, META_VERSIONS
from components.records.reader import KeyFilter, key_options_problem
from protocols import keys
from protocols.bus import Bus, BusOptions
from protocols.component import Lifecycle, run_component
from protocols.lockstep import Participant, add_clock_argument
from protocols.rpc import Request
from protocols.services import RECORDER_STATUS

MIB = 1024 * 1024
#: Sim seconds the recorder may run behind the robot in lockstep: it publishes nothing that
#: others wait for, so only its queue bounds how far.
LOOKAHEAD = 0.2
#: Sim seconds between the instants the recorder reports on (how often it says it kept up).
INSTANTS_EVERY = 0.1


def status_key(name: str) -> str:
    return f"recorder/{name}/status"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="aicub record", description=__doc__)
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        help="MCAP file to write (default runs/record-<date>-<time>.mcap)",
    )
    parser.add_argument(
        "--keys",
        nargs="+",
        action="extend",
        metavar="EXPR",
        help="key expressions to record (default **)",
    )
    parser.add_argument("--name", default="recorder", help="component name (default recorder)")
    parser.add_argument(
        "--meta", action="append", default=[], metavar="KEY=VALUE", help="run metadata"
    )
    parser.add_argument("--deployment", type=Path, help="deployment file to store in the record")
    parser.add_argument("--compression", choices=COMPRESSIONS, default="zstd")
    parser.add_argument(
        "--flush-interval",
        type=float,
        default=0.5,
        metavar="S",
        help="close the open chunk and flush the file this often (bounds kill -9 loss)",
    )
    parser.add_argument(
        "--chunk-mb", type=float, default=DEFAULT_CHUNK_SIZE / MIB, help="largest chunk, MiB"
    )
    parser.add_argument("--queue-mb", type=float, default=256, help="receive queue bound, MiB")
    parser.add_argument("--split-size", type=float, metavar="MB", help="rotate at this size")
    parser.add_argument("--split-duration", type=float, metavar="S", help="rotate after S s")
    add_clock_argument(parser)
    BusOptions.add_arguments(parser)
    args = parser.parse_args(argv)
    for name in ("flush_interval", "chunk_mb", "queue_mb", "split_size", "split_duration"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            parser.error(f"--{name.replace('_', '-')} must be positive, got {value}")
    if args.deployment is not None and not args.deployment.is_file():
        parser.error(f"--deployment {args.deployment}: no such file")
    for item in args.meta:
        if "=" not in item or not item.partition("=")[0]:
            parser.error(f"--meta {item!r}: expected KEY=VALUE")
    problem = key_options_problem(args.keys, args.name, status_key(args.name))
    if problem is not None:
        parser.error(problem)
    return args


def unused_output(path: Path) -> Path:
    """``path``, or ``<stem>-1<suffix>``, ``<stem>-2<suffix>``… when a record of that name (or
    its first rotated file) exists: a recorder that the supervisor restarts with the same
    ``-o`` must not overwrite what the process it replaces recorded."""
    candidate, n = path, 0
    while candidate.exists() or candidate.with_name(f"{candidate.stem}_000{path.suffix}").exists():
        n += 1
        candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
    return candidate


def _version(package: str) -> str:
    try:
        return version(package)
    except PackageNotFoundError:
        return "not installed"


def run_metadata(
    args: argparse.Namespace, options: BusOptions, argv: list[str]
) -> dict[str, dict[str, str]]:
    """The metadata records every file of the run starts with."""
    versions = {
        "aicub": _version("aicub"),
        "zenoh": _version("eclipse-zenoh"),
        "mujoco": _version("mujoco"),
        "mcap": _version("mcap"),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "host": socket.gethostname(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "robot": options.robot,
        "keys": " ".join(args.keys or ["**"]),
        "command": shlex.join(["aicub", "record", *argv]),
    }
    metadata = {META_VERSIONS: versions}
    if args.meta:
        metadata[META_RUN] = dict(item.split("=", 1) for item in args.meta)
    if args.deployment is not None:
        metadata[META_DEPLOYMENT] = {
            "path": str(args.deployment.resolve()),
            "content": args.deployment.read_text(),
        }
    return metadata


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    options = BusOptions.from_args(args)
    wanted = args.output or Path("runs") / time.strftime("record-%Y%m%d-%H%M%S.mcap")
    output = unused_output(wanted)
    if output != wanted:
        print(f"aicub record: {wanted} exists, recording to {output}", file=sys.stderr)
    try:
        files = RotatingWriter(
            output,
            run_metadata(args, options, argv),
            Rotation(
                max_bytes=None if args.split_size is None else int(args.split_size * 1e6),
                max_seconds=args.split_duration,
            ),
            compression=args.compression,
            chunk_size=int(args.chunk_mb * MIB),
        )
    except OSError as exc:
        raise SystemExit(f"aicub record: cannot write {output}: {exc.strerror or exc}") from None
    recorder = Recorder(files, int(args.queue_mb * MIB), args.flush_interval)

    expressions = args.keys or ["**"]

    def take_part(bus: Bus, stop: Lifecycle) -> None:
        """Lockstep: an instant is done once every message reported for it is queued for the
        file (and the queue has room), so that the record is whole at any speed."""
        member = Participant(bus, args.name, LOOKAHEAD, period=INSTANTS_EVERY)
        member.join(stop.requested)
        while (tick := member.next_tick(stop.is_set)) is not None:
            while recorder.queue.queued_bytes > recorder.queue.capacity // 2 and not stop.is_set():
                time.sleep(0.01)  # the writer is behind: hold the clock rather than drop
            member.done(tick.t)

    def serve(bus: Bus, stop: Lifecycle) -> None:
        def on_sample_for(index: int):
            # A key matched by several expressions arrives once per subscriber: only the
            # first matching expression's subscriber records it.
            earlier = KeyFilter(expressions[:index]) if index else None

            def on_sample(sample: zenoh.Sample) -> None:
                key = str(sample.key_expr)
                if sample.kind == zenoh.SampleKind.PUT and not (earlier and earlier(key)):
                    recorder.submit(key, sample.payload.to_bytes())

            return on_sample

        def on_token(sample: zenoh.Sample) -> None:
            component = str(sample.key_expr).removeprefix(keys.alive(""))
            recorder.liveliness(component, sample.kind == zenoh.SampleKind.PUT)

        def on_status(request: Request) -> dict:
            RECORDER_STATUS.parse(request)  # refuses any other op, naming the one it knows
            return {**recorder.status(), "rejected": bus.rejections.snapshot()}

        subscribers = [bus.subscribe_raw(e, on_sample_for(i)) for i, e in enumerate(expressions)]
        subscribers.append(
            bus.session.liveliness().declare_subscriber(keys.ALIVE_ALL, on_token, history=True)
        )
        bus.serve(status_key(args.name), on_status)
        logging.getLogger("aicub.recorder").info(
            "recording %s to %s", " ".join(expressions), files.current.path
        )
        # A failed writer ends the run instead of silently recording nothing.
        threading.Thread(target=lambda: recorder.failed.wait() and stop.set(), daemon=True).start()
        if args.clock == "lockstep":
            take_part(bus, stop)
        else:
            stop.wait()
        for subscriber in subscribers:
            with contextlib.suppress(Exception):
                subscriber.undeclare()

    # The file is finished (summary, index) however the run ends, a failing session included.
    with recorder.start():
        return run_component(args.name, options, serve)
