"""The inverse kinematics baseline arm controller: solve on the nominal model, move open loop.

As the paper used iKin: for each new 3-D target it solves the joint angles on the nominal
model from the current encoders (:mod:`components.ik.solver`), then moves there in position
mode with each joint's reference speed set so that every joint arrives after ``duration``
seconds, |q* − q₀| / duration (at least ``min_speed``); a Target message's own ``duration``
takes precedence (the prism experiment matches each move to active inference's time).
Vision is not used to correct: the model's error shows as the distance between where the
model puts the hand and where the eyes see it. The command is re-sent every period, so the
robot always has a fresh command from its active source. A Target message is solved again
as soon as it changes (by more than ``TARGET_CHANGE``, a float round-off); a seen object that
moves less than ``retarget`` (m) from the one solved for is the same object (the stereo
estimate jitters by a millimetre or so). The target comes from the controller's target key,
else from ``vision/object`` (``attractor``: "auto" prefers a Target once one arrived). Before
the first target the arm holds the pose it was reset at.

The Belief message, as for the active inference controller (so that records, plots and a
controller swap treat both alike): ``mu`` is the joint set-point q* (rad), ``mu_dot`` and
``action`` the planned joint velocity (signed reference speed until a joint is within
0.1° of q*, then 0), ``error_proprio`` s_p − q*, ``error_dynamics`` zeros, ``free_energy``
the solver's residual |g(q*) − x| (m), ``hand_predicted`` the model's marker at the encoders,
``hand_seen`` the stereo hand, ``error_visual`` their difference, ``attractor`` the target.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

import numpy as np

from components.control.controller import (
    AttractorSource,
    Command,
    Inputs,
    Output,
    belief_message,
    follows_target,
    fresh,
)
from components.ik.solver import IkSolution, IkSolver

#: A joint within this of its set-point (rad) has arrived.
ARRIVED = np.radians(0.1)
#: Hand observations older than this (s) are not reported.
MAX_OBSERVATION_AGE = 0.1
#: A Target that moved more than this (m) is a new one.
TARGET_CHANGE = 1e-4


class InverseKinematicsArm:
    """One arm (and torso joints among ``solver.joints``) moved open loop to IK solutions."""

    def __init__(
        self,
        name: str,
        arm: Literal["right", "left"],
        solver: IkSolver,
        duration: float,
        period: float = 0.02,
        attractor: AttractorSource = "auto",
        retarget: float = 0.005,
        min_speed: float = np.radians(0.1),
    ) -> None:
        if not duration > 0:
            raise ValueError(f"duration must be positive, got {duration}")
        self.name = name
        self.solver = solver
        self.joints = solver.joints
        self.duration = duration
        self.period = period
        self.attractor_source = attractor
        self.retarget = retarget
        self.min_speed = min_speed
        self.parts = ("torso", f"{arm}_arm")
        self.goal: np.ndarray | None = None
        self.speed: np.ndarray | None = None
        self.target: np.ndarray | None = None
        self.solution: IkSolution | None = None

    def reset(self, t: float, encoders: Mapping[str, float]) -> None:
        """Hold the pose at the encoders; forget the target."""
        self.goal = self._encoders(encoders)
        self.speed = np.full(len(self.joints), self.min_speed)
        self.target = None
        self.solution = None

    def update(self, inputs: Inputs) -> Output:
        if self.goal is None:
            self.reset(inputs.t, inputs.encoders)
        q = self._encoders(inputs.encoders)
        target, change = self._target(inputs)
        if target is not None and (
            self.target is None or np.linalg.norm(target - self.target) > change
        ):
            given = inputs.target.duration if inputs.target is not None else None
            self._plan(target, inputs.encoders, q, given or self.duration)
        moving = np.abs(self.goal - q) > ARRIVED
        velocity = np.where(moving, np.sign(self.goal - q) * self.speed, 0.0)
        predicted, _ = self.solver.marker(q, inputs.encoders)
        hand = fresh(inputs.hand, inputs.t, MAX_OBSERVATION_AGE)
        seen = None if hand is None or hand.xyz is None else np.array(hand.xyz)
        belief = belief_message(
            inputs.t,
            self.name,
            "3d",
            self.joints,
            0.0 if self.solution is None else self.solution.residual,
            mu=self.goal,
            mu_dot=velocity,
            action=velocity,
            encoders=q,
            error_proprio=q - self.goal,
            error_dynamics=np.zeros(len(self.joints)),
            error_visual=None if seen is None else seen - predicted,
            hand_predicted=predicted,
            hand_seen=seen,
            attractor=self.target,
        )
        command = Command("position", self.joints, self.goal.copy(), self.speed.copy())
        return Output(command, belief)

    def _plan(
        self, target: np.ndarray, encoders: Mapping[str, float], q: np.ndarray, duration: float
    ) -> None:
        self.solution = self.solver.solve(target, encoders)
        self.target = target
        self.goal = self.solution.q
        self.speed = np.maximum(np.abs(self.goal - q) / duration, self.min_speed)

    def _encoders(self, encoders: Mapping[str, float]) -> np.ndarray:
        return np.array([encoders.get(j, 0.0) for j in self.joints])

    def _target(self, inputs: Inputs) -> tuple[np.ndarray | None, float]:
        """The point to reach (None: none yet), and how far (m) it must be from the one solved
        for to be solved again."""
        if follows_target(self.attractor_source, inputs.target):
            point = None if inputs.target is None else np.array(inputs.target.position)
            return point, TARGET_CHANGE
        if inputs.object is None or inputs.object.xyz is None:
            return None, self.retarget
        return np.array(inputs.object.xyz), self.retarget
