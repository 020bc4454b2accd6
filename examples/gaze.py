"""Gaze: keep the object at the centre of the left eye's image by moving the neck and eyes.

    aicub control examples.gaze:CentreObject --name gaze

Image-based visual servoing: the pixel error e = pixel − centre of the object in the left
image, and the joint velocities that remove it at RATE on the nominal model's image
Jacobian J (px/rad, at the object's stereo point, or at DEPTH along its ray when one eye
alone sees it): q̇ = −RATE · J⁺ e. While the object is not seen the head stays still.
"""

from __future__ import annotations

import numpy as np

from components.control.controller import Command, Inputs, fresh
from kinematics import nominal_model
from kinematics.camera import ICUB_SIM_CAMERA

JOINTS = ("head/neck_pitch", "head/neck_yaw", "head/eyes_tilt")
RATE = 3.0  # 1/s: the error shrinks with a third of a second time constant
MAX_JOINT_SPEED = np.radians(30.0)  # rad/s
DEPTH = 0.5  # m: the object's assumed distance when only the left eye sees it


class CentreObject:
    parts = ("torso", "head")  # the torso carries the head: its joints move the eyes too
    period = 0.02

    def __init__(self) -> None:
        self.body = nominal_model()
        self.camera = ICUB_SIM_CAMERA

    def reset(self, t: float, encoders: dict[str, float]) -> None:
        pass  # no state: each tick starts from what the eyes see

    def update(self, inputs: Inputs) -> Command:
        seen = fresh(inputs.object, inputs.t, max_age=0.2)
        if seen is None or not seen.left.visible:
            return Command("velocity", JOINTS, np.zeros(len(JOINTS)))
        pixel = np.array([seen.left.u, seen.left.v])
        point = np.array(seen.xyz) if seen.xyz is not None else self.along_ray(pixel, inputs)
        _, jacobian = self.body.pixel_jacobian("left", self.camera, inputs.encoders, point, JOINTS)
        q_dot = -RATE * np.linalg.pinv(jacobian) @ (pixel - self.camera.centre)
        return Command("velocity", JOINTS, np.clip(q_dot, -MAX_JOINT_SPEED, MAX_JOINT_SPEED))

    def along_ray(self, pixel: np.ndarray, inputs: Inputs) -> np.ndarray:
        """The root-frame point DEPTH m along the left camera's ray through ``pixel``."""
        c = self.camera
        ray = np.array([(pixel[0] - c.cx) / c.fx, (pixel[1] - c.cy) / c.fy, 1.0]) * DEPTH
        pose = self.body.camera_pose("left", inputs.encoders)
        return pose[:3, :3] @ ray + pose[:3, 3]
