"""The message types on the bus. SI units on the wire: rad, rad/s, m, s, N."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

from protocols.codec import Message, ProtocolError, Record
from protocols.joints import PARTS


def _unit(unit: str, length: int | None = None) -> dict:
    return {"unit": unit, "length": length}


def _same_length(record: Record, *names: str) -> None:
    lengths = {n: len(getattr(record, n)) for n in names if getattr(record, n) is not None}
    if len(set(lengths.values())) > 1:
        detail = ", ".join(f"{n}={k}" for n, k in lengths.items())
        raise ProtocolError(f"lengths differ: {detail}")


def _no_repeats(names: list[str], where: str) -> None:
    if len(set(names)) != len(names):
        raise ProtocolError(f"{where}: repeated joint names")


@dataclass(frozen=True)
class JointState(Message):
    """Encoder readings of one part, motor-board order."""

    t: float = field(metadata={"unit": "s"})
    seq: int
    names: list[str]
    position: list[float] = field(metadata={"unit": "rad"})
    velocity: list[float] = field(metadata={"unit": "rad/s"})
    effort: list[float] | None = field(default=None, metadata={"unit": "N·m"})

    def _check(self) -> None:
        _same_length(self, "names", "position", "velocity", "effort")
        _no_repeats(self.names, "names")

    def as_dict(self) -> dict[str, float]:
        """Joint name → position (rad)."""
        return dict(zip(self.names, self.position, strict=True))


@dataclass(frozen=True)
class JointCommand(Message):
    """A velocity or position command to some joints of one part, from a named source."""

    t: float = field(metadata={"unit": "s"})
    seq: int
    source: str
    mode: Literal["velocity", "position"]
    names: list[str]
    values: list[float] = field(metadata={"unit": "rad/s (velocity) or rad (position)"})
    ref_speed: list[float] | None = field(default=None, metadata={"unit": "rad/s"})

    def _check(self) -> None:
        _same_length(self, "names", "values", "ref_speed")
        _no_repeats(self.names, "names")
        if not self.names:
            raise ProtocolError("names: empty command")
        if self.ref_speed is not None and any(s <= 0 for s in self.ref_speed):
            raise ProtocolError("ref_speed: must be positive")

    def check_part(self, part: str) -> None:
        """Raise ProtocolError unless every name is a joint of ``part``."""
        unknown = [n for n in self.names if n not in PARTS[part]]
        if unknown:
            raise ProtocolError(f"names: unknown joints of {part}: {unknown}")


@dataclass(frozen=True)
class Image(Message):
    """One camera frame, row-major rgb8, with the intrinsics it was rendered with."""

    t: float = field(metadata={"unit": "s"})
    seq: int
    frame_id: str
    width: int
    height: int
    encoding: Literal["rgb8"]
    data: bytes
    K: list[float] = field(metadata=_unit("px", 9))
    D: list[float] | None = None

    def _check(self) -> None:
        if not (0 < self.width <= 8192 and 0 < self.height <= 8192):
            raise ProtocolError(f"width/height: bad size {self.width}×{self.height}")
        expected = self.width * self.height * 3
        if len(self.data) != expected:
            raise ProtocolError(
                f"data: {len(self.data)} bytes, expected {expected} for "
                f"{self.width}×{self.height} rgb8"
            )

    def array(self):
        """The pixels as a read-only (height, width, 3) uint8 numpy array (no copy)."""
        import numpy as np

        return np.frombuffer(self.data, dtype=np.uint8).reshape(self.height, self.width, 3)


@dataclass(frozen=True)
class WorldTruth(Message):
    """Ground truth from the simulator: centres of the hand markers and the object, root frame."""

    t: float = field(metadata={"unit": "s"})
    seq: int
    hand_right: list[float] = field(metadata=_unit("m", 3))
    hand_left: list[float] = field(metadata=_unit("m", 3))
    object: list[float] = field(metadata=_unit("m", 3))


@dataclass(frozen=True)
class Touch(Message):
    """Contact on one palm (the iCub's compensated skin, summed): total normal force."""

    t: float = field(metadata={"unit": "s"})
    seq: int
    force: float = field(metadata={"unit": "N"})
    contact: bool


@dataclass(frozen=True)
class EyeDetection(Record):
    """A target in one eye's image: centroid and radius in pixels, or not visible."""

    visible: bool
    u: float | None = field(default=None, metadata={"unit": "px"})
    v: float | None = field(default=None, metadata={"unit": "px"})
    radius: float | None = field(default=None, metadata={"unit": "px"})
    #: the target is not seen whole (cut by the image border or partly hidden): u, v biased
    clipped: bool | None = None

    def _check(self) -> None:
        if self.visible and (self.u is None or self.v is None or self.radius is None):
            raise ProtocolError("visible detection needs u, v and radius")


@dataclass(frozen=True)
class Observation(Message):
    """A target seen by the eyes at the images' sim time; ``xyz`` when both eyes see it."""

    t: float = field(metadata={"unit": "s"})
    seq: int
    left: EyeDetection
    right: EyeDetection
    xyz: list[float] | None = field(default=None, metadata=_unit("m", 3))


@dataclass(frozen=True)
class Target(Message):
    """A reaching target for a controller: a root-frame point (m) or a left-eye pixel (px)."""

    t: float = field(metadata={"unit": "s"})
    seq: int
    space: Literal["3d", "2d"]
    position: list[float] = field(metadata={"unit": "m (3d) or px (2d)"})
    #: How long the move should take (s of sim time), for controllers that plan a motion
    #: (the IK baseline); None: the controller's own default.
    duration: float | None = field(default=None, metadata={"unit": "s"})

    def _check(self) -> None:
        want = 3 if self.space == "3d" else 2
        if len(self.position) != want:
            raise ProtocolError(f"position: {self.space} target needs {want} values")
        if self.duration is not None and self.duration <= 0:
            raise ProtocolError("duration: must be positive")


@dataclass(frozen=True)
class Belief(Message):
    """A controller's internal state after one update (units follow ``joints`` and ``space``).

    ``mu``, ``mu_dot``, ``action``, ``encoders``: rad, rad/s, rad/s, rad per joint.
    ``error_*`` are the prediction errors: proprioceptive s_p − μ (rad), visual s_v − g_v(μ)
    (m or px), dynamics μ′ − f (rad/s), velocity s_p′ − μ′ (rad/s); each None while its term
    is off (``error_proprio`` always a list in records before it could be None).
    ``hand_predicted`` is g_v(μ), ``hand_seen`` s_v, ``attractor`` ρ₁… (m or px), all in
    ``space``. ``free_energy`` is F of the errors: the sum of ½|e|²/Σ over the present terms.

    With learned variances (``learn_precisions``): ``sigma_proprio`` is Σ_p per joint (rad²),
    ``sigma_visual`` [Σ_v] of the seen hand (m² or px²; None without a visual term), the Σ of
    this tick's F, and ``faults`` the channels flagged faulty: ``encoder:<joint>`` (an entry
    of ``joints``), ``eye:left``, ``eye:right``, ``vision`` (the seen hand's term). All three
    None when the variances are fixed (and in records from before they existed).
    """

    t: float = field(metadata={"unit": "s"})
    seq: int
    controller: str
    space: Literal["3d", "2d", "joint"]
    joints: list[str]
    mu: list[float]
    mu_dot: list[float]
    action: list[float]
    encoders: list[float]
    free_energy: float
    error_proprio: list[float] | None
    error_dynamics: list[float]
    error_visual: list[float] | None = None
    hand_predicted: list[float] | None = None
    hand_seen: list[float] | None = None
    attractor: list[float] | None = None
    error_velocity: list[float] | None = None
    sigma_proprio: list[float] | None = field(
        default=None, metadata={"unit": "rad²", "omit_none": True}
    )
    sigma_visual: list[float] | None = field(
        default=None, metadata={"unit": "m² or px²", "omit_none": True}
    )
    faults: list[str] | None = field(default=None, metadata={"omit_none": True})

    def _check(self) -> None:
        _same_length(
            self,
            "joints",
            "mu",
            "mu_dot",
            "action",
            "encoders",
            "error_proprio",
            "error_velocity",
            "sigma_proprio",
        )
        for name in ("sigma_proprio", "sigma_visual"):
            values = getattr(self, name)
            if values is not None and not all(v > 0 and math.isfinite(v) for v in values):
                raise ProtocolError(f"{name}: variances must be positive and finite")


@dataclass(frozen=True)
class ExperimentEvent(Message):
    """A mark in a run's record: an experiment, a trial or a phase starts or ends.

    Metrics are computed from the record alone; these marks say which stretch of it is which
    trial, under which ``condition`` (a modality, a controller, a noise level …), towards which
    ``target`` (m in 3d, px in 2d). ``detail`` is free text (JSON by convention).
    """

    t: float = field(metadata={"unit": "s"})
    seq: int
    experiment: str
    kind: Literal["start", "trial_start", "trial_end", "event", "end"]
    trial: int = -1
    condition: str = ""
    space: Literal["3d", "2d"] | None = None
    target: list[float] | None = None
    detail: str = ""


#: The sensor faults the robot server injects (``<robot>/world/rpc`` ``inject_fault``): on
#: named encoders, on named eyes, or on the hand marker (both eyes at once).
ENCODER_FAULTS = ("encoder_stuck", "encoder_bias", "encoder_noise")
EYE_FAULTS = ("eye_black", "eye_frozen")
MARKER_FAULTS = ("marker_hidden",)
FAULT_KINDS = (*ENCODER_FAULTS, *EYE_FAULTS, *MARKER_FAULTS)
FaultKind = Literal[
    "encoder_stuck", "encoder_bias", "encoder_noise", "eye_black", "eye_frozen", "marker_hidden"
]
EYES = ("left", "right")
ARMS = ("right", "left")


@dataclass(frozen=True)
class SensorFault(Message):
    """A sensor fault's ``onset`` or ``end`` in the simulator, at the physics step ``t`` it
    took (or stopped taking) effect; ``id`` pairs the two. ``joints`` (joint ids), ``eyes`` or
    ``arms`` (whose marker) say where, ``bias`` (rad, ``encoder_bias``), ``sigma`` (rad,
    ``encoder_noise``) and ``duration`` (s; None: until cleared) as requested. An end's
    ``cause`` is ``expired``, ``cleared`` or ``reset`` (the world's)."""

    t: float = field(metadata={"unit": "s"})
    seq: int
    id: int
    kind: FaultKind
    phase: Literal["onset", "end"]
    joints: list[str] | None = None
    eyes: list[str] | None = None
    arms: list[str] | None = None
    bias: float | None = field(default=None, metadata={"unit": "rad"})
    sigma: float | None = field(default=None, metadata={"unit": "rad"})
    duration: float | None = field(default=None, metadata={"unit": "s"})
    cause: Literal["", "expired", "cleared", "reset"] = ""


@dataclass(frozen=True)
class ParameterChange(Message):
    """A controller's parameter changed at runtime (``aicub param set``): from ``previous`` to
    ``value`` at its tick of sim time ``t``, the first tick whose update used ``value``."""

    t: float = field(metadata={"unit": "s"})
    seq: int
    controller: str
    name: str
    value: float
    previous: float


#: Every message type, by name (the recorder's schema names).
MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.__name__: cls
    for cls in (
        JointState,
        JointCommand,
        Image,
        WorldTruth,
        Touch,
        Observation,
        Target,
        Belief,
        ExperimentEvent,
        ParameterChange,
        SensorFault,
    )
}


# --- the lockstep clock (protocols/lockstep.py) -------------------------------------------------

#: (producer, key) → how many messages it published on it (a lockstep watermark).
Watermark = dict[tuple[str, str], int]


def watermark_fields(watermark: Mapping[tuple[str, str], int]) -> dict[str, list]:
    """A watermark as a tick's (or a join reply's) three parallel lists, sorted."""
    items = sorted(watermark.items())
    return {
        "producers": [p for (p, _k), _n in items],
        "keys": [k for (_p, k), _n in items],
        "counts": [n for _pk, n in items],
    }


def watermark_of(producers: list[str], keys: list[str], counts: list[int]) -> Watermark:
    """The watermark of three parallel lists; raises ProtocolError if they do not match."""
    if not len(producers) == len(keys) == len(counts):
        raise ProtocolError(
            f"lengths differ: producers={len(producers)}, keys={len(keys)}, counts={len(counts)}"
        )
    if any(n < 0 for n in counts):
        raise ProtocolError("counts: must be ≥ 0")
    return {(p, k): n for p, k, n in zip(producers, keys, counts, strict=True)}


@dataclass(frozen=True)
class ClockTick(Message):
    """The robot has published everything stamped ``t``; the watermark says which messages of
    the participants have been reported so far, ``members`` who takes part, and the time
    model is the clock's (so that a record says which one it ran with)."""

    t: float = field(metadata={"unit": "s"})
    seq: int
    members: list[str]
    due: list[str]  #: the members this instant is due to (the others skip it)
    producers: list[str]
    keys: list[str]
    counts: list[int]
    command_latency: float = field(metadata={"unit": "s"})
    observation_latency: float = field(metadata={"unit": "s"})

    def _check(self) -> None:
        watermark_of(self.producers, self.keys, self.counts)

    @property
    def watermark(self) -> Watermark:
        return watermark_of(self.producers, self.keys, self.counts)


@dataclass(frozen=True)
class ClockDone(Message):
    """Participant ``name`` is done with instant ``t``: ``counts`` messages published so far on
    each of ``keys``. With ``until``, also with every instant of its before ``until``: the
    robot need not wait for it (nor tick it) there — a driver that only looks again at
    ``until`` lets the world run to it in one go."""

    t: float = field(metadata={"unit": "s"})
    seq: int
    name: str
    keys: list[str]
    counts: list[int]
    until: float | None = field(default=None, metadata={"unit": "s"})

    def _check(self) -> None:
        if len(self.keys) != len(self.counts):
            raise ProtocolError(f"lengths differ: keys={len(self.keys)}, counts={len(self.counts)}")
        if any(n < 0 for n in self.counts):
            raise ProtocolError("counts: must be ≥ 0")
        if self.until is not None and self.until <= self.t:
            raise ProtocolError(f"until: {self.until} s is not after t = {self.t} s")
