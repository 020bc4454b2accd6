"""Zenoh key expressions, mirroring the iCub's YARP port layout.

| YARP port                       | key                          |
|---------------------------------|------------------------------|
| /icubSim/<part>/state:o         | <robot>/<part>/state         |
| /icubSim/<part>/command:i       | <robot>/<part>/command/<src> |
| /icubSim/<part>/rpc:i           | <robot>/<part>/rpc           |
| /icubSim/cam/left, …/right      | <robot>/cam/left, …/right    |
| /icubSim/world                  | <robot>/world/rpc, …/truth,  |
|                                 | …/faults                     |
| /icubSim/skin/right_hand_comp   | <robot>/skin/right_hand      |

A part's commands come on one key per sender, ``<robot>/<part>/command/<source>``, the
``source`` of its JointCommands (a controller's name): the router's access control grants each
sender its own key, so that the robot knows who sent a command by where it came, and no
controller can pose as another (the robot refuses a command whose ``source`` is not its
key's).
"""

from __future__ import annotations

from protocols.codec import ProtocolError
from protocols.messages import (
    Belief,
    ExperimentEvent,
    Image,
    JointCommand,
    JointState,
    Message,
    Observation,
    ParameterChange,
    SensorFault,
    Target,
    Touch,
    WorldTruth,
)

DEFAULT_ROBOT = "icubSim"


VISION_HAND = "vision/hand"  # the right hand's marker: the seed model's s_v
VISION_HAND_LEFT = "vision/hand_left"
VISION_OBJECT = "vision/object"
VISION_RPC = "vision/rpc"


def state(robot: str, part: str) -> str:
    return f"{robot}/{part}/state"


def command(robot: str, part: str, source: str) -> str:
    """Where ``source`` sends ``part``'s commands; ValueError for a source that is not one
    key chunk."""
    problem = chunk_problem(source)
    if problem is not None:
        raise ValueError(f"command source {source!r}: {problem}")
    return f"{robot}/{part}/command/{source}"


def commands(robot: str, part: str = "*") -> str:
    """Every sender's commands to ``part`` (default: to every part), a key expression."""
    return f"{robot}/{part}/command/*"


def command_source(key: str) -> str:
    """The sender a command key is for (its last chunk)."""
    return key.rsplit("/", 1)[-1]


def check_command(key: str, cmd: JointCommand) -> None:
    """Raise ProtocolError unless ``cmd``, received on the command key ``key``, names joints
    of the key's part and its ``source`` is the sender the key is for (the router lets each
    sender put on its own key only)."""
    sender = command_source(key)
    if cmd.source != sender:
        raise ProtocolError(f"source: {cmd.source!r} on the command key of {sender!r}")
    cmd.check_part(key.split("/")[-3])


def chunk_problem(text: str) -> str | None:
    """Why ``text`` cannot be one chunk of a key (None: it can): empty, or with ``/`` or a
    character zenoh reserves for wildcards and selectors."""
    if not text:
        return "empty"
    bad = sorted(set(text) & set("/*$#?"))
    if bad:
        return f"has {' '.join(bad)} (a key chunk may not)"
    return None


def part_rpc(robot: str, part: str) -> str:
    return f"{robot}/{part}/rpc"


def camera(robot: str, eye: str) -> str:
    return f"{robot}/cam/{eye}"


def world_truth(robot: str) -> str:
    return f"{robot}/world/truth"


def world_rpc(robot: str) -> str:
    return f"{robot}/world/rpc"


def world_faults(robot: str) -> str:
    """Each injected sensor fault's onset and end (``SensorFault``), in step with the clock."""
    return f"{robot}/world/faults"


def skin(robot: str, hand: str) -> str:
    """Palm contact of ``hand`` ∈ {right_hand, left_hand}."""
    return f"{robot}/skin/{hand}"


def clock_rpc(robot: str) -> str:
    """The robot's clock: status, pause, resume, step, join, leave (protocols.lockstep)."""
    return f"{robot}/clock/rpc"


def clock_tick(robot: str) -> str:
    return f"{robot}/clock/tick"


def clock_done(robot: str, name: str) -> str:
    return f"{robot}/clock/done/{name}"


def clock_member(robot: str, name: str) -> str:
    """Liveliness token of a lockstep participant (gone: the clock stops waiting for it)."""
    return f"{robot}/clock/member/{name}"


def is_clock_key(key: str) -> bool:
    """The clock's own traffic, which the barrier carries and so does not number."""
    return "/clock/" in f"/{key}"


def belief(controller: str) -> str:
    return f"controllers/{controller}/belief"


def target(controller: str) -> str:
    return f"controllers/{controller}/target"


def params(controller: str) -> str:
    """A controller's parameters: list, get, set (``protocols.services.PARAMS``)."""
    return f"controllers/{controller}/params"


def param_changes(controller: str) -> str:
    """Each runtime change of a controller's parameters, at the tick it took effect."""
    return f"controllers/{controller}/param_changes"


def experiment_events(experiment: str) -> str:
    """Trial and phase marks of a running experiment (``ExperimentEvent``)."""
    return f"experiments/{experiment}/events"


def alive(component: str) -> str:
    """Liveliness token of a running component."""
    return f"aicub/alive/{component}"


ALIVE_ALL = "aicub/alive/**"


def supervisor_rpc(deployment: str) -> str:
    """The control requests of the supervisor of ``deployment`` (``aicub ps|start|…``)."""
    return f"supervisor/{deployment}/rpc"


SUPERVISOR_RPC_ALL = "supervisor/*/rpc"


def message_type_for(key: str) -> type[Message] | None:
    """The message type carried on ``key``, or None for a key outside the layout.

    By the key's shape alone, so that it holds under any robot prefix or remapping:

    | key                               | type            |
    |-----------------------------------|-----------------|
    | ``…/state``                       | JointState      |
    | ``…/command/<source>``            | JointCommand    |
    | ``…/cam/<eye>``                   | Image           |
    | ``…/world/truth``                 | WorldTruth      |
    | ``…/world/faults``                | SensorFault     |
    | ``…/skin/<hand>``                 | Touch           |
    | ``vision/<what>``                 | Observation     |
    | ``controllers/<c>/belief``        | Belief          |
    | ``controllers/<c>/target``        | Target          |
    | ``controllers/<c>/param_changes`` | ParameterChange |
    | ``experiments/<e>/events``        | ExperimentEvent |
    """
    parts = key.split("/")
    last = parts[-1]
    parent = parts[-2] if len(parts) >= 2 else ""
    if len(parts) >= 3 and parts[-3] == "controllers":
        return {"belief": Belief, "target": Target, "param_changes": ParameterChange}.get(last)
    if len(parts) >= 3 and parts[-3] == "experiments":
        return ExperimentEvent if last == "events" else None
    if last == "state":
        return JointState
    if parent == "command":
        return JointCommand
    if parent == "cam":
        return Image
    if parent == "world" and last == "truth":
        return WorldTruth
    if parent == "world" and last == "faults":
        return SensorFault
    if parent == "skin":
        return Touch
    if parent == "vision":
        return Observation
    return None
