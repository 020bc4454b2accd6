"""The rpc services of the stack: each one's operations and the arguments each takes.

| key                          | served by        | operations                                     |
|------------------------------|------------------|------------------------------------------------|
| ``<robot>/<part>/rpc``       | the robot server | ``info``, ``set_active_source``, ``home``      |
| ``<robot>/world/rpc``        | the robot server | ``set_object``, ``set_marker_offset``,         |
|                              |                  | ``reset``, ``get_truth``, ``info``,            |
|                              |                  | ``inject_fault``, ``clear_fault``              |
| ``vision/rpc``               | vision           | ``info``                                       |
| ``supervisor/<name>/rpc``    | the supervisor   | ``status``, ``start``, ``stop``, ``restart``,  |
|                              |                  | ``swap``, ``down``                             |
| ``<robot>/clock/rpc``        | the robot server | ``status``, ``pause``, ``resume``, ``step``,   |
|                              | (or a re-run)    | ``join``, ``leave`` (:mod:`protocols.lockstep`)|
| ``recorder/<name>/status``   | the recorder     | ``status``                                     |
| ``replay/<name>/control``    | replay           | ``pause``, ``resume``, ``toggle``, ``step``,   |
|                              |                  | ``seek``, ``rate``, ``status``                 |
| ``controllers/<name>/params``| a controller     | ``list``, ``get``, ``set``                     |

Units as on the rest of the wire: m, rad, s. A request's arguments are checked as strictly as
a message (:meth:`protocols.rpc.Operations.parse`); extra fields are ignored.
:func:`service_for` finds a key's service by the key's shape, as
:func:`protocols.keys.message_type_for` finds its message type.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from protocols.codec import ProtocolError, Record
from protocols.joints import ALL_JOINT_IDS, PARTS, split_joint_id
from protocols.messages import ARMS, ENCODER_FAULTS, EYE_FAULTS, EYES, FaultKind
from protocols.rpc import Operations


def _not_empty(value: str, name: str) -> None:
    if not value:
        raise ProtocolError(f"{name}: must not be empty")


# --- the robot server's parts: <robot>/<part>/rpc ---------------------------------------------


@dataclass(frozen=True)
class PartInfo(Record):
    """The board's state: active source, obeyed and ignored command counts, the last ``log``
    entries of its command log (None: the board's default number)."""

    log: int | None = None


@dataclass(frozen=True)
class SetActiveSource(Record):
    """Obey commands from ``source`` alone (None or "": from anyone). With ``handover`` the old
    source stays obeyed until ``source``'s first command, which switches the part."""

    source: str | None
    handover: bool = False


@dataclass(frozen=True)
class Home(Record):
    """Drive the part back to its start pose."""


PART_RPC = Operations(
    "part rpc", {"info": PartInfo, "set_active_source": SetActiveSource, "home": Home}
)


# --- the robot server's world: <robot>/world/rpc ----------------------------------------------


@dataclass(frozen=True)
class SetObject(Record):
    """Put the object at ``position``, or move it through ``waypoints`` at ``times``."""

    position: list[float] | None = field(default=None, metadata={"unit": "m", "length": 3})
    waypoints: list[list[float]] | None = field(default=None, metadata={"unit": "m"})
    times: list[float] | None = field(default=None, metadata={"unit": "s"})

    def _check(self) -> None:
        if self.position is not None:
            return
        if self.waypoints is None:
            raise ProtocolError("expected 'position' or 'waypoints' with 'times'")
        for i, point in enumerate(self.waypoints):
            if len(point) != 3:
                raise ProtocolError(f"waypoints[{i}]: expected 3 items, got {len(point)}")
        if self.times is None:
            raise ProtocolError("times: missing field (one per waypoint)")
        if len(self.times) != len(self.waypoints):
            raise ProtocolError(
                f"times: expected {len(self.waypoints)} items, got {len(self.times)}"
            )


@dataclass(frozen=True)
class SetMarkerOffset(Record):
    """Move ``arm``'s hand marker to ``offset`` from the palm (the world checks both)."""

    arm: str
    offset: list[float] = field(metadata={"unit": "m", "length": 3})


@dataclass(frozen=True)
class Reset(Record):
    """Reset the simulation to the start pose, with ``pose`` (joint id → rad) over it."""

    pose: dict[str, float] | None = field(default=None, metadata={"unit": "rad"})

    def _check(self) -> None:
        for jid in self.pose or {}:
            try:
                split_joint_id(jid)
            except ValueError:
                raise ProtocolError(f"pose: unknown joint {jid!r}") from None


@dataclass(frozen=True)
class GetTruth(Record):
    """The current WorldTruth, as a map."""


@dataclass(frozen=True)
class WorldInfo(Record):
    """The simulation's settings and counters."""


@dataclass(frozen=True)
class InjectFault(Record):
    """A sensor fault from the next physics step on, for ``duration`` s of sim time (None:
    until cleared): ``encoder_*`` on ``joints`` (joint ids), ``eye_*`` on ``eyes``,
    ``marker_hidden`` on ``arms``' markers (default the right one). ``encoder_bias`` adds
    ``bias`` (rad), ``encoder_noise`` Gaussian noise of σ ``sigma`` (rad > 0)."""

    kind: FaultKind
    joints: list[str] | None = None
    eyes: list[str] | None = None
    arms: list[str] | None = None
    bias: float | None = field(default=None, metadata={"unit": "rad"})
    sigma: float | None = field(default=None, metadata={"unit": "rad"})
    duration: float | None = field(default=None, metadata={"unit": "s"})

    def _check(self) -> None:
        where = {
            "joints": self.kind in ENCODER_FAULTS,
            "eyes": self.kind in EYE_FAULTS,
            "arms": self.kind == "marker_hidden",
            "bias": self.kind == "encoder_bias",
            "sigma": self.kind == "encoder_noise",
        }
        for name, belongs in where.items():
            given = getattr(self, name) is not None
            if given and not belongs:
                raise ProtocolError(f"{name}: {self.kind} takes no {name}")
            if belongs and not given and name != "arms":
                raise ProtocolError(f"{name}: missing ({self.kind} needs it)")
        _known_names(
            self.joints, ALL_JOINT_IDS, "joints", "joint", "a joint id such as 'right_arm/elbow'"
        )
        _known_names(self.eyes, EYES, "eyes", "eye", ", ".join(EYES))
        _known_names(self.arms, ARMS, "arms", "arm", ", ".join(ARMS))
        if self.sigma is not None and self.sigma <= 0:
            raise ProtocolError(f"sigma: {self.sigma} must be > 0 (rad)")
        if self.duration is not None and self.duration <= 0:
            raise ProtocolError(f"duration: {self.duration} must be > 0 (s; none: until cleared)")


def _known_names(
    names: list[str] | None, known: tuple[str, ...], field_name: str, what: str, hint: str
) -> None:
    """ProtocolError unless ``names`` (if given) are some of ``known``, each once."""
    if names is not None and not names:
        raise ProtocolError(f"{field_name}: empty (name at least one {what})")
    for name in names or ():
        if name not in known:
            raise ProtocolError(f"{field_name}: unknown {what} {name!r} ({hint})")
    if names is not None and len(set(names)) != len(names):
        raise ProtocolError(f"{field_name}: a {what} named twice")


@dataclass(frozen=True)
class ClearFault(Record):
    """End the fault ``id`` (None: every fault) at the next physics step."""

    id: int | None = None


WORLD_RPC = Operations(
    "world rpc",
    {
        "set_object": SetObject,
        "set_marker_offset": SetMarkerOffset,
        "reset": Reset,
        "get_truth": GetTruth,
        "info": WorldInfo,
        "inject_fault": InjectFault,
        "clear_fault": ClearFault,
    },
)


# --- the robot's clock: <robot>/clock/rpc --------------------------------------------------------


@dataclass(frozen=True)
class ClockStatus(Record):
    """The clock's mode, sim time, pace, time model and, in lockstep, its participants."""


@dataclass(frozen=True)
class ClockPause(Record):
    """Stop stepping physics (between two steps)."""


@dataclass(frozen=True)
class ClockResume(Record):
    """Step physics again, paced as before."""


@dataclass(frozen=True)
class ClockStep(Record):
    """Run ``steps`` physics steps (or ``seconds`` of sim time), then pause; with ``wait``
    the reply comes once they are taken and every participant has finished the instant."""

    steps: int | None = None
    seconds: float | None = field(default=None, metadata={"unit": "s"})
    wait: bool = False

    def _check(self) -> None:
        if (self.steps is None) == (self.seconds is None):
            raise ProtocolError("expected one of 'steps' (physics steps) or 'seconds'")
        if self.steps is not None and self.steps < 1:
            raise ProtocolError(f"steps: {self.steps} is not a whole number ≥ 1")
        if self.seconds is not None and self.seconds <= 0:
            raise ProtocolError(f"seconds: {self.seconds} must be positive")


@dataclass(frozen=True)
class ClockJoin(Record):
    """Take part in the lockstep clock as ``name`` from zenoh session ``session``, at most
    ``lookahead`` s of sim time behind the robot, at the instants it declares its own."""

    name: str
    session: str
    lookahead: float = field(metadata={"unit": "s"})
    #: Its instants: multiples of ``period`` (0: any) at which the robot published on one of
    #: ``keys`` (None: on anything).
    period: float = field(default=0.0, metadata={"unit": "s"})
    keys: list[str] | None = None
    #: Wall seconds it may hold the world back before it counts as hung and is let go (None:
    #: the robot's ``--participant-timeout``). A member that holds the world while it works
    #: (the experiment driver starting components) declares more.
    hang_timeout: float | None = field(default=None, metadata={"unit": "s"})
    #: The members whose outputs it uses at its ticks: a tick of its waits until they
    #: finished every instant whose outputs it may use then (None: nobody's).
    reads: list[str] | None = None
    #: Its own outputs stamped τ are used by the members that read it at ticks after τ +
    #: this (vision: the observation latency).
    output_latency: float = field(default=0.0, metadata={"unit": "s"})

    def _check(self) -> None:
        _not_empty(self.session, "session")
        if self.lookahead < 0:
            raise ProtocolError(f"lookahead: {self.lookahead} must be ≥ 0 (s)")
        if self.output_latency < 0:
            raise ProtocolError(f"output_latency: {self.output_latency} must be ≥ 0 (s)")
        if self.period < 0:
            raise ProtocolError(f"period: {self.period} must be ≥ 0 (s)")
        if self.hang_timeout is not None and not self.hang_timeout > 0:
            raise ProtocolError(f"hang_timeout: {self.hang_timeout} must be > 0 (s)")


@dataclass(frozen=True)
class ClockLeave(Record):
    """Stop taking part (the clock no longer waits for ``name`` of ``session``)."""

    name: str
    session: str


CLOCK_RPC = Operations(
    "clock rpc",
    {
        "status": ClockStatus,
        "pause": ClockPause,
        "resume": ClockResume,
        "step": ClockStep,
        "join": ClockJoin,
        "leave": ClockLeave,
    },
)


# --- vision/rpc ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class VisionInfo(Record):
    """Vision's counters and latencies."""


VISION = Operations("vision/rpc", {"info": VisionInfo})


# --- recorder/<name>/status ----------------------------------------------------------------------


@dataclass(frozen=True)
class RecorderStatus(Record):
    """The recorder's files, messages received, written (per key) and dropped, its queue,
    and the bad status requests it refused."""


RECORDER_STATUS = Operations("recorder/<name>/status", {"status": RecorderStatus})


# --- replay/<name>/control -----------------------------------------------------------------------
# Every reply is the player's status. The ranges (a positive rate, a count ≥ 1, an offset
# ≥ 0) are the player's own checks, for its keyboard and Python callers as for the wire.


@dataclass(frozen=True)
class ReplayPause(Record):
    """Stop publishing."""


@dataclass(frozen=True)
class ReplayResume(Record):
    """Publish again from where the replay paused."""


@dataclass(frozen=True)
class ReplayToggle(Record):
    """Pause if playing, resume if paused (the space bar)."""


@dataclass(frozen=True)
class ReplayStep(Record):
    """Pause, then publish the next ``count`` messages at once."""

    count: int = 1


@dataclass(frozen=True)
class ReplaySeek(Record):
    """Continue from ``offset`` after the file's first message."""

    offset: float = field(metadata={"unit": "s"})


@dataclass(frozen=True)
class ReplayRate(Record):
    """Play at ``value`` times the recorded speed."""

    value: float


@dataclass(frozen=True)
class ReplayStatus(Record):
    """Paused or not, the rate, the offset reached, messages published and failed, loops,
    done."""


REPLAY_CONTROL = Operations(
    "replay/<name>/control",
    {
        "pause": ReplayPause,
        "resume": ReplayResume,
        "toggle": ReplayToggle,
        "step": ReplayStep,
        "seek": ReplaySeek,
        "rate": ReplayRate,
        "status": ReplayStatus,
    },
)


# --- supervisor/<deployment>/rpc -----------------------------------------------------------------


@dataclass(frozen=True)
class Status(Record):
    """Every process of the deployment and which component commands which part."""


@dataclass(frozen=True)
class ComponentRequest(Record):
    """A request about the component ``name``."""

    name: str

    def _check(self) -> None:
        _not_empty(self.name, "name")


@dataclass(frozen=True)
class Start(ComponentRequest):
    """Start a stopped component and wait until it is live."""


@dataclass(frozen=True)
class Stop(ComponentRequest):
    """Stop a component (SIGINT → SIGTERM → SIGKILL), for good."""


@dataclass(frozen=True)
class Restart(ComponentRequest):
    """Stop a component and start it again."""


@dataclass(frozen=True)
class Swap(Record):
    """Hand ``part`` to the controller ``controller`` (a controller kind or a component name)."""

    part: str
    controller: str

    def _check(self) -> None:
        if self.part not in PARTS:
            raise ProtocolError(f"part: unknown part {self.part!r} (parts: {', '.join(PARTS)})")
        _not_empty(self.controller, "controller")


@dataclass(frozen=True)
class Down(Record):
    """Stop the whole deployment."""


#: A supervised process's state, as ``aicub ps`` shows it.
UnitState = Literal["stopped", "starting", "running", "backoff", "failed", "exited"]


@dataclass(frozen=True)
class UnitStatus(Record):
    """One supervised process: the router (``alive`` None, no ``controls``) or a component."""

    name: str
    state: UnitState
    pid: int | None
    alive: bool | None
    restarts: int
    uptime_s: float | None = field(metadata={"unit": "s"})
    last_exit: str | None
    failure: str | None
    controls: list[str]
    controller: str | None


@dataclass(frozen=True)
class StatusReply(Record):
    deployment: str
    run_dir: str
    pid: int
    busy: str | None
    #: part → the component that is its active source
    in_charge: dict[str, str]
    units: list[UnitStatus]


@dataclass(frozen=True)
class ComponentReply(Record):
    """The component after ``start``, ``stop`` or ``restart``; after ``stop``, the parts it
    commanded, which no controller commands now."""

    deployment: str
    component: UnitStatus
    parts_without_controller: list[str] | None = None


@dataclass(frozen=True)
class SwapReply(Record):
    """Who handed which parts to whom, and how long each step took."""

    deployment: str
    previous: str | None = field(metadata={"wire": "from"})
    to: str
    parts: list[str]
    start_s: float = field(metadata={"unit": "s"})
    estimate_s: float = field(metadata={"unit": "s"})
    handover_s: float = field(metadata={"unit": "s"})
    stop_old_s: float = field(metadata={"unit": "s"})


@dataclass(frozen=True)
class DownReply(Record):
    deployment: str
    #: the processes being stopped
    pids: list[int]


SUPERVISOR = Operations(
    "supervisor",
    {
        "status": Status,
        "start": Start,
        "stop": Stop,
        "restart": Restart,
        "swap": Swap,
        "down": Down,
    },
    replies={
        "status": StatusReply,
        "start": ComponentReply,
        "stop": ComponentReply,
        "restart": ComponentReply,
        "swap": SwapReply,
        "down": DownReply,
    },
)


# --- controllers/<name>/params -------------------------------------------------------------------
# A controller's parameters that may change while it runs (components/control/parameters.py).


@dataclass(frozen=True)
class Parameter(Record):
    """One runtime parameter: its current ``value``, a number within [``minimum``,
    ``maximum``] (a bound None: none; ``minimum`` itself excluded when ``above``)."""

    name: str
    value: float
    unit: str
    description: str
    minimum: float | None = None
    maximum: float | None = None
    above: bool = False

    def range_text(self) -> str:
        """The range as a person reads it, e.g. "> 0", "in [0, 100]", "any number"."""
        low = None if self.minimum is None else f"{'>' if self.above else '≥'} {self.minimum:g}"
        high = None if self.maximum is None else f"≤ {self.maximum:g}"
        return " and ".join(x for x in (low, high) if x) or "any number"


@dataclass(frozen=True)
class ParamList(Record):
    """Every parameter of the controller, with its value."""


@dataclass(frozen=True)
class ParamGet(Record):
    """One parameter, with its value and the changes still to apply."""

    name: str


@dataclass(frozen=True)
class ParamSet(Record):
    """Set ``name`` to ``value`` at the controller's next tick, or (``at``) at its first tick at
    or after that sim time."""

    name: str
    value: float
    at: float | None = field(default=None, metadata={"unit": "s"})


@dataclass(frozen=True)
class ParamListReply(Record):
    controller: str
    parameters: list[Parameter]


@dataclass(frozen=True)
class ParamGetReply(Record):
    controller: str
    parameter: Parameter
    #: values accepted and not applied yet, in the order they will be
    pending: list[float]


@dataclass(frozen=True)
class ParamSetReply(Record):
    """The change accepted: it takes effect at the first tick after ``after`` (the last tick
    the controller handled; None before its first), or at or after ``at``."""

    controller: str
    name: str
    value: float
    previous: float
    after: float | None = field(metadata={"unit": "s"})
    at: float | None = field(default=None, metadata={"unit": "s"})


PARAMS = Operations(
    "controllers/<name>/params",
    {"list": ParamList, "get": ParamGet, "set": ParamSet},
    replies={"list": ParamListReply, "get": ParamGetReply, "set": ParamSetReply},
)


def service_for(key: str) -> Operations | None:
    """The service answering on ``key`` (by the key's shape, under any robot prefix), or None
    for a key outside the layout."""
    parts = key.split("/")
    if len(parts) != 3:
        return VISION if key == "vision/rpc" else None
    first, middle, last = parts
    by_shape = {
        ("supervisor", "rpc"): SUPERVISOR,
        ("recorder", "status"): RECORDER_STATUS,
        ("replay", "control"): REPLAY_CONTROL,
        ("controllers", "params"): PARAMS,
    }
    if (first, last) in by_shape:
        return by_shape[first, last]
    if last != "rpc":
        return None
    if middle == "world":
        return WORLD_RPC
    if middle == "clock":
        return CLOCK_RPC
    return PART_RPC if middle in PARTS else None
