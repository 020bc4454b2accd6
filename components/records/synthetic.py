"""Bus traffic at the full system rate, made without the robot server (benchmarks and tests).

The robot server publishes every part's JointState and the world truth at 100 Hz and each eye's
320×240 rgb8 Image at 30 Hz (DESIGN.md). These messages have the real types and sizes, and the
images are real MuJoCo renders (a lit checker floor, a moving arm with a red marker, a green
object, seen by two cameras with the iCub simulator's 50° field of view), so that they compress
as the simulator's images do, not as noise nor as flat colour.
"""

from __future__ import annotations

import heapq
import math
import os
from collections.abc import Iterator
from typing import NamedTuple

from kinematics.camera import ICUB_SIM_CAMERA
from protocols import keys
from protocols.joints import PARTS
from protocols.messages import Image, JointState, Message, WorldTruth

STATE_RATE = 100.0  # Hz, every part and the world truth
IMAGE_RATE = 30.0  # Hz, each eye
EYES = ("left", "right")
WIDTH, HEIGHT = 320, 240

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
        out = [(keys.state(self.robot, part), STATE_RATE * self.scale) for part in PARTS]
        out.append((keys.world_truth(self.robot), STATE_RATE * self.scale))
        out += [(keys.camera(self.robot, eye), IMAGE_RATE * self.scale) for eye in EYES]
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
