"""Bus traffic at the full rate of a reach deployment, made without running it (benchmarks,
tests).

The streams and rates of ``deploy/reach.toml`` (robot server, vision, head and arm
controllers), as its records show them:

- robot server (robot_sim/server.py): every part's JointState, the world truth and both palms'
  Touch at 100 Hz; each eye's 320×240 rgb8 Image at 30 Hz;
- vision (components/vision/service.py): an Observation of the right hand, the left hand and
  the object per image pair, 30 Hz each;
- the arm and head controllers (components/control/loop.py, period 20 ms): a velocity JointCommand
  per controlled part (torso and right arm; head) and a Belief, 50 Hz each.

The messages have the real types and about the real sizes (the arm's 3-D belief of 4 joints,
the head's 2-D belief of 3), and the images are real MuJoCo renders (a lit checker floor, a
moving arm with a red marker, a green object, seen by two cameras with the iCub simulator's 50°
field of view), so that they compress as the simulator's images do, not as noise nor as flat
colour.
"""

from __future__ import annotations

import heapq
import math
import os
from collections.abc import Iterator
from typing import NamedTuple

from kinematics.camera import ICUB_SIM_CAMERA
from protocols import keys
from protocols.joints import PARTS, split_joint_id
from protocols.messages import (
    Belief,
    EyeDetection,
    Image,
    JointCommand,
    JointState,
    Message,
    Observation,
    Touch,
    WorldTruth,
)

STATE_RATE = 100.0  # Hz: every part, the world truth and the skin
IMAGE_RATE = 30.0  # Hz: each eye, and each vision observation
CONTROL_RATE = 50.0  # Hz: each controller's commands and belief (period 20 ms)
EYES = ("left", "right")
HANDS = ("right_hand", "left_hand")
OBSERVED = (keys.VISION_HAND, keys.VISION_HAND_LEFT, keys.VISION_OBJECT)
WIDTH, HEIGHT = 320, 240
#: controller name → (belief space, belief joints), as deploy/reach.toml runs them
CONTROLLERS = {
    "arm_ai": (
        "3d",
        (
            "torso/torso_yaw",
            "right_arm/shoulder_roll",
            "right_arm/shoulder_yaw",
            "right_arm/elbow",
        ),
    ),
    "head": ("2d", ("head/neck_pitch", "head/neck_yaw", "head/eyes_tilt")),
}

SCENE = f"""
<mujoco>
  <visual><global offwidth="{WIDTH}" offheight="{HEIGHT}"/><quality shadowsize="0"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".55 .6 .65" rgb2=".45 .5 .55"
             width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="6 6"/>
  </asset>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1" castshadow="false"/>
    <geom type="plane" size="2 2 .1" material="grid"/>
    <body pos="0 0 .6">
      <joint type="hinge" axis="0 0 1"/>
      <geom type="capsule" fromto="0 0 0 .3 0 0" size=".03" rgba=".8 .75 .7 1"/>
      <geom type="sphere" pos=".33 0 0" size=".035" rgba="1 0 0 1"/>
    </body>
    <body pos=".3 .2 .5">
      <joint type="slide" axis="0 1 0"/>
      <geom type="sphere" size=".04" rgba="0 .8 0 1"/>
    </body>
    <camera name="left" pos="-.6 .034 .9" xyaxes="0 -1 0 .5 0 1" fovy="50"/>
    <camera name="right" pos="-.6 -.034 .9" xyaxes="0 -1 0 .5 0 1" fovy="50"/>
  </worldbody>
</mujoco>
"""


def render_frames(count: int) -> dict[str, list[bytes]]:
    """``count`` consecutive frames (30 Hz motion) per eye, rgb8 bytes."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    model = mujoco.MjModel.from_xml_string(SCENE)
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, HEIGHT, WIDTH)
    frames: dict[str, list[bytes]] = {eye: [] for eye in EYES}
    try:
        for i in range(count):
            t = i / IMAGE_RATE
            data.qpos[:] = [0.6 * math.sin(1.3 * t), 0.1 * math.sin(0.7 * t)]
            mujoco.mj_forward(model, data)
            for eye in EYES:
                renderer.update_scene(data, camera=eye)
                frames[eye].append(renderer.render().tobytes())
    finally:
        renderer.close()
    return frames


class Timed(NamedTuple):
    t: float  # s
    key: str
    message: Message


class SystemTraffic:
    """The system's messages in time order, ``scale`` times the nominal rates."""

    def __init__(
        self, robot: str = keys.DEFAULT_ROBOT, scale: float = 1.0, frames: int = 90
    ) -> None:
        """``frames`` distinct images per eye are rendered once and cycled (3 s at 30 Hz by
        default: repeats are then far apart, beyond one chunk and the compression window)."""
        if scale <= 0:
            raise ValueError("scale must be positive")
        self.robot = robot
        self.scale = scale
        self._frames = render_frames(frames)
        self._K = [float(x) for x in ICUB_SIM_CAMERA.matrix.ravel()]

    @property
    def bytes_per_second(self) -> float:
        """Payload bytes per second of the stream (message encoding included)."""
        return sum(len(m.message.encode()) for m in self.messages(1.0))

    def streams(self) -> list[tuple[str, float]]:
        """(key, rate Hz) of every stream."""
        robot, scale = self.robot, self.scale
        out = [(keys.state(robot, part), STATE_RATE * scale) for part in PARTS]
        out.append((keys.world_truth(robot), STATE_RATE * scale))
        out += [(keys.skin(robot, hand), STATE_RATE * scale) for hand in HANDS]
        out += [(keys.camera(robot, eye), IMAGE_RATE * scale) for eye in EYES]
        out += [(key, IMAGE_RATE * scale) for key in OBSERVED]
        for name, (_, joints) in CONTROLLERS.items():
            parts = dict.fromkeys(split_joint_id(j)[0] for j in joints)
            out += [(keys.command(robot, part, name), CONTROL_RATE * scale) for part in parts]
            out.append((keys.belief(name), CONTROL_RATE * scale))
        return out

    def message(self, key: str, i: int, t: float) -> Message:
        """Message number ``i`` (sim time ``t``) of stream ``key``."""
        name = key.split("/")
        if name[-1] == "state":
            joints = PARTS[name[-2]]
            return JointState(
                t=t,
                seq=i,
                names=list(joints),
                position=[0.3 * math.sin(t + j) for j in range(len(joints))],
                velocity=[0.3 * math.cos(t + j) for j in range(len(joints))],
            )
        if name[-1] == "truth":
            return WorldTruth(
                t=t,
                seq=i,
                hand_right=[-0.3, 0.15 + 0.05 * math.sin(t), 0.1],
                hand_left=[-0.3, -0.15, 0.1],
                object=[-0.35, 0.0, 0.12],
            )
        if name[-2] == "skin":
            force = max(0.0, 2.0 * math.sin(t)) if name[-1] == "right_hand" else 0.0
            return Touch(t=t, seq=i, force=force, contact=force > 0.0)
        if name[0] == "vision":
            return _observation(key, i, t)
        if name[-1] == "belief":
            return _belief(name[-2], i, t)
        if name[-2] == "command":
            return _command(key, i, t)
        eye = name[-1]
        return Image(
            t=t,
            seq=i,
            frame_id=f"{eye}_eye",
            width=WIDTH,
            height=HEIGHT,
            encoding="rgb8",
            data=self._frames[eye][i % len(self._frames[eye])],
            K=self._K,
        )

    def messages(self, duration: float) -> Iterator[Timed]:
        """Every message due in [0, duration) s, in time order (ties by stream order)."""
        heap = [(0.0, n, 0) for n in range(len(self.streams()))]
        streams = self.streams()
        while heap:
            t, n, i = heapq.heappop(heap)
            if t >= duration:
                continue
            key, rate = streams[n]
            yield Timed(t, key, self.message(key, i, t))
            heapq.heappush(heap, ((i + 1) / rate, n, i + 1))


def _wave(t: float, n: int, amplitude: float = 0.3) -> list[float]:
    return [amplitude * math.sin(t + k) for k in range(n)]


def _observation(key: str, i: int, t: float) -> Observation:
    """A hand or the object seen by both eyes (px, m); the left hand out of view."""
    if key == keys.VISION_HAND_LEFT:
        hidden = EyeDetection(visible=False)
        return Observation(t=t, seq=i, left=hidden, right=hidden)
    u = 160.0 + 30.0 * math.sin(t)
    left = EyeDetection(visible=True, u=u, v=130.0, radius=9.0, clipped=False)
    right = EyeDetection(visible=True, u=u - 50.0, v=130.0, radius=9.0, clipped=False)
    return Observation(t=t, seq=i, left=left, right=right, xyz=[-0.32, 0.09, 0.05])


def _belief(controller: str, i: int, t: float) -> Belief:
    """The controller's belief with every field its controller fills in."""
    space, joints = CONTROLLERS[controller]
    n, visual = len(joints), 3 if space == "3d" else 2
    hand = [-0.32, 0.09, 0.05] if space == "3d" else [160.0 + 30.0 * math.sin(t), 120.0]
    return Belief(
        t=t,
        seq=i,
        controller=controller,
        space=space,
        joints=list(joints),
        mu=_wave(t, n),
        mu_dot=_wave(t, n, 0.05),
        action=_wave(t, n, 0.05),
        encoders=_wave(t + 0.01, n),
        free_energy=1e-3 * (1.0 + math.sin(t)),
        error_proprio=_wave(t, n, 0.01),
        error_dynamics=_wave(t, n, 0.001),
        error_velocity=_wave(t, n, 0.002),
        error_visual=_wave(t, visual, 0.002) if space == "3d" else None,
        hand_predicted=[x + 0.001 for x in hand],
        hand_seen=hand,
        attractor=[-0.3, 0.04, 0.1] if space == "3d" else [160.0, 120.0],
    )


def _command(key: str, i: int, t: float) -> JointCommand:
    """The velocity command of the part's belief joints, from the controller of its key."""
    part, controller = key.split("/")[-3], keys.command_source(key)
    _, joints = CONTROLLERS[controller]
    names = [split_joint_id(j)[1] for j in joints if split_joint_id(j)[0] == part]
    return JointCommand(
        t=t,
        seq=i,
        source=controller,
        mode="velocity",
        names=names,
        values=_wave(t, len(names), 0.05),
    )
