"""Sensor faults over sim time: which are active, and what they do to the readings.

A fault is requested (:class:`~protocols.services.InjectFault`, already checked) between two
physics steps and takes effect at the next one: :meth:`FaultSchedule.advance` at the time
``t`` of that step starts it (its *onset*) and ends those that expired (onset + duration ≤ t)
or were cleared since, returning a :class:`~protocols.messages.SensorFault` per onset and end.
While active:

- ``encoder_stuck``: the joints' readings hold the (noise-free) position at onset, their
  velocities read 0 (a stuck encoder's differentiated speed);
- ``encoder_bias``: readings + ``bias`` (rad); velocities unchanged;
- ``encoder_noise``: readings + N(0, σ²) per reading, drawn from a generator of its own
  seeded by (seed, fault id), so that a lockstep run draws the same numbers every time;
- ``eye_black``: the eye's frames all zeros;
- ``eye_frozen``: the eye's frames the last one it delivered before onset (the first one
  after, if it had delivered none), with new ``t`` and ``seq`` as a frozen camera has;
- ``marker_hidden``: the arms' markers not drawn (the simulation hides the geoms).

Several faults on one reading apply in onset order (a bias over a stuck value offsets it);
on one eye the newest decides. Pure: the simulation feeds it positions and frames. With no
fault active or pending, every call is a flag test (the server calls it every step).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from protocols.codec import ProtocolError
from protocols.messages import ENCODER_FAULTS, EYE_FAULTS, SensorFault
from protocols.services import InjectFault

#: Sim time (s) below which an expiry counts as due: steps are 1 ms of accumulated floats.
TIME_EPS = 1e-9


@dataclass
class ActiveFault:
    """A fault requested, active from ``onset`` (None: not yet), on motor indices ``index``."""

    id: int
    request: InjectFault
    index: np.ndarray
    onset: float | None = None
    ending: str = ""  #: the cause of its end at the next step ("" while it goes on)
    held: np.ndarray | None = None  #: encoder_stuck: the positions at onset
    frame: dict[str, bytes | None] = field(default_factory=dict)  #: eye_frozen: per eye
    rng: np.random.Generator | None = None

    def describe(self) -> dict:
        return {"id": self.id, "onset": self.onset, **self.request.to_dict()}

    def expired(self, t: float) -> bool:
        duration = self.request.duration
        return (
            self.onset is not None
            and duration is not None
            and t >= self.onset + duration - TIME_EPS
        )


class FaultSchedule:
    """The faults of one robot over sim time; ``motor_ids`` orders the position vectors."""

    def __init__(self, motor_ids: Sequence[str], seed: int = 0) -> None:
        self._index = {jid: i for i, jid in enumerate(motor_ids)}
        self._seed = seed
        self._next_id = 1
        self._seq = 0
        self._faults: list[ActiveFault] = []  # in request order, which is onset order
        self._encoder: list[ActiveFault] = []  # the active encoder faults
        self._eye: dict[str, list[ActiveFault]] = {}  # eye → its active eye faults
        self._last_frame: dict[str, bytes] = {}  # eye → its last unfaulted frame
        self._zeros: dict[int, bytes] = {}
        self._changes = False  # onsets or ends due at the next advance
        self._next_expiry = math.inf  # the sim time the first active fault expires at
        #: arm → whether its marker is hidden now (the simulation applies it).
        self.hidden_arms: frozenset[str] = frozenset()

    # --- requests (between two steps) ------------------------------------------------------

    def inject(self, request: InjectFault) -> int:
        """Queue ``request`` for the next step; returns the fault's id."""
        joints = request.joints or ()
        fault = ActiveFault(
            self._next_id, request, np.array([self._index[j] for j in joints], dtype=int)
        )
        if request.kind == "encoder_noise":
            fault.rng = np.random.default_rng([self._seed, fault.id])
        self._next_id += 1
        self._faults.append(fault)
        self._changes = True
        return fault.id

    def clear(self, fault_id: int | None = None, cause: str = "cleared") -> list[int]:
        """End fault ``fault_id`` (None: every one) at the next step; returns the ids ended.
        ProtocolError for an id that is not active or pending."""
        going = [f for f in self._faults if not f.ending and fault_id in (None, f.id)]
        if fault_id is not None and not going:
            active = ", ".join(str(f.id) for f in self._faults if not f.ending) or "none"
            raise ProtocolError(f"id: no fault {fault_id} is active (active: {active})")
        for fault in going:
            fault.ending = cause
        self._changes = self._changes or bool(going)
        return [f.id for f in going]

    def describe(self) -> list[dict]:
        """The faults active or pending, as maps (the world's ``info``)."""
        return [f.describe() for f in self._faults]

    # --- the physics step ------------------------------------------------------------------

    def due(self, t: float) -> bool:
        """Whether :meth:`advance` at ``t`` has anything to start, expire or end."""
        return self._changes or t >= self._next_expiry - TIME_EPS

    def advance(self, t: float, positions: Callable[[], np.ndarray]) -> list[SensorFault]:
        """The step at sim time ``t`` was taken: start the faults requested before it (the
        stuck ones at ``positions()``, the true motor positions now), end the expired and the
        cleared ones; returns the onsets, then the ends."""
        if not self.due(t):
            return []
        events = []
        for fault in self._faults:
            if fault.onset is None:
                self._start(fault, t, positions)
                events.append(self._event(t, fault, "onset"))
        for fault in self._faults:
            if not fault.ending and fault.expired(t):
                fault.ending = "expired"
        for fault in [f for f in self._faults if f.ending]:
            events.append(self._event(t, fault, "end", fault.ending))
            self._faults.remove(fault)
        self._changes = False
        if events:
            self._index_active()
        return events

    def _start(self, fault: ActiveFault, t: float, positions: Callable[[], np.ndarray]) -> None:
        fault.onset = t
        if fault.request.kind == "encoder_stuck":
            fault.held = np.asarray(positions(), dtype=float)[fault.index].copy()
        if fault.request.kind == "eye_frozen":
            fault.frame = {eye: self._last_frame.get(eye) for eye in fault.request.eyes or ()}

    def _index_active(self) -> None:
        self._next_expiry = min(
            (f.onset + f.request.duration for f in self._faults if f.request.duration is not None),
            default=math.inf,
        )
        self._encoder = [f for f in self._faults if f.request.kind in ENCODER_FAULTS]
        self._eye = {}
        for fault in self._faults:
            if fault.request.kind in EYE_FAULTS:
                for eye in fault.request.eyes or ():
                    self._eye.setdefault(eye, []).append(fault)
        self.hidden_arms = frozenset(
            arm
            for f in self._faults
            if f.request.kind == "marker_hidden"
            for arm in (f.request.arms or ("right",))
        )

    def _event(self, t: float, fault: ActiveFault, phase: str, cause: str = "") -> SensorFault:
        self._seq += 1
        r = fault.request
        return SensorFault(
            t=t,
            seq=self._seq,
            id=fault.id,
            kind=r.kind,
            phase=phase,
            joints=r.joints,
            eyes=r.eyes,
            arms=r.arms,
            bias=r.bias,
            sigma=r.sigma,
            duration=r.duration,
            cause=cause,
        )

    # --- the sensors -----------------------------------------------------------------------

    def encoders(self, position: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The published readings (motor order, rad and rad/s) under the active faults."""
        if not self._encoder:
            return position, velocity
        position, velocity = position.copy(), velocity.copy()
        for fault in self._encoder:
            r, i = fault.request, fault.index
            if r.kind == "encoder_stuck":
                assert fault.held is not None
                position[i], velocity[i] = fault.held, 0.0
            elif r.kind == "encoder_bias":
                position[i] += r.bias
            else:
                assert fault.rng is not None
                position[i] += fault.rng.normal(0.0, r.sigma, len(i))
        return position, velocity

    def image(self, eye: str, data: bytes) -> bytes:
        """The frame ``eye`` delivers for the rendered ``data`` (rgb8 bytes)."""
        faults = self._eye.get(eye)
        if not faults:
            self._last_frame[eye] = data  # a reference, no copy
            return data
        newest = faults[-1]
        if newest.request.kind == "eye_black":
            zeros = self._zeros.get(len(data))
            if zeros is None:
                zeros = self._zeros[len(data)] = bytes(len(data))
            return zeros
        held = newest.frame.get(eye)
        if held is None:
            held = newest.frame[eye] = data
        return held
