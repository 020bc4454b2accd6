"""Exact records for the analysis tests: real message types written by the project's writer.

A short reach on the nominal body: the right elbow and shoulder move linearly from the seed's
start pose, the encoders are published at 100 Hz, both eyes at 30 Hz (flat grey images with
the simulator's intrinsics), the vision observations are the nominal projections of the hand
marker and the object (what a perfect vision service would report), an arm controller
publishes a 3-D Belief at 50 Hz (μ = encoders + a decaying offset, g_v(μ) the nominal marker
at μ, ρ = the object) and a head controller the Belief that components/head/controller.py
publishes: space "2d", s_v the object's left-eye pixel, g_v(μ) that pixel at the belief, ρ the
image centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from components.recorder.writer import RecordWriter
from kinematics import nominal_model
from kinematics.camera import ICUB_SIM_CAMERA
from protocols import keys
from protocols.joints import PARTS, joint_id
from protocols.messages import (
    Belief,
    ExperimentEvent,
    EyeDetection,
    Image,
    JointState,
    Observation,
    Target,
    WorldTruth,
)
from robot_sim.poses import SEED_START_POSE_DEG, radians

T0 = 1_700_000_000 * 10**9  # log times on the Unix epoch, ns
ROBOT = keys.DEFAULT_ROBOT
ARM_JOINTS = (
    "torso/torso_yaw",
    "right_arm/shoulder_roll",
    "right_arm/shoulder_yaw",
    "right_arm/elbow",
)
HEAD_JOINTS = ("head/neck_pitch", "head/neck_yaw", "head/eyes_tilt")
OBJECT = (-0.33, 0.05, 0.08)
GREY = 90
MODEL = nominal_model()


@dataclass(frozen=True)
class Reach:
    """The scripted run; change a field and every figure of it changes."""

    duration: float = 1.0  # s of sim time
    elbow_deg_per_s: float = -12.0
    shoulder_roll_deg_per_s: float = 6.0
    belief_offset_deg: float = 4.0  # μ − q at t = 0, decaying with a 0.3 s time constant
    images: bool = True
    head: bool = True
    pixels: bool = False  # also a 2-D (left-image pixel) arm controller, "reach2d"
    debug_images: bool = False  # also the vision service's annotated (white) images
    neck_yaw_deg_per_s: float = 0.0  # the head turns: the object moves in the left image
    #: The arm publishes learned variances: the elbow encoder flagged in [0.4, 0.7) s, its
    #: Σ_p growing e^(5 t) from onset, Σ_v constant (:meth:`learned_fields`).
    learned: bool = False

    def q(self, t: float) -> dict[str, float]:
        """Joint id → rad at time ``t``."""
        q = radians(SEED_START_POSE_DEG)
        q["right_arm/elbow"] += math.radians(self.elbow_deg_per_s * t)
        q["right_arm/shoulder_roll"] += math.radians(self.shoulder_roll_deg_per_s * t)
        q["head/neck_yaw"] += math.radians(self.neck_yaw_deg_per_s * t)
        return q

    def mu(self, t: float) -> np.ndarray:
        q = self.q(t)
        offset = math.radians(self.belief_offset_deg) * math.exp(-t / 0.3)
        return np.array([q[j] for j in ARM_JOINTS]) + offset

    def messages(self):
        """(t, key, message) of the whole run in time order."""
        out = []
        for i in range(round(self.duration * 100)):
            t = i / 100
            q = self.q(t)
            for part, names in PARTS.items():
                position = [q.get(joint_id(part, n), 0.0) for n in names]
                state = JointState(t, i, list(names), position, [0.0] * len(names))
                out.append((t, keys.state(ROBOT, part), state))
            hand = MODEL.marker_position("right", q)
            truth = WorldTruth(t, i, list(hand), [-0.3, -0.15, 0.1], list(OBJECT))
            out.append((t, keys.world_truth(ROBOT), truth))
        for i in range(round(self.duration * 30)):
            t = i / 30
            q = self.q(t)
            if self.images:
                for eye in ("left", "right"):
                    data = bytes([GREY]) * (320 * 240 * 3)
                    K = [float(k) for k in ICUB_SIM_CAMERA.matrix.ravel()]
                    image = Image(t, i, f"{eye}_eye", 320, 240, "rgb8", data, K)
                    out.append((t, keys.camera(ROBOT, eye), image))
                    if self.debug_images:
                        white = replace(image, data=bytes([255]) * len(data))
                        out.append((t, f"vision/debug/cam/{eye}", white))
            hand = MODEL.marker_position("right", q)
            out.append((t, keys.VISION_HAND, observation(t, i, q, hand, radius=6.0)))
            out.append((t, keys.VISION_OBJECT, observation(t, i, q, OBJECT, radius=9.0)))
        for i in range(round(self.duration * 50)):
            t = i / 50
            out.append((t, keys.belief("reach"), self.arm_belief(t, i)))
            if self.head:
                out.append((t, keys.belief("gaze"), self.head_belief(t, i)))
            if self.pixels:
                out.append((t, keys.belief("reach2d"), self.pixel_belief(t, i)))
        out.append((0.0, keys.target("reach"), Target(0.0, 0, "3d", list(OBJECT))))
        events = "experiments/reach/events"
        for seq, (t, kind) in enumerate(((0.0, "trial_start"), (self.duration / 2, "trial_start"))):
            event = ExperimentEvent(t, seq, "reach", kind, trial=seq, condition="both")
            out.append((t, events, event))
        out.sort(key=lambda m: m[0])
        return out

    def hands(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(predicted g_v(μ), seen s_v): the nominal marker at μ and at the encoders (m)."""
        q = self.q(t)
        config = dict(q)
        config.update(zip(ARM_JOINTS, self.mu(t), strict=True))
        return MODEL.marker_position("right", config), MODEL.marker_position("right", q)

    FAULT_SPAN = (0.4, 0.7)

    def learned_fields(self, t: float) -> dict:
        """The Belief's ``sigma_proprio``, ``sigma_visual`` and ``faults`` at ``t``."""
        if not self.learned:
            return {}
        start, end = self.FAULT_SPAN
        flagged = start <= t + 1e-9 < end
        elbow = math.exp(5.0 * max(0.0, min(t, end) - start))
        return {
            "sigma_proprio": [1.0, 1.0, 1.0, elbow],
            "sigma_visual": [0.005],
            "faults": ["encoder:right_arm/elbow"] if flagged else [],
        }

    def arm_belief(self, t: float, seq: int) -> Belief:
        q = self.q(t)
        mu = self.mu(t)
        sp = np.array([q[j] for j in ARM_JOINTS])
        predicted, seen = self.hands(t)
        ev = seen - predicted
        free_energy = 0.5 * float(np.sum((sp - mu) ** 2) / 0.1 + np.sum(ev**2) / 0.005)
        return Belief(
            t=t,
            seq=seq,
            controller="reach",
            space="3d",
            joints=list(ARM_JOINTS),
            mu=list(mu),
            mu_dot=[0.0] * 4,
            action=[0.0] * 4,
            encoders=list(sp),
            free_energy=free_energy,
            error_proprio=list(sp - mu),
            error_dynamics=[0.01 * seq] * 4,
            error_velocity=[0.002 * seq, 0.0, -0.001 * seq, 0.0],
            error_visual=list(ev),
            hand_predicted=list(predicted),
            hand_seen=list(seen),
            attractor=[*OBJECT, 1.0],
            **self.learned_fields(t),
        )

    def pixel_belief(self, t: float, seq: int) -> Belief:
        """The 2-D controller: the same hands as left-image pixels, ρ = the object's pixel."""
        q = self.q(t)
        mu = self.mu(t)
        sp = np.array([q[j] for j in ARM_JOINTS])
        predicted, seen = (MODEL.pixel("left", ICUB_SIM_CAMERA, q, p) for p in self.hands(t))
        target = MODEL.pixel("left", ICUB_SIM_CAMERA, q, OBJECT)
        return Belief(
            t=t,
            seq=seq,
            controller="reach2d",
            space="2d",
            joints=list(ARM_JOINTS),
            mu=list(mu),
            mu_dot=[0.0] * 4,
            action=[0.0] * 4,
            encoders=list(sp),
            free_energy=0.5 * float(np.sum((seen - predicted) ** 2) / 10000.0),
            error_proprio=list(sp - mu),
            error_dynamics=[0.0] * 4,
            error_visual=list(seen - predicted),
            hand_predicted=list(predicted),
            hand_seen=list(seen),
            attractor=[*target, 1.0],
        )

    def head_pixels(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(seen s_v, predicted g_v(μ)): the object's left-eye pixel at the encoders and at
        the head's belief μ = encoders + 0.01 rad (px)."""
        q = self.q(t)
        believed = {**q, **{j: q[j] + 0.01 for j in HEAD_JOINTS}}
        return (
            MODEL.pixel("left", ICUB_SIM_CAMERA, q, OBJECT),
            MODEL.pixel("left", ICUB_SIM_CAMERA, believed, OBJECT),
        )

    def head_belief(self, t: float, seq: int) -> Belief:
        q = self.q(t)
        sp = [q[j] for j in HEAD_JOINTS]
        mu = [x + 0.01 for x in sp]
        seen, predicted = self.head_pixels(t)
        return Belief(
            t=t,
            seq=seq,
            controller="gaze",
            space="2d",
            joints=list(HEAD_JOINTS),
            mu=mu,
            mu_dot=[0.0] * 3,
            action=[0.0] * 3,
            encoders=sp,
            free_energy=1.0 + t,
            error_proprio=[-0.01] * 3,
            error_dynamics=[0.0] * 3,
            hand_predicted=list(predicted),
            hand_seen=list(seen),
            attractor=[float(c) for c in ICUB_SIM_CAMERA.centre],
            error_velocity=[0.0] * 3,
        )

    def write(self, path: Path, close: bool = True) -> dict[str, int]:
        """Write the run into ``path``; returns the message count per key. With ``close``
        false the file is left as a killed recorder leaves it: chunks flushed every 50
        messages, the last ones in memory lost, no summary."""
        writer = RecordWriter(path, {"aicub": {"aicub": "test"}})
        counts: dict[str, int] = {}
        for n, (t, key, message) in enumerate(self.messages()):
            writer.write(key, T0 + round(t * 1e9) + n, message.encode())
            counts[key] = counts.get(key, 0) + 1
            if not close and n % 50 == 49:
                writer.flush()
        if close:
            writer.close()
        return counts


def observation(t: float, seq: int, q, point, radius: float) -> Observation:
    """What a perfect vision service reports for a root-frame point (both eyes, xyz)."""
    eyes = {}
    for eye in ("left", "right"):
        u, v = MODEL.pixel(eye, ICUB_SIM_CAMERA, q, point)
        eyes[eye] = EyeDetection(True, float(u), float(v), radius)
    return Observation(t, seq, eyes["left"], eyes["right"], [float(x) for x in point])
