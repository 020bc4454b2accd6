"""``aicub vision`` as a real process on a real router, fed with MuJoCo renders by the test.

The test plays the robot server's part (images of a known scene, head and torso states) so
that the service's pairing, timing, bad-input handling and monocular mode are checked on the
wire without the simulator process; ``test_vision_live.py`` runs it against ``aicub sim``.
"""

from __future__ import annotations

import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh

from components.vision.observe import camera_of
from components.vision.service import debug_key
from kinematics import nominal_model
from protocols import keys
from protocols.joints import PARTS
from protocols.messages import Image, JointState, Observation
from protocols.rpc import encode_request
from support.evaluation import TruthRenderer, sample_clear_scene

pytestmark = pytest.mark.slow

MODEL = nominal_model()
ROBOT = keys.DEFAULT_ROBOT


@pytest.fixture(scope="module")
def rendered():
    """Two scenes' image pairs and truths (rendered once)."""
    renderer = TruthRenderer(MODEL)
    rng = np.random.default_rng(21)
    out = []
    for _ in range(2):
        scene, _ = sample_clear_scene(rng, renderer, MODEL, margin=30.0)
        out.append((scene, renderer.images(), renderer.truth()))
    renderer.close()
    return out


class Collector:
    """Observations received on vision/hand and vision/object, by key."""

    def __init__(self, bus) -> None:
        self.received: dict[str, list[Observation]] = {keys.VISION_HAND: [], keys.VISION_OBJECT: []}
        self._lock = threading.Lock()
        for key in self.received:
            bus.subscribe(key, Observation, self._on)

    def _on(self, key: str, obs: Observation) -> None:
        with self._lock:
            self.received[key].append(obs)

    def wait_for(self, key: str, t: float, timeout: float = 10.0) -> Observation:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                for obs in self.received[key]:
                    if obs.t == t:
                        return obs
            time.sleep(0.01)
        raise TimeoutError(f"no observation on {key} for t={t}")

    def times(self, key: str) -> list[float]:
        with self._lock:
            return [obs.t for obs in self.received[key]]


def publish_states(bus, q: dict[str, float], t: float) -> None:
    for part in ("torso", "head"):
        names = list(PARTS[part])
        position = [q.get(f"{part}/{n}", 0.0) for n in names]
        state = JointState(t=t, seq=0, names=names, position=position, velocity=[0.0] * len(names))
        reliably(bus, keys.state(ROBOT, part), state.encode())
    time.sleep(0.05)  # states and images travel at different priorities: states first


def retimed(image: Image, t: float, seq: int) -> Image:
    return Image(
        t=t,
        seq=seq,
        frame_id=image.frame_id,
        width=image.width,
        height=image.height,
        encoding=image.encoding,
        data=image.data,
        K=image.K,
    )


def reliably(bus, key: str, payload: bytes) -> None:
    """Put with congestion control BLOCK: the bus sends images as droppable bulk data, and a
    loaded test machine would drop some of the test's (the service must cope: the sim test)."""
    bus.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


def publish_image(bus, eye: str, image: Image) -> None:
    reliably(bus, keys.camera(ROBOT, eye), image.encode())
    time.sleep(0.03)  # no bursts: the sim sends 30 Hz


def publish_pair(bus, images: dict[str, Image], t: float, order=("left", "right")) -> None:
    for eye in order:
        publish_image(bus, eye, retimed(images[eye], t, round(t * 30)))


def info(bus) -> dict:
    return bus.call(keys.VISION_RPC, encode_request("info"))


def start_vision(stack, *args: str):
    stack.start("vision", ["vision", "--stats-interval", "2", *args])
    stack.wait_alive("vision")
    bus = stack.bus()
    collector = Collector(bus)
    time.sleep(0.5)  # let the subscriptions reach the router
    return bus, collector


def test_observations_on_the_wire_match_the_truth(stack, rendered):
    bus, collector = start_vision(stack)
    for k, (scene, images, truth) in enumerate(rendered):
        t = 1.0 + k / 30.0
        publish_states(bus, scene.q, t - 0.01)
        publish_states(bus, scene.q, t + 0.01)
        publish_pair(bus, images, t, order=("right", "left") if k else ("left", "right"))
        for name, key in (("hand", keys.VISION_HAND), ("object", keys.VISION_OBJECT)):
            obs = collector.wait_for(key, t)
            assert obs.left.visible and obs.right.visible
            assert np.linalg.norm(np.array(obs.xyz) - truth[name]) < 3e-3
            expected = MODEL.pixel("left", camera_of(images["left"]), scene.q, truth[name])
            assert np.hypot(obs.left.u - expected[0], obs.left.v - expected[1]) < 1.0
    seqs = [o.seq for o in collector.received[keys.VISION_HAND]]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    stats = info(bus)
    assert stats["pairs"] == len(rendered)
    assert stats["latency_ms"]["n"] == len(rendered)


def test_bad_input_is_counted_and_the_service_goes_on(stack, rendered):
    bus, collector = start_vision(stack)
    scene, images, truth = rendered[0]
    left = keys.camera(ROBOT, "left")
    good = retimed(images["left"], 2.0, 60)
    short = msgpack.unpackb(good.encode())
    short["data"] = short["data"][:-7]
    bad_k = msgpack.unpackb(good.encode())
    bad_k["K"] = [0.0] * 9
    nan_state = {
        "v": 1,
        "t": 2.0,
        "seq": 0,
        "names": ["neck_pitch"],
        "position": [float("nan")],
        "velocity": [0.0],
    }
    unknown_joint = {
        "v": 1,
        "t": 2.0,
        "seq": 0,
        "names": ["elbow"],
        "position": [0.0],
        "velocity": [0.0],
    }
    partial = unknown_joint | {"names": ["neck_pitch"], "position": [0.3]}  # others would be 0
    head = keys.state(ROBOT, "head")
    bad = [(left, b"\x00not msgpack"), (left, msgpack.packb(short)), (left, msgpack.packb(bad_k))]
    bad += [(head, msgpack.packb(m)) for m in (nan_state, unknown_joint, partial)]
    for key, payload in bad:
        # each one is counted
        before = info(bus)["rejected"].get(key, 0)
        reliably(bus, key, payload)
        deadline = time.monotonic() + 10.0
        while info(bus)["rejected"].get(key, 0) == before and time.monotonic() < deadline:
            time.sleep(0.05)
        assert info(bus)["rejected"].get(key, 0) == before + 1, payload[:20]
    publish_states(bus, scene.q, 2.0)
    publish_pair(bus, images, 2.0)
    obs = collector.wait_for(keys.VISION_OBJECT, 2.0)
    assert np.linalg.norm(np.array(obs.xyz) - truth["object"]) < 3e-3
    assert info(bus)["rejected"] == {left: 3, head: 3}
    log = stack.log("vision")
    # one line per key and second (rate-limited), naming the key and the first reason
    assert f"rejected message on {left}: Image: not msgpack" in log
    assert "position[0]: not finite" in log


def test_stale_and_unpaired_images_give_no_observation_and_no_state_gives_no_xyz(stack, rendered):
    bus, collector = start_vision(stack)
    scene, images, _ = rendered[0]
    publish_pair(bus, images, 3.0)  # no joint state at all yet: pixels only
    obs = collector.wait_for(keys.VISION_HAND, 3.0)
    assert obs.left.visible and obs.right.visible and obs.xyz is None
    publish_states(bus, scene.q, 3.19)
    publish_image(bus, "left", retimed(images["left"], 3.1, 93))  # never paired
    publish_pair(bus, images, 3.2)
    publish_pair(bus, images, 3.05)  # older than the last pair: stale
    assert collector.wait_for(keys.VISION_HAND, 3.2).xyz is not None
    time.sleep(0.5)
    assert collector.times(keys.VISION_HAND) == [3.0, 3.2]
    stats = info(bus)
    assert stats["stale_images"] == 2 and stats["unmatched_images"] == 1
    assert stats["without_state"] == 1


def test_monocular_mode_reports_left_pixels_only(stack, rendered):
    bus, collector = start_vision(stack, "--monocular")
    scene, images, truth = rendered[1]
    publish_states(bus, scene.q, 4.0)
    publish_image(bus, "left", retimed(images["left"], 4.0, 120))
    obs = collector.wait_for(keys.VISION_HAND, 4.0)
    assert obs.left.visible and not obs.right.visible and obs.xyz is None
    expected = MODEL.pixel("left", camera_of(images["left"]), scene.q, truth["hand"])
    assert np.hypot(obs.left.u - expected[0], obs.left.v - expected[1]) < 1.0


def test_debug_images_show_the_detections(stack, rendered):
    bus, collector = start_vision(stack, "--debug-images")
    debug: list[Image] = []
    bus.subscribe(debug_key("left"), Image, lambda _key, image: debug.append(image))
    time.sleep(0.3)
    scene, images, _ = rendered[0]
    publish_states(bus, scene.q, 5.0)
    publish_pair(bus, images, 5.0)
    collector.wait_for(keys.VISION_HAND, 5.0)
    deadline = time.monotonic() + 5.0
    while not debug and time.monotonic() < deadline:
        time.sleep(0.02)
    assert debug and debug[0].t == 5.0
    annotated = debug[0].array()
    assert annotated.shape == images["left"].array().shape
    # the hand's cross is drawn in red on its centroid, the object's in green
    for name, colour in ((keys.VISION_HAND, [255, 0, 0]), (keys.VISION_OBJECT, [0, 255, 0])):
        seen = collector.wait_for(name, 5.0).left
        centre = annotated[round(seen.v - 0.5), round(seen.u - 0.5)]
        assert centre.tolist() == colour
