"""A robot that is nothing but its kinematics, for testing and benchmarking controllers offline.

Velocity commands integrate exactly, q ← q + a·dt (the model's own assumption), position
commands move each joint towards its value at its ``ref_speed``; joint and velocity limits
are enforced as on the robot. Vision sees the true body exactly: the stereo point is the
true position, the pixels its projection in each eye. The true body may differ from the
controllers' nominal model (a moved marker, other link lengths) to show model bias.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from components.control.controller import Command, Controller, Inputs, Output
from components.history import JointHistory
from kinematics import ICubModel, PinholeCamera
from kinematics.camera import ICUB_SIM_CAMERA
from protocols.messages import EyeDetection, Observation, Target


@dataclass
class KinematicPlant:
    body: ICubModel
    q: dict[str, float]
    limits: Mapping[str, tuple[float, float]]
    camera: PinholeCamera = ICUB_SIM_CAMERA
    velocity_limit: float = np.radians(10.0)  #: rad/s, the robot's command clamp
    #: False: the eyes see everywhere (a point is never out of view), to isolate the arm.
    field_of_view: bool = True
    t: float = 0.0
    seq: int = field(default=0)
    #: joint id → velocity (rad/s) over the last period
    velocity: dict[str, float] = field(default_factory=dict)

    def apply(self, commands: Sequence[Command], dt: float) -> None:
        """Hold ``commands`` (to different joints) for ``dt`` seconds."""
        for command in commands:
            for k, joint in enumerate(command.joints):
                value = float(command.values[k])
                if command.mode == "velocity":
                    step = float(np.clip(value, -self.velocity_limit, self.velocity_limit)) * dt
                else:
                    reach = float(command.ref_speed[k]) * dt
                    step = float(np.clip(value - self.q.get(joint, 0.0), -reach, reach))
                lo, hi = self.limits[joint]
                before = self.q.get(joint, 0.0)
                self.q[joint] = float(np.clip(before + step, lo, hi))
                self.velocity[joint] = (self.q[joint] - before) / dt
        self.t += dt

    def hand(self, arm: str) -> np.ndarray:
        """The true hand marker (root frame, m)."""
        return self.body.marker_position(arm, self.q)

    def observe(self, point: Sequence[float], t: float | None = None) -> Observation:
        """A root-frame point as stereo vision would report it at the current pose."""
        detections = {}
        for eye in ("left", "right"):
            p_cam = self.body.to_camera(eye, self.q, point)
            pixel = self.body.pixel(eye, self.camera, self.q, point) if p_cam[2] > 0 else None
            seen = pixel is not None and (not self.field_of_view or self.camera.contains(pixel))
            detections[eye] = (
                EyeDetection(True, float(pixel[0]), float(pixel[1]), 5.0)
                if seen
                else EyeDetection(False)
            )
        both = detections["left"].visible and detections["right"].visible
        self.seq += 1
        return Observation(
            t=self.t if t is None else t,
            seq=self.seq,
            left=detections["left"],
            right=detections["right"],
            xyz=[float(x) for x in point] if both else None,
        )


@dataclass
class Trace:
    """What happened in a closed-loop run, one entry per control period."""

    t: list[float] = field(default_factory=list)
    outputs: list[Output] = field(default_factory=list)
    hand: list[np.ndarray] = field(default_factory=list)  #: true hand marker (m)


def run_closed_loop(
    controller: Controller,
    plant: KinematicPlant,
    duration: float,
    arm: str = "right",
    object_point: Sequence[float] | None = None,
    target: Target | None = None,
    vision: bool = True,
    vision_delay: float = 0.0,
    touch: Callable[[KinematicPlant], bool] = lambda plant: False,
    other: Command | None = None,
    encoder_noise: Mapping[str, float] | None = None,
    seed: int = 0,
) -> Trace:
    """Run ``controller`` on ``plant`` for ``duration`` s of plant time, one step per period.

    Vision reports the hand (and the object at ``object_point``) as seen ``vision_delay`` s
    ago, rounded to whole periods, as a camera pipeline would. ``other`` is a command of some
    other controller held throughout (e.g. the torso turning under the head).
    ``encoder_noise``: joint id → σ (rad) of Gaussian noise on the encoders the controller
    reads (drawn with ``seed``); vision sees the true body.
    """
    rng = np.random.default_rng(seed)
    noise = dict(encoder_noise or {})
    period = controller.period
    history = JointHistory(restart_gap=0.0)
    seen: list[tuple[Observation, Observation | None]] = []
    lag = round(vision_delay / period)
    controller.reset(plant.t, dict(plant.q))
    trace = Trace()
    for _ in range(round(duration / period)):
        encoders = {
            j: v + rng.normal(0.0, noise[j]) if j in noise else v for j, v in plant.q.items()
        }
        history.record(plant.t, encoders)
        if vision:
            obj = None if object_point is None else plant.observe(object_point)
            seen.append((plant.observe(plant.hand(arm)), obj))
        hand, obj = seen[max(0, len(seen) - 1 - lag)] if seen else (None, None)
        inputs = Inputs(
            t=plant.t,
            encoders=encoders,
            velocities=dict(plant.velocity),
            hand=hand,
            object=obj,
            target=target,
            touch=touch(plant),
            history=history,
        )
        output = controller.update(inputs)
        trace.t.append(plant.t)
        trace.outputs.append(output)
        plant.apply([output.command] if other is None else [output.command, other], period)
        trace.hand.append(plant.hand(arm))
    return trace
