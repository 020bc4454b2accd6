"""The controllers on the simulated robot: router + aicub sim + vision + head + arm processes.

Judged by what the eyes see (the stereo-seen hand against the target, the object's left-eye
pixel against the image centre) and by the simulator's ground truth; times are sim seconds.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np
import pytest

from deploy.harness import wait_until
from protocols import keys
from protocols.messages import Belief, Observation, Target, Touch, WorldTruth
from protocols.rpc import encode_request

pytestmark = pytest.mark.slow

ROBOT = "icubSim"
CENTRE = np.array([160.0, 120.0])  # the simulator's 320×240 principal point
#: An object up and to the robot's left of where the head first looks (106 px off the left
#: image's centre), and a reachable point 7 cm from it, clear of it (root frame, m).
OBJECT = np.array([-0.35, 0.0, 0.15])
POINT = np.array([-0.35, 0.06, 0.11])
SIM = ["--object", *(str(x) for x in OBJECT)]
#: Marker and object radii in robot_sim.mjcf: their centres touch at this distance (m).
TOUCH_DISTANCE = 0.012 + 0.025


@dataclass
class Watch:
    """Every message of a few keys, kept in arrival order."""

    messages: dict[str, list] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def listen(self, bus, key, message_type):
        self.messages[key] = []

        def keep(_key, message):
            with self.lock:
                self.messages[key].append(message)

        bus.subscribe(key, message_type, keep)

    def get(self, key) -> list:
        with self.lock:
            return list(self.messages[key])

    def sim_time(self) -> float:
        truths = self.get(keys.world_truth(ROBOT))
        return truths[-1].t if truths else 0.0

    def wait_sim(self, until: float, wall_timeout: float) -> None:
        deadline = time.monotonic() + wall_timeout
        while self.sim_time() < until:
            assert time.monotonic() < deadline, f"sim time stuck at {self.sim_time():.2f} s"
            time.sleep(0.1)


def bring_up(stack, arm_args=(), sim_args=SIM) -> tuple[object, Watch]:
    """Robot, a watch on the bus, vision, then head and arm: the watch sees it all."""
    stack.start("sim", ["sim", *sim_args])
    stack.wait_alive("sim")
    bus = stack.bus()
    watch = Watch()
    watch.listen(bus, keys.belief("arm"), Belief)
    watch.listen(bus, keys.belief("head"), Belief)
    watch.listen(bus, keys.VISION_HAND, Observation)
    watch.listen(bus, keys.VISION_OBJECT, Observation)
    watch.listen(bus, keys.world_truth(ROBOT), WorldTruth)
    watch.listen(bus, keys.skin(ROBOT, "right_hand"), Touch)
    stack.start("vision", ["vision"])
    stack.wait_alive("vision", timeout=90.0)
    stack.start("head", ["head"])
    stack.start("arm", ["arm", "--name", "arm", *arm_args])
    for name in ("head", "arm"):
        stack.wait_alive(name, timeout=90.0)
    watch.wait_sim(watch.sim_time() + 0.5, 30.0)
    return bus, watch


def object_offsets(watch: Watch) -> list[tuple[float, float]]:
    """(t, distance of the object's left-eye pixel from the image centre, px)."""
    return [
        (o.t, float(np.hypot(o.left.u - CENTRE[0], o.left.v - CENTRE[1])))
        for o in watch.get(keys.VISION_OBJECT)
        if o.left.visible
    ]


def left_eye_visibility(watch: Watch, since: float) -> tuple[float, float]:
    """(fraction of the object's observations from ``since`` on that the left eye saw, the
    longest time, s of sim time, from an observation that did not see it to the next that
    did, or to the last one)."""
    observations = [o for o in watch.get(keys.VISION_OBJECT) if o.t >= since]
    assert observations, "no object observations"
    fraction = sum(o.left.visible for o in observations) / len(observations)
    longest, lost = 0.0, None
    for o in observations:
        if not o.left.visible and lost is None:
            lost = o.t
        elif o.left.visible and lost is not None:
            longest, lost = max(longest, o.t - lost), None
    if lost is not None:
        longest = max(longest, observations[-1].t - lost)
    return fraction, longest


def test_reaches_a_point_with_the_stereo_seen_hand_while_the_head_tracks_the_object(stack):
    bus, watch = bring_up(stack, arm_args=["--attractor", "target"])  # still until the target

    def centred_once() -> bool:
        return any(d < 15.0 for _, d in object_offsets(watch))

    wait_until("the head to centre the object", centred_once, 60.0)  # before the arm moves
    start = watch.sim_time()
    target = Target(t=start, seq=1, space="3d", position=POINT.tolist())
    while not any(b.attractor == target.position for b in watch.get(keys.belief("arm"))):
        bus.publish(keys.target("arm"), target)  # until the arm has it (discovery takes a while)
        time.sleep(0.2)
        assert watch.sim_time() < start + 10.0, "the arm never took the target"
    watch.wait_sim(start + 15.0, 120.0)

    errors = [
        (o.t, float(np.linalg.norm(np.array(o.xyz) - POINT)))
        for o in watch.get(keys.VISION_HAND)
        if o.xyz is not None and o.t >= start
    ]
    reached = next((t for t, e in errors if e < 0.005), None)
    assert reached is not None, f"closest stereo-seen hand {min(e for _, e in errors):.4f} m"
    last = [e for t, e in errors if t > start + 13.0]
    assert len(last) > 20 and np.median(last) < 0.005
    truth = watch.get(keys.world_truth(ROBOT))[-1]
    assert np.linalg.norm(np.array(truth.hand_right) - POINT) < 0.005
    print(
        f"\nreached {POINT} (stereo-seen hand within 5 mm) after {reached - start:.2f} s "
        f"of sim time; final seen error {1000 * np.median(last):.2f} mm"
    )

    # The head brought the object from far off to the centre, and kept it there while the
    # arm (and the torso under the head) moved.
    offsets = object_offsets(watch)
    head_start = watch.get(keys.belief("head"))[0].t
    assert max(d for t, d in offsets if t <= head_start) > 50.0
    centred = next(t for t, d in offsets if d < 15.0)
    during = [d for t, d in offsets if t >= start]
    assert centred < start and max(during) < 15.0
    # ... and in view: the offsets above are of the images that saw it.
    seen, longest_unseen = left_eye_visibility(watch, start)
    assert seen >= 0.95 and longest_unseen <= 0.3
    print(
        f"object within 15 px of the centre {centred - head_start:.2f} s after the head "
        f"started; at most {max(during):.1f} px off while the arm reached; seen by the left "
        f"eye in {100 * seen:.1f} % of the images, longest unseen {longest_unseen:.2f} s"
    )
    # The beliefs are at the encoders once the arm is there.
    belief = watch.get(keys.belief("arm"))[-1]
    np.testing.assert_allclose(belief.mu, belief.encoders, atol=np.radians(1.0))
    # The robot obeyed the arm controller by its name on both parts it commands.
    for part in ("torso", "right_arm"):
        info = bus.call(keys.part_rpc(ROBOT, part), encode_request("info"), timeout=5.0)
        assert {source for _, source in info["obeyed_log"][-10:]} == {"arm"}


def seen_gaps(watch: Watch, since: float, until: float) -> list[float]:
    """‖hand − object‖ (m) for the stereo-seen hands of images in [since, until], each against
    the object as last stereo-seen at or before that image (the object is still; the hand that
    touches it hides part of it, and vision gives a partly hidden ball no xyz)."""
    objects = sorted((o.t, o.xyz) for o in watch.get(keys.VISION_OBJECT) if o.xyz is not None)
    gaps = []
    for hand in watch.get(keys.VISION_HAND):
        seen_before = [xyz for t, xyz in objects if t <= hand.t]
        if since <= hand.t <= until and hand.xyz is not None and seen_before:
            gaps.append(float(np.linalg.norm(np.array(hand.xyz) - np.array(seen_before[-1]))))
    return gaps


def test_reaches_the_object_until_the_palm_touches_it_then_resyncs_after_a_robot_restart(stack):
    """The issue's "hand within 0.5 cm of the object", for an object that is a solid ball.

    The marker (r 12 mm) and the ball (r 25 mm) collide, so their centres never come closer
    than TOUCH_DISTANCE (37 mm): 0.5 cm to the point itself is checked against a free target
    point (the test above), and here as 0.5 cm beyond contact, by what the eyes see: the
    closest stereo-seen hand-to-object distance of the approach (from half a second before the
    first palm contact), and every one seen in contact. In contact the ball hides an edge of
    the marker from one eye in most images, and vision gives a partly hidden ball no xyz.
    """
    _, watch = bring_up(stack)
    start = watch.sim_time()
    deadline = time.monotonic() + 120.0
    while not any(m.contact for m in watch.get(keys.skin(ROBOT, "right_hand"))):
        assert time.monotonic() < deadline, "the hand never touched the object"
        time.sleep(0.2)
    touched = next(m.t for m in watch.get(keys.skin(ROBOT, "right_hand")) if m.contact)
    watch.wait_sim(touched + 2.0, 30.0)
    approach = seen_gaps(watch, touched - 0.5, touched + 1.0)
    in_contact = seen_gaps(watch, touched, touched + 1.0)
    assert approach, "the eyes never saw the hand near the object"
    assert min(approach) < TOUCH_DISTANCE + 0.005
    assert all(gap < TOUCH_DISTANCE + 0.005 for gap in in_contact), in_contact
    truth = watch.get(keys.world_truth(ROBOT))[-1]
    gap = np.linalg.norm(np.array(truth.hand_right) - np.array(truth.object))
    assert gap < TOUCH_DISTANCE + 0.005
    # Every tick that knew of a contact sent no action: ticks whose skin messages of this and
    # the two state periods before all said contact (which one the tick had is a race).
    skin = watch.get(keys.skin(ROBOT, "right_hand"))
    stopped = []
    for belief in watch.get(keys.belief("arm")):
        before = [m for m in skin if belief.t - 0.025 <= m.t <= belief.t + 0.001]
        if before and all(m.contact for m in before):
            stopped.append(belief)
    assert len(stopped) > 50 and all(not any(b.action) for b in stopped)
    print(
        f"\ntouched the object {touched - start:.2f} s of sim time after start; stereo-seen "
        f"hand at best {1000 * min(approach):.1f} mm from the stereo-seen object ("
        f"{len(in_contact)} sightings in contact), true marker centre {1000 * gap:.1f} mm "
        f"from the object's (touching at {1000 * TOUCH_DISTANCE:.0f})"
    )

    # A robot restart: sim time starts again from 0; the belief restarts at the encoders.
    before = len(watch.get(keys.belief("arm")))
    stack.stop("sim")
    stack.start("sim", ["sim", *SIM])
    deadline = time.monotonic() + 90.0
    while True:
        fresh = [b for b in watch.get(keys.belief("arm"))[before:] if b.t < 1.0]
        if len(fresh) >= 5:
            break
        assert time.monotonic() < deadline, "no belief after the robot restart"
        time.sleep(0.2)
    # The first update after the restart started from the encoders (s_p − μ = 0 before it).
    np.testing.assert_allclose(fresh[0].error_proprio, 0.0, atol=1e-9)
    assert fresh[0].t < 0.1


#: Both arms in front, in both eyes' views (deg over the seed's pose; the head looks ahead).
TWO_ARMS_POSE_DEG = {
    "torso/torso_yaw": 0.0,
    "head/neck_yaw": 0.0,
    "right_arm/shoulder_yaw": 30.0,
    "right_arm/elbow": 70.0,
    "left_arm/shoulder_pitch": -25.0,
    "left_arm/shoulder_roll": 22.14,
    "left_arm/shoulder_yaw": 30.0,
    "left_arm/elbow": 70.0,
    "left_arm/wrist_prosup": 45.0,
}
#: Where each hand goes (root frame, m): about 3 cm out and forward of where it starts.
TWO_ARMS_TARGETS = {"right": np.array([-0.30, 0.08, 0.08]), "left": np.array([-0.30, -0.08, 0.08])}
#: The left arm's belief leaves out the torso (the right arm's), as experiments/moving.py does.
LEFT_BELIEF = 'joints=["shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow"]'


def test_the_left_arm_reaches_as_a_second_instance_beside_the_right(stack):
    """Two arm controllers at once: the right one with the torso, the left one without."""
    pose = [f"--joint={jid}={deg}" for jid, deg in TWO_ARMS_POSE_DEG.items()]
    stack.start("sim", ["sim", *pose, "--object", "-0.5", "0.0", "0.4"])  # the object aside
    stack.wait_alive("sim")
    bus = stack.bus()
    watch = Watch()
    hands = {"right": keys.VISION_HAND, "left": keys.VISION_HAND_LEFT}
    for arm in hands:
        watch.listen(bus, keys.belief(f"arm_{arm}"), Belief)
        watch.listen(bus, hands[arm], Observation)
    watch.listen(bus, keys.world_truth(ROBOT), WorldTruth)
    stack.start("vision", ["vision"])
    stack.start("arm_right", ["arm", "--name", "arm_right", "--attractor", "target"])
    left = ["arm", "--arm", "left", "--name", "arm_left", "--attractor", "target"]
    stack.start("arm_left", [*left, "--set", LEFT_BELIEF])
    for name in ("vision", "arm_right", "arm_left"):
        stack.wait_alive(name, timeout=90.0)
    watch.wait_sim(watch.sim_time() + 0.2, 30.0)
    start = watch.sim_time()
    for arm, point in TWO_ARMS_TARGETS.items():
        hand = [o for o in watch.get(hands[arm]) if o.xyz is not None]
        assert hand, f"the {arm} hand is not seen in stereo at the start"
        assert np.linalg.norm(np.array(hand[-1].xyz) - point) > 0.02  # a real move
        target = Target(t=start, seq=1, space="3d", position=point.tolist())
        while not any(b.attractor == target.position for b in watch.get(keys.belief(f"arm_{arm}"))):
            bus.publish(keys.target(f"arm_{arm}"), target)
            time.sleep(0.2)
            assert watch.sim_time() < start + 10.0, f"the {arm} arm never took its target"

    def errors(arm: str) -> list[tuple[float, float]]:
        point = TWO_ARMS_TARGETS[arm]
        return [
            (o.t, float(np.linalg.norm(np.array(o.xyz) - point)))
            for o in watch.get(hands[arm])
            if o.xyz is not None and o.t >= start
        ]

    def settled(arm: str) -> bool:
        now = watch.sim_time()
        recent = [e for t, e in errors(arm) if t > now - 0.5]
        return len(recent) > 5 and np.median(recent) < 0.005

    deadline = time.monotonic() + 60.0
    while not all(settled(arm) for arm in hands):
        assert watch.sim_time() < start + 15.0, {
            arm: round(1000 * min(e for _, e in errors(arm)), 2) for arm in hands
        }
        assert time.monotonic() < deadline, "sim time too slow"
        time.sleep(0.2)
    reached = {arm: next(t for t, e in errors(arm) if e < 0.005) - start for arm in hands}
    print(
        "\nstereo-seen hands within 5 mm of their targets after "
        + ", ".join(f"{arm} {t:.2f} s" for arm, t in reached.items())
        + " of sim time"
    )
    # Each controller commanded its own joints only: the torso obeyed the right arm alone.
    info = bus.call(keys.part_rpc(ROBOT, "torso"), encode_request("info"), timeout=5.0)
    assert {source for _, source in info["obeyed_log"]} == {"arm_right"}
    info = bus.call(keys.part_rpc(ROBOT, "left_arm"), encode_request("info"), timeout=5.0)
    assert {source for _, source in info["obeyed_log"]} == {"arm_left"}
    assert watch.get(keys.belief("arm_left"))[-1].joints[0] == "left_arm/shoulder_pitch"
