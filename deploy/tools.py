"""Looking at the bus from a terminal: ``aicub topics``, ``aicub echo KEY``, ``aicub snapshot``.

- ``topics`` listens to every key for a few seconds and prints each live key with its message
  rate, size and type (plus the live components' liveliness tokens), like ``yarp name list``.
- ``echo KEY`` prints every message on a key expression decoded, one line each, images as a
  summary (size, mean colour) instead of their bytes; like ``yarp read``.
- ``snapshot`` saves the next pair of eye images (same ``seq``) as ``left.png`` and
  ``right.png``.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from protocols import keys
from protocols.arguments import key_expression, number_above, whole_number
from protocols.bus import Bus, BusOptions, RouterUnreachableError, connect_within
from protocols.codec import Message, ProtocolError, unpack
from protocols.messages import MESSAGE_TYPES, Image

#: Key patterns → the message type published there, tried first when decoding.
_KEY_TYPES = (
    ("/state", "JointState"),
    ("/command", "JointCommand"),
    ("/cam/", "Image"),
    ("/world/truth", "WorldTruth"),
    ("/skin/", "Touch"),
    ("vision/", "Observation"),
    ("/belief", "Belief"),
    ("/target", "Target"),
)
_MAX_LIST = 12  # items of a list printed before eliding
#: Seconds a tool waits for the router before it gives up (a component waits forever).
CONNECT_TIMEOUT_S = 5.0


def decode_any(key: str, payload: bytes) -> Message | Any:
    """The payload as the message type its key suggests, else any type that validates it,
    else the raw msgpack value; raises ProtocolError if it is not msgpack at all."""
    guessed = [name for pattern, name in _KEY_TYPES if pattern in key]
    for name in [*guessed, *(n for n in MESSAGE_TYPES if n not in guessed)]:
        try:
            return MESSAGE_TYPES[name].decode(payload)
        except ProtocolError:
            continue
    return unpack(payload, key)


def describe(value: Any) -> str:
    """One line for a decoded message: fields in order, images and bytes summarised."""
    if isinstance(value, Image):
        pixels = value.array()
        mean = pixels.reshape(-1, 3).mean(axis=0)
        k = value.K
        return (
            f"Image t={value.t:.3f} seq={value.seq} frame_id={value.frame_id} "
            f"{value.width}x{value.height} {value.encoding} fx={k[0]:.2f} fy={k[4]:.2f} "
            f"cx={k[2]:.1f} cy={k[5]:.1f} mean_rgb=({mean[0]:.0f}, {mean[1]:.0f}, {mean[2]:.0f})"
        )
    if isinstance(value, Message):
        fields = " ".join(f"{k}={_short(v)}" for k, v in value.to_dict().items())
        return f"{type(value).__name__} {fields}"
    return f"(undeclared) {_short(value)}"


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (bytes, bytearray)):
        return f"<{len(value)} bytes>"
    if isinstance(value, list):
        items = [_short(v) for v in value[:_MAX_LIST]]
        more = f", … {len(value) - _MAX_LIST} more" if len(value) > _MAX_LIST else ""
        return "[" + ", ".join(items) + more + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_short(v)}" for k, v in value.items()) + "}"
    return repr(value) if isinstance(value, str) else str(value)


class KeyStats:
    """Arrival counts, sizes and wall-clock times per key."""

    def __init__(self) -> None:
        self.count: dict[str, int] = {}
        self.bytes: dict[str, int] = {}
        self.first: dict[str, float] = {}
        self.last: dict[str, float] = {}
        self.sample: dict[str, bytes] = {}
        self._lock = threading.Lock()

    def add(self, key: str, payload: bytes, now: float) -> None:
        with self._lock:
            if key not in self.count:
                self.count[key], self.bytes[key], self.first[key] = 0, 0, now
                self.sample[key] = payload
            self.count[key] += 1
            self.bytes[key] += len(payload)
            self.last[key] = now

    def rate(self, key: str, duration: float) -> float:
        """Messages per second: from the spread of arrivals, or over ``duration`` if few."""
        n, span = self.count[key], self.last[key] - self.first[key]
        return (n - 1) / span if n > 2 and span > 0 else n / duration


def bus_parser(prog: str, description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=description)
    BusOptions.add_arguments(parser)
    return parser


def connect(prog: str, args: argparse.Namespace) -> Bus:
    """The tool's bus, or exit 1 saying that the router cannot be reached."""
    try:
        return connect_within(BusOptions.from_args(args), CONNECT_TIMEOUT_S)
    except RouterUnreachableError as exc:
        raise SystemExit(f"{prog}: {exc}") from None


def main_topics(argv: list[str] | None = None) -> int:
    parser = bus_parser("aicub topics", "List live keys with their rates.")
    parser.add_argument(
        "--duration", type=number_above(0, unit="seconds"), default=3.0, help="seconds to listen"
    )
    parser.add_argument(
        "--key", type=key_expression, default="**", help="key expression to list (default **)"
    )
    args = parser.parse_args(argv)
    stats = KeyStats()
    with connect(parser.prog, args) as bus:

        def on_sample(sample: zenoh.Sample) -> None:
            stats.add(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic())

        bus.subscribe_raw(args.key, on_sample)
        started = time.monotonic()
        with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C: list what was heard so far
            time.sleep(args.duration)
        listened = time.monotonic() - started
        components = bus.alive_components()
    if not stats.count:
        print(f"no messages on {args.key!r} in {listened:.3g} s")
    else:
        width = max(len(k) for k in stats.count)
        print(f"{'key':<{width}}  {'rate Hz':>8}  {'msgs':>6}  {'bytes/msg':>9}  type")
        for key in sorted(stats.count):
            n = stats.count[key]
            kind = _type_name(key, stats.sample[key])
            print(
                f"{key:<{width}}  {stats.rate(key, listened):8.1f}  {n:6d}  "
                f"{stats.bytes[key] // n:9d}  {kind}"
            )
    print("components alive: " + (", ".join(components) if components else "(none)"))
    return 0


def _type_name(key: str, payload: bytes) -> str:
    try:
        value = decode_any(key, payload)
    except ProtocolError:
        return "(not msgpack)"
    return type(value).__name__ if isinstance(value, Message) else "(msgpack)"


def main_echo(argv: list[str] | None = None) -> int:
    parser = bus_parser("aicub echo", "Print decoded messages on a key (like yarp read).")
    parser.add_argument(
        "key", type=key_expression, help="key expression, e.g. icubSim/right_arm/state"
    )
    parser.add_argument(
        "--count", type=whole_number, default=0, help="stop after N messages (0: never)"
    )
    parser.add_argument(
        "--timeout",
        type=number_above(0, inclusive=True, unit="seconds"),
        default=0.0,
        help="give up after S s (0: never)",
    )
    args = parser.parse_args(argv)
    done = threading.Event()
    printed = 0
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        nonlocal printed
        key = str(sample.key_expr)
        try:
            line = describe(decode_any(key, sample.payload.to_bytes()))
        except ProtocolError as exc:
            line = f"(bad payload) {exc}"
        with lock:
            if done.is_set():
                return
            print(f"{key}: {line}", flush=True)
            printed += 1
            if args.count and printed >= args.count:
                done.set()

    with connect(parser.prog, args) as bus:
        bus.subscribe_raw(args.key, on_sample)
        try:
            finished = done.wait(args.timeout or None)
        except KeyboardInterrupt:
            finished = True
    if not finished:
        print(
            f"aicub echo: {printed} message(s) on {args.key!r} in {args.timeout:g} s",
            file=sys.stderr,
        )
        return 1
    return 0


def main_snapshot(argv: list[str] | None = None) -> int:
    parser = bus_parser("aicub snapshot", "Save both eyes' current images as PNG.")
    parser.add_argument("-o", "--output", type=Path, default=Path("."), help="directory")
    parser.add_argument(
        "--timeout", type=number_above(0, unit="seconds"), default=5.0, help="seconds to wait"
    )
    args = parser.parse_args(argv)
    out: Path = args.output
    if out.exists() and not out.is_dir():
        parser.error(f"argument -o/--output: {str(out)!r} exists and is not a directory")
    import cv2  # only this tool needs OpenCV

    images: dict[str, dict[int, Image]] = {"left": {}, "right": {}}
    pair: list[tuple[Image, Image]] = []
    ready = threading.Event()
    lock = threading.Lock()

    def on_image(eye: str):
        def store(_key: str, image: Image) -> None:
            with lock:
                images[eye][image.seq] = image
                other = images["right" if eye == "left" else "left"].get(image.seq)
                if other is not None and not ready.is_set():
                    pair.append((image, other) if eye == "left" else (other, image))
                    ready.set()

        return store

    with connect(parser.prog, args) as bus:
        for eye in images:
            bus.subscribe(keys.camera(bus.robot, eye), Image, on_image(eye))
        ok = ready.wait(args.timeout)
    if not ok:
        print(f"aicub snapshot: no image pair within {args.timeout:g} s", file=sys.stderr)
        return 1
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"aicub snapshot: -o/--output: cannot create {str(out)!r} ({exc})", file=sys.stderr)
        return 1
    for eye, image in zip(("left", "right"), pair[0], strict=True):
        path = out / f"{eye}.png"
        if not cv2.imwrite(str(path), cv2.cvtColor(image.array(), cv2.COLOR_RGB2BGR)):
            print(f"aicub snapshot: could not write {path}", file=sys.stderr)
            return 1
        print(f"{path}  t={image.t:.3f} seq={image.seq} {image.width}x{image.height}")
    return 0
