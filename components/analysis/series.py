"""A recorded run as numpy time series: the one reader of records for plots, video and metrics.

:func:`load_run` reads one or more MCAP files (a rotated run is several; a truncated file is
read up to its last complete chunk) and :func:`collect` turns their decoded messages into
:class:`Run`: one array per quantity, one row per message, the time axis the messages' own
simulation time ``t`` (s). Units are the wire's (rad, rad/s, m, px); conversions to degrees or
centimetres happen only where a human looks (the plots). A missing optional value (the hand
not seen, no attractor yet) is a row of NaN, so that rows stay aligned with ``t``.

Images are not held here (a minute of both eyes is ~800 MB); only each eye's intrinsics are
kept, from its first image. :func:`images` streams them when a frame-by-frame pass needs them.
The eyes are the robot's cameras ``<robot>/cam/<eye>``; images the vision service derives
(``vision/debug/cam/<eye>``, already annotated) are not camera images and are left aside.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from components.records.layout import decode_payload
from components.records.reader import Recording
from kinematics import PinholeCamera
from protocols.codec import ProtocolError
from protocols.joints import joint_id
from protocols.messages import (
    Belief,
    ExperimentEvent,
    Image,
    JointState,
    Observation,
    Target,
    WorldTruth,
)

log = logging.getLogger("aicub.analysis")

Eye = Literal["left", "right"]

#: The schema names :func:`load_run` decodes; everything else is skipped undecoded.
_WANTED = {"JointState", "Belief", "Observation", "Target", "WorldTruth", "ExperimentEvent"}


def camera_eye(key: str) -> str | None:
    """The eye of a robot camera key ``<robot>/cam/<eye>``, None for any other key."""
    parts = key.split("/")
    is_camera = len(parts) >= 3 and parts[-2] == "cam" and parts[0] != "vision"
    return parts[-1] if is_camera and parts[-1] in ("left", "right") else None


def _rows(values: Sequence[Sequence[float] | None], width: int) -> np.ndarray:
    """(N, width) float array; a None row (or one of another length) is NaN."""
    out = np.full((len(values), width), np.nan)
    for i, v in enumerate(values):
        if v is not None and len(v) == width:
            out[i] = v
    return out


def _width(values: Iterable[Sequence[float] | None]) -> int:
    """The length of the first non-None value (0 when all are None)."""
    return next((len(v) for v in values if v is not None), 0)


def _eye_rows(dets: Sequence) -> np.ndarray:
    """(N, 3) u, v, radius (px) of EyeDetections; NaN where not visible."""
    return _rows([(d.u, d.v, d.radius) if d.visible else None for d in dets], 3)


@dataclass(frozen=True)
class JointSeries:
    """One part's encoders: ``position`` (N, J) rad and ``velocity`` (N, J) rad/s at ``t``."""

    key: str
    part: str
    names: tuple[str, ...]
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray

    @property
    def joint_ids(self) -> tuple[str, ...]:
        return tuple(joint_id(self.part, n) for n in self.names)

    def at(self, t: float) -> dict[str, float]:
        """Joint id → position (rad) at time ``t``: linear between the two samples around
        ``t``, the first or last sample outside the recorded span."""
        return {
            jid: float(np.interp(t, self.t, self.position[:, j]))
            for j, jid in enumerate(self.joint_ids)
        }


@dataclass(frozen=True)
class ObservationSeries:
    """A vision target: per-eye ``left``/``right`` (N, 3) u, v, radius (px), ``xyz`` (N, 3) m
    in the root frame; NaN rows where not seen (xyz: not seen by both eyes)."""

    key: str
    t: np.ndarray
    left: np.ndarray
    right: np.ndarray
    xyz: np.ndarray

    def eye(self, eye: Eye) -> np.ndarray:
        return self.left if eye == "left" else self.right

    def index_at(self, t: float, tolerance: float) -> int | None:
        """The row of the observation of time ``t`` (within ``tolerance`` s), or None."""
        return _nearest(self.t, t, tolerance)


@dataclass(frozen=True)
class TruthSeries:
    """The simulator's ground truth (root frame, m): hand markers and object, (N, 3) each."""

    t: np.ndarray
    hand_right: np.ndarray
    hand_left: np.ndarray
    object: np.ndarray

    def hand(self, arm: str) -> np.ndarray:
        return self.hand_right if arm == "right" else self.hand_left


@dataclass(frozen=True)
class TargetSeries:
    """Targets sent to one controller: ``position`` (N, 3) m or (N, 2) px."""

    controller: str
    space: str
    t: np.ndarray
    position: np.ndarray


@dataclass(frozen=True)
class EventSeries:
    """Experiment marks (trial starts and ends…) in record order."""

    t: np.ndarray
    experiment: tuple[str, ...]
    kind: tuple[str, ...]
    trial: tuple[int, ...]
    condition: tuple[str, ...]
    marks: tuple[ExperimentEvent, ...] = ()  #: the messages themselves (targets, details)

    def times(self, kind: str) -> np.ndarray:
        """Sim times (s) of the marks of one ``kind`` (e.g. "trial_start")."""
        return self.t[[k == kind for k in self.kind]] if len(self.t) else self.t


@dataclass(frozen=True)
class BeliefSeries:
    """One controller's Belief messages as arrays (see :class:`protocols.messages.Belief`).

    Per joint (N, J): ``mu`` and ``encoders`` (rad), ``mu_dot`` and ``action`` (rad/s),
    ``error_proprio`` s_p − μ (rad), ``error_velocity`` s_p′ − μ′ (rad/s), ``error_dynamics``
    μ′ − f (rad/s); NaN where a term was off or not recorded. Visual (N, K) in
    ``space`` units (m for 3d, px for 2d): ``error_visual`` s_v − g_v(μ), ``hand_predicted``
    g_v(μ), ``hand_seen`` s_v; ``attractor`` (N, A) holds ρ₁… (the target first, a gain may
    follow). ``free_energy`` (N,). With learned precisions (``learn_precisions``)
    ``sigma_proprio`` (N, J, rad²) and ``sigma_visual`` (N, 1, m² or px²), NaN where not
    recorded, and ``faults`` the channels flagged at each row (empty tuples otherwise).
    """

    key: str
    controller: str
    space: str
    joints: tuple[str, ...]
    t: np.ndarray
    mu: np.ndarray
    mu_dot: np.ndarray
    action: np.ndarray
    encoders: np.ndarray
    free_energy: np.ndarray
    error_proprio: np.ndarray
    error_velocity: np.ndarray
    error_dynamics: np.ndarray
    error_visual: np.ndarray
    hand_predicted: np.ndarray
    hand_seen: np.ndarray
    attractor: np.ndarray
    sigma_proprio: np.ndarray
    sigma_visual: np.ndarray
    faults: list[tuple[str, ...]]

    @property
    def learned(self) -> bool:
        """Whether the controller published learned variances."""
        return bool(np.isfinite(self.sigma_proprio).any() or np.isfinite(self.sigma_visual).any())

    def fault_spans(self) -> dict[str, list[tuple[float, float]]]:
        """Channel → the (start, end) sim times (s) of each stretch it was flagged, from its
        first flagged row to the first row without it (the last row's time if it never
        cleared), channels in the order they were first flagged."""
        spans: dict[str, list[tuple[float, float]]] = {}
        since: dict[str, float] = {}
        for t, flagged in zip(self.t, self.faults, strict=True):
            for channel in flagged:
                since.setdefault(channel, float(t))
                spans.setdefault(channel, [])
            for channel in [c for c in since if c not in flagged]:
                spans[channel].append((since.pop(channel), float(t)))
        for channel, start in since.items():
            spans[channel].append((start, float(self.t[-1])))
        return spans

    @property
    def is_head(self) -> bool:
        """A head controller: every belief joint is a head joint."""
        return all(j.startswith("head/") for j in self.joints)

    @property
    def arm(self) -> str | None:
        """ "right" or "left" for an arm controller (from its belief joints), else None."""
        for side in ("right", "left"):
            if any(j.startswith(f"{side}_arm/") for j in self.joints):
                return side
        return None

    @property
    def visual_size(self) -> int:
        """Dimension of a visual point: 3 (m, root frame) or 2 (px, left image)."""
        return 2 if self.space == "2d" else 3

    @property
    def target(self) -> np.ndarray:
        """(N, K) the attractor's target point ρ₁..ρ_K (NaN when the controller had none)."""
        k = self.visual_size
        if self.attractor.shape[1] < k:
            return np.full((len(self.t), k), np.nan)
        return self.attractor[:, :k]

    def index_before(self, t: float, max_age: float) -> int | None:
        """The last update at or before ``t`` (at most ``max_age`` s old), or None."""
        i = int(np.searchsorted(self.t, t + 1e-9, side="right")) - 1
        if i < 0 or t - self.t[i] > max_age:
            return None
        return i


def _nearest(times: np.ndarray, t: float, tolerance: float) -> int | None:
    if len(times) == 0:
        return None
    i = int(np.searchsorted(times, t))
    best = min((j for j in (i - 1, i) if 0 <= j < len(times)), key=lambda j: abs(times[j] - t))
    return best if abs(times[best] - t) <= tolerance else None


@dataclass
class Run:
    """Everything of a run but its images, by stream (see the module docstring)."""

    joints: dict[str, JointSeries] = field(default_factory=dict)  # by part
    beliefs: dict[str, BeliefSeries] = field(default_factory=dict)  # by controller
    observations: dict[str, ObservationSeries] = field(default_factory=dict)  # by key
    targets: dict[str, TargetSeries] = field(default_factory=dict)  # by controller
    truth: TruthSeries | None = None
    events: EventSeries | None = None
    cameras: dict[str, PinholeCamera] = field(default_factory=dict)  # by eye
    #: Messages left out, with why (a second robot prefix, a controller changing its joints).
    skipped: dict[str, int] = field(default_factory=dict)

    def encoders_at(self, t: float, parts: Iterable[str] | None = None) -> dict[str, float]:
        """Joint id → position (rad) of every recorded part (or ``parts``) at time ``t``."""
        q: dict[str, float] = {}
        for part, series in self.joints.items():
            if parts is None or part in parts:
                q.update(series.at(t))
        return q

    @property
    def span(self) -> tuple[float, float] | None:
        """(first, last) sim time over all series, None for an empty run."""
        times = [s.t for s in (*self.joints.values(), *self.beliefs.values()) if len(s.t)]
        times += [s.t for s in self.observations.values() if len(s.t)]
        if self.truth is not None and len(self.truth.t):
            times.append(self.truth.t)
        if not times:
            return None
        return min(float(t[0]) for t in times), max(float(t[-1]) for t in times)


class _Collector:
    """Accumulates messages per stream, then builds the arrays once."""

    def __init__(self) -> None:
        self.states: dict[str, list[JointState]] = {}
        self.state_keys: dict[str, str] = {}
        self.beliefs: dict[str, list[Belief]] = {}
        self.belief_keys: dict[str, str] = {}
        self.observations: dict[str, list[Observation]] = {}
        self.targets: dict[str, list[Target]] = {}
        self.truth: list[WorldTruth] = []
        self.truth_key: str | None = None
        self.events: list[ExperimentEvent] = []
        self.cameras: dict[str, PinholeCamera] = {}
        self.skipped: dict[str, int] = {}

    def skip(self, key: str, why: str) -> None:
        reason = f"{key}: {why}"
        if reason not in self.skipped:
            log.warning("left out of the analysis: %s", reason)
        self.skipped[reason] = self.skipped.get(reason, 0) + 1

    def add(self, key: str, message: object) -> None:
        if isinstance(message, JointState):
            part = key.split("/")[-2]
            first = self.state_keys.setdefault(part, key)
            if first != key:
                self.skip(key, f"a second source of {part} states (using {first})")
                return
            states = self.states.setdefault(part, [])
            if states and tuple(message.names) != tuple(states[0].names):
                self.skip(key, "joint names changed")
                return
            states.append(message)
        elif isinstance(message, Belief):
            first = self.belief_keys.setdefault(message.controller, key)
            beliefs = self.beliefs.setdefault(message.controller, [])
            if first != key:
                self.skip(key, f"controller {message.controller} also publishes on {first}")
            elif beliefs and (message.joints, message.space) != (
                beliefs[0].joints,
                beliefs[0].space,
            ):
                self.skip(key, "belief joints or space changed")
            else:
                beliefs.append(message)
        elif isinstance(message, Observation):
            self.observations.setdefault(key, []).append(message)
        elif isinstance(message, Target):
            controller = key.split("/")[-2]
            targets = self.targets.setdefault(controller, [])
            if targets and message.space != targets[0].space:
                self.skip(key, "target space changed")
                return
            targets.append(message)
        elif isinstance(message, WorldTruth):
            if self.truth_key is None:
                self.truth_key = key
            if key != self.truth_key:
                self.skip(key, f"a second world truth (using {self.truth_key})")
                return
            self.truth.append(message)
        elif isinstance(message, ExperimentEvent):
            self.events.append(message)
        elif isinstance(message, Image):
            eye = camera_eye(key)
            if eye is not None and eye not in self.cameras:
                self.cameras[eye] = PinholeCamera.from_matrix(
                    message.width, message.height, message.K
                )

    def run(self) -> Run:
        run = Run(cameras=dict(self.cameras), skipped=dict(self.skipped))
        for part, states in self.states.items():
            run.joints[part] = JointSeries(
                key=self.state_keys[part],
                part=part,
                names=tuple(states[0].names),
                t=np.array([m.t for m in states]),
                position=np.array([m.position for m in states]),
                velocity=np.array([m.velocity for m in states]),
            )
        for name, beliefs in self.beliefs.items():
            if beliefs:
                run.beliefs[name] = _belief_series(self.belief_keys[name], beliefs)
        for key, obs in self.observations.items():
            run.observations[key] = ObservationSeries(
                key=key,
                t=np.array([m.t for m in obs]),
                left=_eye_rows([m.left for m in obs]),
                right=_eye_rows([m.right for m in obs]),
                xyz=_rows([m.xyz for m in obs], 3),
            )
        for name, targets in self.targets.items():
            run.targets[name] = TargetSeries(
                controller=name,
                space=targets[0].space,
                t=np.array([m.t for m in targets]),
                position=np.array([m.position for m in targets]),
            )
        if self.truth:
            run.truth = TruthSeries(
                t=np.array([m.t for m in self.truth]),
                hand_right=np.array([m.hand_right for m in self.truth]),
                hand_left=np.array([m.hand_left for m in self.truth]),
                object=np.array([m.object for m in self.truth]),
            )
        if self.events:
            run.events = EventSeries(
                t=np.array([m.t for m in self.events]),
                experiment=tuple(m.experiment for m in self.events),
                kind=tuple(m.kind for m in self.events),
                trial=tuple(m.trial for m in self.events),
                condition=tuple(m.condition for m in self.events),
                marks=tuple(self.events),
            )
        return run


def _belief_series(key: str, beliefs: list[Belief]) -> BeliefSeries:
    first = beliefs[0]
    visual = 2 if first.space == "2d" else 3

    def optional(name: str, width: int | None = None) -> np.ndarray:
        values = [getattr(b, name) for b in beliefs]
        return _rows(values, width if width is not None else _width(values))

    return BeliefSeries(
        key=key,
        controller=first.controller,
        space=first.space,
        joints=tuple(first.joints),
        t=np.array([b.t for b in beliefs]),
        mu=np.array([b.mu for b in beliefs]),
        mu_dot=np.array([b.mu_dot for b in beliefs]),
        action=np.array([b.action for b in beliefs]),
        encoders=np.array([b.encoders for b in beliefs]),
        free_energy=np.array([b.free_energy for b in beliefs]),
        error_proprio=optional("error_proprio", len(first.joints)),
        error_velocity=optional("error_velocity", len(first.joints)),
        error_dynamics=np.array([b.error_dynamics for b in beliefs]),
        error_visual=optional("error_visual", visual),
        hand_predicted=optional("hand_predicted", visual),
        hand_seen=optional("hand_seen", visual),
        attractor=optional("attractor"),
        sigma_proprio=optional("sigma_proprio", len(first.joints)),
        sigma_visual=optional("sigma_visual", 1),
        faults=[tuple(b.faults or ()) for b in beliefs],
    )


def collect(messages: Iterable[tuple[str, object]]) -> Run:
    """A :class:`Run` from (key, decoded message) pairs in record order."""
    collector = _Collector()
    for key, message in messages:
        collector.add(key, message)
    return collector.run()


def _decoded(paths: Sequence[str | Path]) -> Iterator[tuple[str, object]]:
    """Decoded messages of the files in turn: the analysed types, and each eye's first image
    (for its intrinsics); every other payload is left undecoded."""
    first_image: set[str] = set()
    for path in paths:
        for m in Recording(path).raw():
            wanted = m.schema in _WANTED or (
                m.schema == "Image" and camera_eye(m.key) is not None and m.key not in first_image
            )
            if not wanted:
                continue
            try:
                message = decode_payload(m.schema, m.payload)
            except ProtocolError as exc:
                log.warning("%s at %d: skipped undecodable payload: %s", m.key, m.log_time, exc)
                continue
            if m.schema == "Image":
                first_image.add(m.key)
            yield m.key, message


def load_run(paths: str | Path | Sequence[str | Path]) -> Run:
    """The run recorded in ``paths`` (one file, or a rotated run's files in order)."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    return collect(_decoded(paths))


def images(
    paths: str | Path | Sequence[str | Path], eyes: Iterable[str] = ("left", "right")
) -> Iterator[tuple[str, Image]]:
    """(eye, Image) of the robot's camera keys in record order, decoded one by one."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    wanted = set(eyes)
    for path in paths:
        for m in Recording(path).raw():
            eye = camera_eye(m.key)
            if m.schema != "Image" or eye not in wanted:
                continue
            try:
                yield eye, Image.decode(m.payload)
            except ProtocolError as exc:
                log.warning("%s at %d: skipped undecodable image: %s", m.key, m.log_time, exc)
