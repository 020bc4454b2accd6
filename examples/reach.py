"""Resolved-rate reaching in 3-D: move the right hand's marker to a Target, or to the object.

    aicub control examples.reach:ResolvedRateReach --name reach

Each tick: where the hand is, from the nominal model at the encoders corrected by what the
eyes see (the model is 1–2 cm off the robot, as a real robot's is); the hand velocity that
closes a fraction of the gap, v = GAIN · (goal − hand), at most MAX_SPEED; the joint
velocities that make it on the model's Jacobian, q̇ = Jᵀ (J Jᵀ + λ² I)⁻¹ v (damped least
squares, well-behaved near singular poses). The goal is the last Target sent to
``controllers/<name>/target``, else the object as the eyes see it. It stops when the palm
touches something. Its gain is a runtime parameter: ``aicub param set reach gain 4``.
"""

from __future__ import annotations

import numpy as np

from components.control.controller import Command, Inputs, fresh
from kinematics import nominal_model
from protocols.services import Parameter

JOINTS = ("torso/torso_yaw", "right_arm/shoulder_roll", "right_arm/shoulder_yaw", "right_arm/elbow")
#: The joints' soft limits (deg): the arm does not push past them.
LIMITS = np.radians([[-50.0, 45.0], [10.0, 150.0], [-30.0, 70.0], [15.0, 100.0]])
GAIN = 2.0  # 1/s: the gap closes with a 0.5 s time constant (the default)
MAX_SPEED = 0.1  # m/s of the hand
MAX_JOINT_SPEED = np.radians(20.0)  # rad/s
DAMPING = 0.02  # λ (m): how much accuracy is given up near a singularity
SEEN_WEIGHT = 0.2  # how fast the model's offset follows the seen hand, per seen image


class ResolvedRateReach:
    parts = ("torso", "right_arm")
    period = 0.02

    def __init__(self) -> None:
        self.body = nominal_model()
        self.offset = np.zeros(3)  # seen hand − model's hand (m)
        self.gain = GAIN

    def reset(self, t: float, encoders: dict[str, float]) -> None:
        self.offset = np.zeros(3)

    def update(self, inputs: Inputs) -> Command:
        model_hand, jacobian = self.body.marker_jacobian("right", inputs.encoders, JOINTS)
        seen = fresh(inputs.hand, inputs.t, max_age=0.1)
        then = inputs.history.nearest(seen.t) if seen and inputs.history else None
        if seen is not None and seen.xyz is not None and then is not None:
            modelled = self.body.marker_position("right", then)  # at the image's time
            self.offset += SEEN_WEIGHT * (np.array(seen.xyz) - modelled - self.offset)
        goal = self.goal(inputs)
        if goal is None or inputs.touch:
            return Command("velocity", JOINTS, np.zeros(len(JOINTS)))
        v = self.gain * (goal - (model_hand + self.offset))
        speed = np.linalg.norm(v)
        if speed > MAX_SPEED:
            v *= MAX_SPEED / speed
        damped = jacobian @ jacobian.T + DAMPING**2 * np.eye(3)
        q_dot = jacobian.T @ np.linalg.solve(damped, v)
        q_dot = np.clip(q_dot, -MAX_JOINT_SPEED, MAX_JOINT_SPEED)
        q = np.array([inputs.encoders[j] for j in JOINTS])
        q_dot[(q <= LIMITS[:, 0]) & (q_dot < 0) | (q >= LIMITS[:, 1]) & (q_dot > 0)] = 0.0
        return Command("velocity", JOINTS, q_dot)

    def goal(self, inputs: Inputs) -> np.ndarray | None:
        """The Target's point, else the object's stereo point (root frame, m), else None."""
        if inputs.target is not None:
            return np.array(inputs.target.position)
        seen = fresh(inputs.object, inputs.t, max_age=0.5)
        return None if seen is None or seen.xyz is None else np.array(seen.xyz)

    def parameters(self) -> list[Parameter]:
        """What ``aicub param`` may change while it runs."""
        return [
            Parameter("gain", self.gain, "1/s", "hand speed per m to the goal", 0.0, 10.0, True)
        ]

    def set_parameter(self, name: str, value: float) -> None:
        self.gain = value  # the only one, already checked against its range
