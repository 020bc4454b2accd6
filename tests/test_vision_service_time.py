"""The vision service reads the head at the image's time, through its own subscriptions.

In-process: a :class:`VisionService` on a zenoh peer session of its own (no router, no other
process), fed by the test on that session with MuJoCo renders and head/torso JointStates, its
worker thread running as in ``aicub vision``.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import zenoh

from components.history import JointHistory
from components.vision.observe import Observer
from components.vision.service import EYE_PARTS, OBSERVATION_KEYS, SIM_TARGETS, VisionService
from components.vision.sync import ImagePair, StereoPairer
from kinematics import nominal_model
from protocols import keys
from protocols.bus import Bus, BusOptions
from protocols.joints import PARTS
from protocols.messages import Image, JointState, Observation
from robot_sim.mjcf import CameraSpec
from support.evaluation import TruthRenderer, sample_scene

MODEL = nominal_model()
ROBOT = keys.DEFAULT_ROBOT


@pytest.fixture
def service():
    """A running VisionService on a peer session (``.bus``), stopped and closed after."""
    options = BusOptions(connect=[])
    bus = Bus(options, zenoh.open(options.zenoh_config(mode="peer")))
    vision = VisionService(
        bus,
        Observer(MODEL, list(SIM_TARGETS.values())),
        StereoPairer(),
        JointHistory(EYE_PARTS),
    )
    vision.subscribe()
    stop = threading.Event()
    worker = threading.Thread(target=vision.run, args=(stop,))
    worker.start()
    try:
        yield vision
    finally:
        stop.set()
        worker.join(timeout=10.0)
        bus.close()


def state(part: str, q: dict[str, float], t: float, velocity: dict[str, float]) -> JointState:
    names = list(PARTS[part])
    return JointState(
        t=t,
        seq=0,
        names=names,
        position=[q.get(f"{part}/{n}", 0.0) for n in names],
        velocity=[velocity.get(f"{part}/{n}", 0.0) for n in names],
    )


def retimed(image: Image, t: float) -> Image:
    return Image(
        t, 1, image.frame_id, image.width, image.height, image.encoding, image.data, image.K
    )


def test_the_service_triangulates_with_the_head_at_the_image_time_not_the_latest(service):
    """Head states every 10 ms of a neck yawing so that it is at the rendered pose at the
    image's time and 1° past it in the newest state (none at the image time itself)."""
    scene = sample_scene(np.random.default_rng(8), MODEL, CameraSpec().pinhole, margin=40.0)
    renderer = TruthRenderer(MODEL)
    try:
        renderer.pose(scene)
        images, truth = renderer.images(), renderer.truth()
    finally:
        renderer.close()
    t_image = 2.0 + 1.0 / 30.0
    offsets = np.arange(-0.055, 0.1, 0.01)  # the newest 0.095 s after the image
    speed = np.radians(1.0) / offsets[-1]

    def q_at(t: float) -> dict[str, float]:
        return scene.q | {"head/neck_yaw": scene.q["head/neck_yaw"] + speed * (t - t_image)}

    received: dict[str, list[Observation]] = {name: [] for name in ("hand", "object")}
    for name in received:
        service.bus.subscribe(
            OBSERVATION_KEYS[name], Observation, lambda _k, o, n=name: received[n].append(o)
        )
    bus = service.bus
    for dt in offsets:
        t = t_image + dt
        bus.publish(keys.state(ROBOT, "torso"), state("torso", scene.q, t, {}))
        bus.publish(keys.state(ROBOT, "head"), state("head", q_at(t), t, {"head/neck_yaw": speed}))
    time.sleep(0.2)
    for eye in ("left", "right"):
        bus.publish(keys.camera(ROBOT, eye), retimed(images[eye], t_image))
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and not all(received.values()):
        time.sleep(0.02)
    # what the newest state would have given: the test can tell the two apart
    latest = Observer(MODEL, list(SIM_TARGETS.values())).observe(
        ImagePair(t_image, images["left"], images["right"]), q_at(t_image + offsets[-1])
    )
    for name, observations in received.items():
        assert observations, f"no observation of {name}"
        (obs,) = observations
        assert obs.t == t_image
        assert np.linalg.norm(np.array(obs.xyz) - truth[name]) < 1.5e-3, name
        late = np.array(latest[name].observation.xyz)
        assert np.linalg.norm(late - truth[name]) > 3e-3, name
