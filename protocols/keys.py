"""Zenoh key expressions, mirroring the iCub's YARP port layout.

| YARP port                       | key                          |
|---------------------------------|------------------------------|
| /icubSim/<part>/state:o         | <robot>/<part>/state         |
| /icubSim/<part>/command:i       | <robot>/<part>/command       |
| /icubSim/<part>/rpc:i           | <robot>/<part>/rpc           |
| /icubSim/cam/left, …/right      | <robot>/cam/left, …/right    |
| /icubSim/world                  | <robot>/world/rpc, …/truth   |
| /icubSim/skin/right_hand_comp   | <robot>/skin/right_hand      |
"""

from __future__ import annotations

DEFAULT_ROBOT = "icubSim"


def key_expression_problem(text: str) -> str | None:
    """Why ``text`` is not a zenoh key expression (None: it is one).

    For command-line and configuration checks, before a session is opened on it: zenoh's own
    parser decides (its message without the source location it appends).
    """
    import zenoh  # here, so that building key strings does not load zenoh

    from protocols.bus import zenoh_reason  # bus imports this module

    try:
        zenoh.KeyExpr(text)
    except zenoh.ZError as exc:
        return f"{text!r} is not a zenoh key expression ({zenoh_reason(exc)})"
    return None


VISION_HAND = "vision/hand"  # the right hand's marker: the seed model's s_v
VISION_HAND_LEFT = "vision/hand_left"
VISION_OBJECT = "vision/object"


def state(robot: str, part: str) -> str:
    return f"{robot}/{part}/state"


def command(robot: str, part: str) -> str:
    return f"{robot}/{part}/command"


def part_rpc(robot: str, part: str) -> str:
    return f"{robot}/{part}/rpc"


def camera(robot: str, eye: str) -> str:
    return f"{robot}/cam/{eye}"


def world_truth(robot: str) -> str:
    return f"{robot}/world/truth"


def world_rpc(robot: str) -> str:
    return f"{robot}/world/rpc"


def skin(robot: str, hand: str) -> str:
    """Palm contact of ``hand`` ∈ {right_hand, left_hand}."""
    return f"{robot}/skin/{hand}"


def belief(controller: str) -> str:
    return f"controllers/{controller}/belief"


def target(controller: str) -> str:
    return f"controllers/{controller}/target"


def experiment_events(experiment: str) -> str:
    """Trial and phase marks of a running experiment (``ExperimentEvent``)."""
    return f"experiments/{experiment}/events"


def alive(component: str) -> str:
    """Liveliness token of a running component."""
    return f"aicub/alive/{component}"


ALIVE_ALL = "aicub/alive/**"
