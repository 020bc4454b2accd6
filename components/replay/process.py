"""``aicub replay FILE``: publish a record's messages on the bus with their recorded timing.

Payloads go out exactly as recorded, on their recorded keys (or remapped with ``--remap
OLD=NEW``, so that a replay can run beside a live robot). Control through the queryable
``replay/<name>/control`` (operations declared in :data:`protocols.services.REPLAY_CONTROL`):
``pause``, ``resume``, ``toggle``, ``step`` (``count``), ``seek`` (``offset`` s from the
file's first message), ``rate`` (``value``), ``status``; every reply carries the status — and
with the space bar when run in a terminal. Exits when the range has been played (never with
``--loop``). ``--reliable`` makes delivery lossless for re-running a component on a record.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
from pathlib import Path
from typing import Any

import zenoh

from components.records.reader import Recording, key_options_problem
from components.replay.keyboard import watch_keys
from components.replay.player import Player, Remap
from protocols.bus import Bus, BusOptions, qos_for
from protocols.codec import ProtocolError
from protocols.component import run_component
from protocols.rpc import Request
from protocols.services import (
    REPLAY_CONTROL,
    ReplayPause,
    ReplayRate,
    ReplayResume,
    ReplaySeek,
    ReplayStatus,
    ReplayStep,
    ReplayToggle,
)

#: Time given to zenoh to send the last messages before the session closes.
LINGER = 0.3


def control_key(name: str) -> str:
    return f"replay/{name}/control"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="aicub replay", description=__doc__)
    parser.add_argument("file", type=Path, help="MCAP record (a truncated one plays too)")
    parser.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1)")
    parser.add_argument("--loop", action="store_true", help="start over at the end")
    parser.add_argument(
        "--keys", nargs="+", action="extend", metavar="EXPR", help="only these key expressions"
    )
    parser.add_argument("--start", type=float, default=0.0, metavar="S", help="skip S seconds")
    parser.add_argument("--duration", type=float, metavar="S", help="play only S seconds")
    parser.add_argument(
        "--remap", action="append", default=[], metavar="OLD=NEW", help="key prefix substitution"
    )
    parser.add_argument("--paused", action="store_true", help="start paused (resume via control)")
    parser.add_argument(
        "--delay", type=float, default=0.0, metavar="S", help="wait S seconds before playing"
    )
    parser.add_argument(
        "--reliable",
        action="store_true",
        help="publish with congestion control BLOCK: every message arrives (a slow subscriber "
        "slows the replay) instead of each key's live QoS, which lets images be dropped",
    )
    parser.add_argument("--name", default="replay", help="component name (default replay)")
    BusOptions.add_arguments(parser)
    args = parser.parse_args(argv)
    if not args.file.is_file():
        parser.error(f"{args.file}: no such file")
    if not (args.rate > 0 and math.isfinite(args.rate)):
        parser.error(f"--rate {args.rate}: must be a positive number")
    for name in ("start", "delay"):
        if not getattr(args, name) >= 0:
            parser.error(f"--{name} {getattr(args, name)}: must be >= 0")
    if args.duration is not None and not args.duration > 0:
        parser.error(f"--duration {args.duration}: must be > 0")
    problem = key_options_problem(args.keys, args.name, control_key(args.name))
    if problem is not None:
        parser.error(problem)
    try:
        args.remap = Remap.parse(args.remap)
    except ValueError as exc:
        parser.error(str(exc))
    return args


class ReliablePublishers:
    """``publish(key, payload)`` with each key's live priority but congestion control BLOCK."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self._publishers: dict[str, zenoh.Publisher] = {}

    def __call__(self, key: str, payload: bytes) -> None:
        publisher = self._publishers.get(key)
        if publisher is None:
            qos = {**qos_for(key), "congestion_control": zenoh.CongestionControl.BLOCK}
            publisher = self._publishers[key] = self.bus.session.declare_publisher(key, **qos)
        publisher.put(payload)


def handle(player: Player, request: Request) -> dict[str, Any]:
    """One control request; raises ProtocolError on a bad one."""
    command = REPLAY_CONTROL.parse(request)
    try:
        match command:
            case ReplayPause():
                player.pause()
            case ReplayResume():
                player.resume()
            case ReplayToggle():
                player.toggle()
            case ReplayStep(count=count):
                player.step(count)
            case ReplaySeek(offset=offset):
                player.seek(offset)
            case ReplayRate(value=value):
                player.set_rate(value)
            case ReplayStatus():
                pass  # every reply is the status
            case _:
                raise AssertionError(f"{request.op} is declared but not served")
    except ValueError as exc:  # the player's own range checks
        raise ProtocolError(str(exc)) from None
    return player.status()


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    options = BusOptions.from_args(args)
    try:
        recording = Recording(args.file)
    except ValueError as exc:
        raise SystemExit(f"aicub replay: {exc}") from None

    def serve(bus: Bus, stop: threading.Event) -> None:
        log = logging.getLogger("aicub.replay")
        player = Player(
            recording,
            ReliablePublishers(bus) if args.reliable else bus.publish,
            rate=args.rate,
            keys=args.keys,
            start=args.start,
            duration=args.duration,
            loop=args.loop,
            remap=args.remap,
            paused=args.paused,
        )
        bus.serve(control_key(args.name), lambda request: handle(player, request))
        keys_thread = watch_keys(player, stop)
        state = "cleanly closed" if recording.closed_cleanly else "NOT closed (reading linearly)"
        log.info("replaying %s (%s) at rate %g", args.file, state, args.rate)
        try:
            if not stop.wait(args.delay):
                count = player.run(stop)
                log.info(
                    "published %d messages (%d failed, %d loops)",
                    count,
                    player.errors,
                    player.loops,
                )
                stop.wait(LINGER)
        finally:
            stop.set()
            if keys_thread is not None:
                keys_thread.join()  # restores the terminal

    return run_component(args.name, options, serve)
