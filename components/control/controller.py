"""The controller interface shared by the arm and head processes (in the ros2_control spirit).

A controller is a pure object: the process shell (:mod:`components.control.loop`) hands it the
latest inputs every period of simulation time and publishes what it returns. It never
touches the bus or the clock itself, so it runs unchanged on a numpy plant in the tests.

- ``reset(t, encoders)``: (re)initialise the internal state at the encoders (at start-up and
  after a robot restart, when the state messages' sim time jumps back).
- ``update(inputs) -> Output``: one control period: the joint command and a Belief message.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from components.history import JointHistory
from protocols.messages import Belief, Observation, Target

#: Where an arm controller takes its attractor from: the seen object, the Target on its
#: target key, or (``"auto"``) the object until a Target arrived.
AttractorSource = Literal["auto", "object", "target"]


def follows_target(source: AttractorSource, target: Target | None) -> bool:
    """Whether the attractor is the Target (``"auto"``: once one arrived), not the seen object."""
    return source == "target" or (source == "auto" and target is not None)


@dataclass(frozen=True)
class Inputs:
    """What a controller sees at one tick. Observations are the latest received, any age."""

    t: float  #: sim time of the tick (s), from the state messages
    encoders: Mapping[str, float]  #: joint id → rad, every part the shell listens to
    velocities: Mapping[str, float] = field(default_factory=dict)  #: joint id → rad/s
    hand: Observation | None = None
    object: Observation | None = None
    target: Target | None = None
    touch: bool = False  #: palm contact of the controlled arm
    history: JointHistory | None = None  #: the encoders of recent ticks, for observations' times


@dataclass(frozen=True)
class Command:
    """A command to some joints (ids ``"<part>/<joint>"``), rad/s or rad (+ rad/s speeds)."""

    mode: Literal["velocity", "position"]
    joints: tuple[str, ...]
    values: np.ndarray
    ref_speed: np.ndarray | None = None


@dataclass(frozen=True)
class Output:
    command: Command
    belief: Belief  #: ``seq`` is the shell's to set


class Controller(Protocol):
    """What the shell drives. ``parts`` are the parts whose states must be fresh to step."""

    parts: tuple[str, ...]
    period: float

    def reset(self, t: float, encoders: Mapping[str, float]) -> None: ...

    def update(self, inputs: Inputs) -> Output: ...


def fresh(observation: Observation | None, t: float, max_age: float) -> Observation | None:
    """The observation if its time is within ``max_age`` s of ``t``, else None. An image a
    little newer than the latest state is fresh; one far in the future is from before a
    robot restart."""
    if observation is None or abs(t - observation.t) > max_age:
        return None
    return observation


def belief_message(
    t: float,
    controller: str,
    space: Literal["3d", "2d"],
    joints: Sequence[str],
    free_energy: float,
    **vectors: np.ndarray | Sequence[float] | None,
) -> Belief:
    """The Belief of a controller's tick at ``t`` (``seq`` 0: the shell numbers it), each of
    ``vectors`` (``mu``, ``mu_dot``, ``action``, ``encoders``, ``error_*``, ``hand_*``,
    ``attractor``: see :class:`~protocols.messages.Belief`) as a list of floats."""
    return Belief(
        t=t,
        seq=0,
        controller=controller,
        space=space,
        joints=list(joints),
        free_energy=free_energy,
        **{name: _as_list(values) for name, values in vectors.items()},
    )


def _as_list(values: np.ndarray | Sequence[float] | None) -> list[float] | None:
    if isinstance(values, np.ndarray):
        return values.tolist()  # Python floats, as below, at a fraction of the cost
    return None if values is None else [float(x) for x in values]
