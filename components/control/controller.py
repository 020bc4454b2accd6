"""The controller API: what a controller is, for the built-ins and for a user's own.

A controller is a small class; :mod:`components.control.loop` runs it on the bus (``aicub
control MODULE:CLASS``, or ``aicub arm`` and ``aicub head`` for the built-ins). It never
touches the bus or the clock itself, so it runs unchanged on a numpy plant in the tests::

    class Hold:
        parts = ("torso", "right_arm")      # their states must be fresh for a tick
        period = 0.02                       # s of sim time between updates

        def reset(self, t, encoders):       # at start-up and after a robot restart
            self.q = dict(encoders)

        def update(self, inputs):           # once a period: a Command (or an Output)
            joints = ("right_arm/elbow",)
            errors = [self.q[j] - inputs.encoders[j] for j in joints]
            return Command("velocity", joints, 2.0 * np.array(errors))  # rad/s

- **Units** are SI: rad, rad/s, m, s (sim time); pixels for image points.
- **Joint ids** are ``"<part>/<joint>"``, e.g. ``"torso/torso_yaw"``, ``"right_arm/elbow"``
  (parts and joint names in motor-board order: :mod:`protocols.joints`).
- ``parts``: the robot parts whose states the controller reads; a tick is due when every one
  has reported a state a ``period`` after the last tick. ``Inputs.encoders`` holds all their
  joints. It may command joints of these parts only.
- ``reset(t, encoders)``: (re)initialise the internal state at the encoders, before the first
  update and after a robot restart (the states' sim time jumped back).
- ``update(inputs) -> Command | Output``: one control period. A :class:`Command` alone is
  enough: the shell then publishes a Belief of its own (:func:`joint_belief`: the encoders of
  the commanded joints, what was commanded). An :class:`Output` carries the controller's own
  Belief too (the active inference and IK controllers do). If ``update`` raises, the error is
  logged with its traceback and no command goes out for that tick; the robot's joint boards
  stop a joint that has had no velocity command for 100 ms (their watchdog).
- :class:`Inputs`: the tick's sim time, the encoders and joint velocities of ``parts``, and
  the latest hand and object :class:`~protocols.messages.Observation` (per eye pixels, and
  ``xyz``, the stereo point in the root frame, m, when both eyes see it), the latest
  :class:`~protocols.messages.Target` sent to the controller (``controllers/<name>/target``),
  whether the controlled hand's palm touches something, and the recent encoders by time
  (``history``) to read the encoders at an observation's image time. Any of them may be None.
  In lockstep the observations are those the robot's time model says are visible at ``t``.
- Optionally ``parameters()`` and ``set_parameter(name, value)``: runtime parameters that
  ``aicub param`` lists and changes (:mod:`components.control.parameters`).
- The root frame is iKin's: x backward, y to the robot's right, z up (m);
  :func:`kinematics.nominal_model` is the body the controllers believe in (forward
  kinematics, Jacobians, the eyes' cameras).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from components.history import JointHistory
from protocols.joints import PARTS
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
    """A command to some joints (ids ``"<part>/<joint>"``), one value each: rad/s in
    ``"velocity"`` mode, rad in ``"position"`` mode (with ``ref_speed``, rad/s, the speed of
    the move)."""

    mode: Literal["velocity", "position"]
    joints: tuple[str, ...]
    values: np.ndarray
    ref_speed: np.ndarray | None = None


@dataclass(frozen=True)
class Output:
    """A command with the controller's own Belief (see :func:`belief_message`)."""

    command: Command
    belief: Belief  #: ``seq`` is the shell's to set


class Controller(Protocol):
    """What the shell drives (the module docstring says what each member means)."""

    parts: tuple[str, ...]
    period: float

    def reset(self, t: float, encoders: Mapping[str, float]) -> None: ...

    def update(self, inputs: Inputs) -> Output | Command: ...


def controller_problem(controller: object) -> str | None:
    """What keeps ``controller`` from being run as a controller, or None: its ``parts`` (robot
    parts), its ``period`` (s, positive) and its ``reset`` and ``update`` methods."""
    parts = getattr(controller, "parts", None)
    if not isinstance(parts, tuple | list) or not parts:
        return 'its `parts` must be a tuple of robot parts, e.g. ("torso", "right_arm")'
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        return f"unknown part(s) in `parts`: {unknown} (parts: {', '.join(PARTS)})"
    period = getattr(controller, "period", None)
    if isinstance(period, bool) or not isinstance(period, int | float) or not period > 0:
        return f"its `period` must be a positive number of seconds, got {period!r}"
    if not math.isfinite(period):
        return f"its `period` must be finite, got {period!r}"
    for method in ("reset", "update"):
        if not callable(getattr(controller, method, None)):
            return f"it has no `{method}` method"
    return None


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
    space: Literal["3d", "2d", "joint"],
    joints: Sequence[str],
    free_energy: float,
    faults: Sequence[str] | None = None,
    **vectors: np.ndarray | Sequence[float] | None,
) -> Belief:
    """The Belief of a controller's tick at ``t`` (``seq`` 0: the shell numbers it), each of
    ``vectors`` (``mu``, ``mu_dot``, ``action``, ``encoders``, ``error_*``, ``hand_*``,
    ``attractor``, ``sigma_*``: see :class:`~protocols.messages.Belief`) as a list of floats,
    and the channels flagged faulty (``faults``)."""
    return Belief(
        t=t,
        seq=0,
        controller=controller,
        space=space,
        joints=list(joints),
        free_energy=free_energy,
        faults=None if faults is None else list(faults),
        **{name: _as_list(values) for name, values in vectors.items()},
    )


def joint_belief(
    t: float, controller: str, command: Command, encoders: Mapping[str, float]
) -> Belief:
    """The Belief the shell publishes for a controller that returned only ``command``: in
    joint space over the commanded joints, ``mu`` and ``encoders`` their encoders, ``action``
    and ``mu_dot`` the commanded velocities (zeros for a position command), no errors."""
    joints = list(command.joints)
    at = [float(encoders[j]) for j in joints]
    moving = (
        np.asarray(command.values, dtype=float)
        if command.mode == "velocity"
        else np.zeros(len(joints))
    )
    return belief_message(
        t,
        controller,
        "joint",
        joints,
        0.0,
        mu=at,
        mu_dot=moving,
        action=moving,
        encoders=at,
        error_proprio=None,
        error_dynamics=np.zeros(len(joints)),
    )


def _as_list(values: np.ndarray | Sequence[float] | None) -> list[float] | None:
    if isinstance(values, np.ndarray):
        return values.tolist()  # Python floats, as below, at a fraction of the cost
    return None if values is None else [float(x) for x in values]
