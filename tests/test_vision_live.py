"""Router + ``aicub sim`` + ``aicub vision``: observations against the simulator's world truth.

Poses are commanded over the bus (JointCommand, position mode), the object is placed with the
world rpc, and every observation is compared with the WorldTruth message nearest to its image
time. Zero discrepancy, so the nominal cameras are the simulator's.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from kinematics import nominal_model
from kinematics.camera import ICUB_SIM_CAMERA
from protocols import keys
from protocols.joints import PARTS
from protocols.messages import JointCommand
from protocols.rpc import encode_request
from support.evaluation import BOTH_HANDS, TruthRenderer, sample_clear_scene
from support.probe import TruthProbe, command_pose

pytestmark = pytest.mark.slow

MODEL = nominal_model()
ROBOT = keys.DEFAULT_ROBOT
SOURCE = "test_vision_live"


def assert_figures(name: str, e3: np.ndarray, px: np.ndarray | None = None) -> None:
    assert np.median(e3) <= 3e-3 and np.percentile(e3, 95) <= 6e-3, (name, e3)
    if px is not None:
        assert np.median(px) <= 1.0, (name, px)


def test_live_observations_match_world_truth(stack):
    stack.start("sim", ["sim"])
    stack.start("vision", ["vision"])
    stack.wait_alive("sim")
    stack.wait_alive("vision")
    bus = stack.bus()
    probe = TruthProbe(bus)
    renderer = TruthRenderer(MODEL)
    rng = np.random.default_rng(4)
    scenes = [sample_clear_scene(rng, renderer, MODEL, margin=30.0)[0] for _ in range(3)]
    renderer.close()
    probe.wait(probe.ready, 20.0, "joint states and truth")

    static: dict[str, list[float]] = {"hand": [], "object": []}
    pixel: dict[str, list[float]] = {"hand": [], "object": []}
    for k, scene in enumerate(scenes):
        place = encode_request("set_object", position=scene.object_position.tolist())
        bus.call(keys.world_rpc(ROBOT), place)
        command_pose(bus, scene.q, SOURCE, seq=k)
        probe.wait(lambda s=scene: probe.settled(s.q), 30.0, f"pose {k} reached")
        t0 = probe.now()
        probe.wait_sim_time(0.4)
        for name in static:
            observations = probe.since(name, t0)
            assert len(observations) >= 4, f"{name}: {len(observations)} observations in 0.4 s"
            assert all(o.xyz is not None for o in observations), name
            static[name] += probe.xyz_errors(name, observations).tolist()
            pixel[name] += probe.pixel_errors(name, observations, MODEL, ICUB_SIM_CAMERA).tolist()
    for name in static:
        assert_figures(name, np.array(static[name]), np.array(pixel[name]))

    # The head turns at 10 deg/s (velocity mode, commands every 40 ms against the watchdog).
    t0 = probe.now()
    yaw = np.radians(10.0) * (-1.0 if scenes[-1].q["head/neck_yaw"] > 0 else 1.0)
    for seq in range(30):
        command = JointCommand(0.0, 100 + seq, SOURCE, "velocity", ["neck_yaw"], [yaw])
        bus.publish(keys.command(ROBOT, "head", command.source), command)
        time.sleep(0.04)
    speed = probe.states["head"].velocity[PARTS["head"].index("neck_yaw")]
    assert abs(speed - yaw) < np.radians(1.0)
    for name in static:
        observations = probe.since(name, t0 + 0.2)
        e3 = probe.xyz_errors(name, observations)
        assert len(e3) >= max(5, 0.8 * len(observations)), name
        # the truth projected at the encoders of each image's time, not of the test's end
        assert_figures(name, e3, probe.pixel_errors(name, observations, MODEL, ICUB_SIM_CAMERA))

    # The object leaves both images: not visible, no xyz.
    bus.call(keys.world_rpc(ROBOT), encode_request("set_object", position=[0.5, 0.0, 0.3]))
    t0 = probe.now()
    probe.wait_sim_time(0.3)
    gone = probe.since("object", t0 + 0.1)
    assert gone and all(not o.left.visible and not o.right.visible for o in gone)
    assert all(o.xyz is None for o in gone)


def test_live_left_hand_marker_is_published_on_its_own_key(stack):
    """Both hands and the object in view: vision/hand follows the right marker, vision/hand_left
    the left one (world truth ``hand_left``) and vision/object the object, each in 3-D."""
    stack.start("sim", ["sim"])
    stack.start("vision", ["vision"])
    stack.wait_alive("sim")
    stack.wait_alive("vision")
    bus = stack.bus()
    probe = TruthProbe(bus)
    renderer = TruthRenderer(MODEL)
    scene, _ = sample_clear_scene(
        np.random.default_rng(6), renderer, MODEL, margin=30.0, **BOTH_HANDS
    )
    renderer.close()
    probe.wait(probe.ready, 20.0, "joint states and truth")
    place = encode_request("set_object", position=scene.object_position.tolist())
    bus.call(keys.world_rpc(ROBOT), place)
    command_pose(bus, scene.q, SOURCE)
    probe.wait(lambda: probe.settled(scene.q), 30.0, "both-hands pose reached")
    t0 = probe.now()
    probe.wait_sim_time(0.4)
    for name in ("hand", "hand_left", "object"):
        observations = probe.since(name, t0)
        assert len(observations) >= 4, f"{name}: {len(observations)} observations in 0.4 s"
        assert all(o.xyz is not None for o in observations), name
        pixel = probe.pixel_errors(name, observations, MODEL, ICUB_SIM_CAMERA)
        assert_figures(name, probe.xyz_errors(name, observations), pixel)
