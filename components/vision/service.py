"""``aicub vision``: the stereo vision service (the seed model's s_v and ρ sensor).

Subscribes to ``<robot>/cam/left``, ``<robot>/cam/right``, ``<robot>/head/state`` and
``<robot>/torso/state``; publishes one Observation per image pair on ``vision/hand`` (the
right hand's yellow marker), ``vision/hand_left`` (the left hand's magenta marker) and
``vision/object`` (``t`` = the images' sim time). ``--monocular`` uses the left eye alone
(pixels only, for the 2-D experiments). ``--debug-images`` also publishes each eye's image
with the detections drawn on ``vision/debug/cam/left|right``. ``vision/rpc`` answers ``info``
with counters and latency figures.

Threads: zenoh callbacks only decode, validate and pair the images; the states wait in the
service's :class:`~protocols.bus.Inbox` until the worker takes them (before it looks up a
pair's eye pose, at least every 0.1 s, and in lockstep before each tick: no Python runs per
state in zenoh's threads); the worker thread processes the newest complete pair. A pair that
completes while the worker is busy replaces the waiting one (the older one is dropped and
counted), so the output never lags behind a queue.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from components.history import JointHistory
from components.vision.detection import (
    AUTHORS_HAND,
    AUTHORS_OBJECT,
    SIM_HAND,
    SIM_HAND_LEFT,
    SIM_OBJECT,
    Blob,
    HsvRange,
    TargetColour,
)
from components.vision.observe import Observer, camera_of
from components.vision.sync import EyeName, ImagePair, StereoPairer
from kinematics import nominal_model
from protocols import keys
from protocols.arguments import number_above
from protocols.bus import Bus, BusOptions, Inbox
from protocols.codec import ProtocolError
from protocols.component import Lifecycle, run_component
from protocols.joints import PARTS
from protocols.lockstep import VISION_MEMBER, Participant, add_clock_argument
from protocols.messages import Image, JointState
from protocols.rpc import Request
from protocols.services import VISION

#: Target name → the key its Observations are published on.
OBSERVATION_KEYS = {
    "hand": keys.VISION_HAND,
    "hand_left": keys.VISION_HAND_LEFT,
    "object": keys.VISION_OBJECT,
}
#: Target name → its default colours (this project's simulator).
SIM_TARGETS = {"hand": SIM_HAND, "hand_left": SIM_HAND_LEFT, "object": SIM_OBJECT}
#: Target name → the authors' colours on the real iCub (they had no left-hand marker).
AUTHORS_TARGETS = {"hand": AUTHORS_HAND, "object": AUTHORS_OBJECT}
#: parts whose encoders place the eyes
EYE_PARTS = ("torso", "head")
#: Lockstep: sim seconds vision may lag the robot beyond the observation latency. Nothing of
#: the robot's waits for its observations (the ticks that read them do), so this only bounds
#: the image pairs in hand: with the robot's 30 Hz, one more.
LAG_PAST_LATENCY = 0.04

log = logging.getLogger("aicub.vision")


def debug_key(eye: str) -> str:
    """The annotated image of ``eye`` (under ``cam/`` so that it travels as bulk data)."""
    return f"vision/debug/cam/{eye}"


def annotate(image: Image, blobs: dict[str, Blob | None], seq: int) -> Image:
    """A copy of ``image`` with each blob's circle and centroid drawn (hand red, left hand
    cyan, object green)."""
    colours = {"hand": (255, 0, 0), "hand_left": (0, 255, 255), "object": (0, 255, 0)}
    rgb = image.array().copy()
    for name, blob in blobs.items():
        if blob is None:
            continue
        centre = (round(blob.u - 0.5), round(blob.v - 0.5))
        colour = colours.get(name, (255, 255, 255))
        cv2.circle(rgb, centre, max(1, round(blob.radius)), colour, 1)
        cv2.drawMarker(rgb, centre, colour, cv2.MARKER_CROSS, 6, 1)
    return Image(
        t=image.t,
        seq=seq,
        frame_id=image.frame_id,
        width=image.width,
        height=image.height,
        encoding="rgb8",
        data=rgb.tobytes(),
        K=image.K,
        D=image.D,
    )


class Throttle:
    """True at most once per ``interval`` seconds (for warnings that could repeat per frame)."""

    def __init__(self, interval: float) -> None:
        self.interval = interval
        self._last = -np.inf

    def __call__(self) -> bool:
        now = time.monotonic()
        if now - self._last < self.interval:
            return False
        self._last = now
        return True


class VisionService:
    """The service around one bus: subscriptions, the worker, publication and statistics."""

    def __init__(
        self,
        bus: Bus,
        observer: Observer,
        pairer: StereoPairer,
        history: JointHistory,
        debug_images: bool = False,
        stats_interval: float = 10.0,
    ) -> None:
        self.bus = bus
        #: The head's and torso's states wait here until the worker takes them.
        self.inbox = Inbox()
        self.observer = observer
        self.pairer = pairer
        self.history = history
        self.debug_images = debug_images
        self.stats_interval = stats_interval
        self._lock = threading.Lock()
        self._ready = threading.Condition(self._lock)
        self._waiting: tuple[ImagePair, float] | None = None
        #: Lockstep (:meth:`run_lockstep`): images and states stamped after the tick being
        #: handled, in arrival order (stamp, what to do with it at its tick), and the pairs
        #: completed at the tick, in order.
        self._early: list[tuple[float, Callable[[], None]]] | None = None
        self._pairs: list[tuple[ImagePair, float]] = []
        self._latencies: deque[float] = deque(maxlen=1000)
        self._warn_no_state = Throttle(5.0)
        self.pairs = 0
        self.dropped = 0
        self.without_state = 0

    # --- input (zenoh callback threads) --------------------------------------------------

    def subscribe(self) -> None:
        robot = self.bus.robot
        eyes: tuple[EyeName, ...] = ("left",) if self.pairer.monocular else ("left", "right")
        for eye in eyes:
            self.bus.subscribe(
                keys.camera(robot, eye),
                Image,
                self._image_handler(eye),
                validate=lambda _key, image: camera_of(image),
            )
        for part in EYE_PARTS:
            self.bus.subscribe(
                keys.state(robot, part),
                JointState,
                self._state_handler(part),
                validate=self._state_validator(part),
                inbox=self.inbox,  # taken by the worker, before it looks up a pair's eye pose
            )
        self.bus.serve(keys.VISION_RPC, self._rpc)

    def _image_handler(self, eye: EyeName) -> Callable[[str, Image], None]:
        def on_image(_key: str, image: Image) -> None:
            arrival = time.perf_counter()
            with self._lock:
                if self._early is not None:
                    self._early.append((image.t, lambda: self._pair_in_order(eye, image, arrival)))
                    return
                pair = self.pairer.add(eye, image)
                if pair is None:
                    return
                if self._waiting is not None:
                    self.dropped += 1
                self._waiting = (pair, arrival)
                self._ready.notify()

        return on_image

    def _pair_in_order(self, eye: EyeName, image: Image, arrival: float) -> None:
        pair = self.pairer.add(eye, image)
        if pair is not None:
            self._pairs.append((pair, arrival))

    def _state_handler(self, part: str) -> Callable[[str, JointState], None]:
        def on_state(_key: str, state: JointState) -> None:
            with self._lock:
                if self._early is not None:
                    self._early.append((state.t, lambda: self.history.add(part, state)))
                else:
                    self.history.add(part, state)

        return on_state

    @staticmethod
    def _state_validator(part: str) -> Callable[[str, JointState], None]:
        """Refuses a state naming a joint ``part`` does not have, or not naming all of its
        joints (the eye poses need every one; a missing joint would read as 0)."""

        def validate(_key: str, state: JointState) -> None:
            unknown = [n for n in state.names if n not in PARTS[part]]
            if unknown:
                raise ProtocolError(f"names: unknown joints of {part}: {unknown}")
            missing = [n for n in PARTS[part] if n not in state.names]
            if missing:
                raise ProtocolError(f"names: missing joints of {part}: {missing}")

        return validate

    def _rpc(self, request: Request) -> dict[str, Any]:
        VISION.parse(request)  # info is its only operation
        return self.stats()

    # --- the worker ----------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Process pairs until ``stop`` is set."""
        next_stats = time.monotonic() + self.stats_interval
        while not stop.is_set():
            with self._lock:
                if self._waiting is None:
                    self._ready.wait(timeout=0.1)
            self.inbox.take()
            self._process_waiting()
            if time.monotonic() >= next_stats:
                next_stats += self.stats_interval
                log.info("%s", self.stats())

    def run_lockstep(self, member: Participant, stop: Lifecycle) -> None:
        """Process every pair of every instant of the lockstep clock until ``stop`` is set:
        each tick's images are in when it is handled, so none is ever dropped. The robot may
        run ahead by the member's lookahead, so the images and states a tick uses are chosen
        by time, not arrival: those stamped up to the tick (the eye pose extrapolated from the
        newest state at or before the image if none follows it yet), the later ones at their
        tick."""
        with self._lock:
            self._early = []
        member.join(stop.requested)
        next_stats = time.monotonic() + self.stats_interval
        while (tick := member.next_tick(stop.is_set, take=self.inbox.take)) is not None:
            with self._lock:
                due = [act for stamp, act in self._early if stamp <= tick.t + 1e-9]
                # Stamps far beyond the tick are from before a robot restart: dropped.
                self._early = [
                    (stamp, act)
                    for stamp, act in self._early
                    if tick.t + 1e-9 < stamp <= tick.t + 1.0
                ]
                for act in due:
                    act()
                pairs, self._pairs = self._pairs, []
                poses = [
                    None if self.pairer.monocular else self.history.at(pair.t) for pair, _ in pairs
                ]
            for (pair, arrival), q in zip(pairs, poses, strict=True):
                self._process(pair, arrival, q)
            member.done(tick.t)
            if time.monotonic() >= next_stats:
                next_stats += self.stats_interval
                log.info("%s", self.stats())

    def _process_waiting(self) -> None:
        with self._lock:
            taken, self._waiting = self._waiting, None
            needs_q = taken is not None and not self.pairer.monocular
            q = self.history.at(taken[0].t) if needs_q else None
        if taken is not None:
            self._process(*taken, q)

    def _process(self, pair: ImagePair, arrival: float, q: dict[str, float] | None) -> None:
        if q is None and not self.pairer.monocular:
            self.without_state += 1
            if self._warn_no_state():
                log.warning(
                    "no head/torso state near image time t=%.3f: publishing pixels without xyz "
                    "(%d pairs so far)",
                    pair.t,
                    self.without_state,
                )
        try:
            seen = self.observer.observe(pair, q)
        except ProtocolError as exc:
            self.bus.rejections.reject(keys.camera(self.bus.robot, "left"), str(exc))
            return
        for name, s in seen.items():
            self.bus.publish(OBSERVATION_KEYS[name], s.observation)
        self._latencies.append(time.perf_counter() - arrival)
        self.pairs += 1
        if self.debug_images:
            for eye, image in (("left", pair.left), ("right", pair.right)):
                if image is not None:
                    blobs = {name: s.blobs.get(eye) for name, s in seen.items()}
                    self.bus.publish(debug_key(eye), annotate(image, blobs, self.pairs))

    def stats(self) -> dict[str, Any]:
        """Counters and the arrival → publication latency (ms) over the last 1000 pairs."""
        with self._lock:
            latencies = np.array(self._latencies) * 1e3
            out: dict[str, Any] = {
                "pairs": self.pairs,
                "dropped_busy": self.dropped,
                "stale_images": self.pairer.stale,
                "unmatched_images": self.pairer.unmatched,
                "without_state": self.without_state,
                "rays_missed": self.observer.rays_missed,
                "size_mismatches": self.observer.size_mismatches,
                "rejected": self.bus.rejections.snapshot(),
            }
        if latencies.size:
            out["latency_ms"] = {
                "median": float(np.median(latencies)),
                "p95": float(np.percentile(latencies, 95)),
                "max": float(latencies.max()),
                "n": int(latencies.size),
            }
        return out


def hsv_option(name: str) -> str:
    """The command-line option of a target's HSV ranges (``hand_left`` → ``--hand-left-hsv``)."""
    return f"--{name.replace('_', '-')}-hsv"


def _target(name: str, ranges: list[str] | None, default: TargetColour, min_area: float):
    if not ranges:
        return TargetColour(name, default.ranges, min_area)
    try:
        return TargetColour(name, tuple(HsvRange.parse(r) for r in ranges), min_area)
    except ValueError as exc:
        raise SystemExit(f"{hsv_option(name)}: {exc}") from None


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="aicub vision", description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    BusOptions.add_arguments(parser)
    parser.add_argument(
        "--monocular", action="store_true", help="left eye only, pixels only (2-D experiments)"
    )
    for name, default in SIM_TARGETS.items():
        shown = " ".join(str(r) for r in default.ranges)
        authors = AUTHORS_TARGETS.get(name)
        on_the_icub = (
            f";\nthe authors' on the real iCub: {' '.join(str(r) for r in authors.ranges)}"
            if authors
            else ""
        )
        parser.add_argument(
            hsv_option(name),
            action="append",
            metavar="H,S,V:H,S,V",
            help=f"HSV range of the {OBSERVATION_KEYS[name]} target, lower:upper on OpenCV's\n"
            f"scale (H 0-179, S and V 0-255), repeatable (united);\ndefault {shown} (the "
            f"simulator's colours){on_the_icub}",
        )
    parser.add_argument(
        "--min-area",
        type=number_above(0.0, inclusive=True),
        default=12.0,
        help="smallest blob, px²",
    )
    parser.add_argument(
        "--max-reprojection-px",
        type=number_above(0.0),
        default=6.0,
        help="no xyz when the triangulated point reprojects farther than this from a centroid "
        "(two blobs that are not one point; calibration error alone stays below it)",
    )
    parser.add_argument(
        "--pair-tolerance",
        type=number_above(0.0),
        default=1e-4,
        help="max Δt of a left/right pair, s",
    )
    parser.add_argument(
        "--debug-images", action="store_true", help="publish annotated images on vision/debug/cam/*"
    )
    parser.add_argument(
        "--stats-interval", type=number_above(0.0), default=10.0, help="log stats every s"
    )
    add_clock_argument(parser)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    targets = [
        _target(name, getattr(args, f"{name}_hsv"), default, args.min_area)
        for name, default in SIM_TARGETS.items()
    ]

    def serve(bus: Bus, stop: Lifecycle) -> None:
        service = VisionService(
            bus,
            Observer(nominal_model(), targets, args.max_reprojection_px),
            StereoPairer(monocular=args.monocular, tolerance=args.pair_tolerance),
            JointHistory(EYE_PARTS),
            debug_images=args.debug_images,
            stats_interval=args.stats_interval,
        )
        service.subscribe()
        if args.clock == "lockstep":
            # Its instants: the images'. Its observations are used by the ticks that read it
            # once their images are the observation latency old, and those ticks wait for
            # them; λ only bounds the pairs in hand to two.
            member = Participant(
                bus,
                VISION_MEMBER,
                lambda model: model.observation_latency + LAG_PAST_LATENCY,
                keys=(keys.camera(bus.robot, "*"),),
                output_latency=lambda model: model.observation_latency,
            )
            service.run_lockstep(member, stop)
        else:
            service.run(stop)

    return run_component("vision", BusOptions.from_args(args), serve)
