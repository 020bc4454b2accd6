"""The live view's mapping (message → drawings), its inbox and its pipeline, without a bus."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from components.records.reader import Recording
from components.viewer.inbox import Delivery, Inbox
from components.viewer.process import Pipeline, SceneView, decode, show_record
from components.viewer.scene import (
    Erase,
    Note,
    Picture,
    Points,
    Scene,
    Series,
    Strips,
    liveliness,
)
from kinematics import nominal_model
from protocols import keys
from protocols.bus import Rejections
from protocols.codec import Message
from protocols.joints import PARTS
from protocols.messages import Belief, ExperimentEvent, JointCommand, JointState
from tests.analysis_records import OBJECT, Reach


def drawn(frames, kind=None) -> dict:
    """path → the last drawing at it (of ``kind``)."""
    out = {}
    for frame in frames:
        for d in frame.drawings:
            if kind is None or isinstance(d, kind):
                out[d.path] = d
    return out


def run(scene: Scene, messages) -> list:
    return [scene.draw(key, message, wall=t) for t, key, message in messages]


def test_the_links_are_the_chains_at_the_encoders_against_the_reference_table():
    """All joints 0 (v1, torso 0): right palm at (−0.0108, 0.0941, −0.1768), left palm
    mirrored, the eyes at (−0.0628, ±0.034, 0.3408) (the same table as the Foxglove export's)."""
    scene = Scene()
    frames = []
    for part, names in PARTS.items():
        state = JointState(0.0, 0, list(names), [0.0] * len(names), [0.0] * len(names))
        frames.append(scene.draw(keys.state("icubSim", part), state, wall=0.0))
    links = drawn(frames, Strips)["scene/links"]
    right, left, left_eye, right_eye = (strip[-1] for strip in links.strips)
    np.testing.assert_allclose(right, [-0.0108, 0.0941, -0.1768], atol=1e-4)
    np.testing.assert_allclose(left, [-0.0108, -0.0941, -0.1768], atol=1e-4)
    np.testing.assert_allclose(left_eye, [-0.0628, -0.034, 0.3408], atol=1e-4)
    np.testing.assert_allclose(right_eye, [-0.0628, 0.034, 0.3408], atol=1e-4)


def test_a_prediction_at_the_encoders_is_drawn_where_vision_sees_the_marker():
    """With μ = q, g_v(μ) projected into each eye lands on the (perfect) detection of the
    same instant (0.6 s: a tick of the beliefs at 50 Hz and of the images at 30 Hz)."""
    reach = Reach(belief_offset_deg=0.0, pixels=True)
    scene = Scene()
    frames = run(scene, [m for m in reach.messages() if m[0] <= 0.6 + 1e-9])
    marks = drawn(frames, Points)
    for eye in ("left", "right"):
        seen = marks[f"eyes/{eye}/seen/hand"].positions[0]
        predicted = marks[f"eyes/{eye}/predicted/reach"].positions[0]
        np.testing.assert_allclose(predicted, seen, atol=1e-6)  # px
        target = marks[f"eyes/{eye}/target/reach"].positions[0]
        np.testing.assert_allclose(target, marks[f"eyes/{eye}/seen/object"].positions[0], atol=1e-6)
    np.testing.assert_allclose(marks["scene/target/reach"].positions[0], OBJECT)
    pixels = drawn(frames, Picture)
    assert pixels["eyes/left/image"].pixels.shape == (240, 320, 3)
    assert marks["eyes/left/predicted/reach2d"].positions.shape == (1, 2)  # a 2-D belief
    assert isinstance(drawn(frames)["eyes/right/predicted/reach2d"], Erase)  # left eye only


def test_every_number_of_a_belief_is_plotted_also_fields_it_gains():
    """A Belief that carries more (learned precisions, faults: issue #16) shows them too."""

    @dataclasses.dataclass(frozen=True)
    class Learned(Belief):
        sigma_proprio: float | None = None
        sigma_visual: float | None = None
        faults: list[str] | None = None

    scene = Scene()
    joints = ["right_arm/elbow", "torso/torso_yaw"]
    frames = []
    for i, faults in enumerate((["vision"], ["vision"], [])):
        belief = Learned(
            t=0.02 * i,
            seq=i,
            controller="arm",
            space="3d",
            joints=joints,
            mu=[0.1, 0.2],
            mu_dot=[0.0, 0.0],
            action=[0.0, 0.0],
            encoders=[0.15, 0.25],
            free_energy=1.5,
            error_proprio=[0.05, 0.05],
            error_dynamics=[0.0, 0.0],
            error_visual=[0.01, -0.02, 0.0],
            hand_predicted=[-0.3, 0.1, 0.1],
            sigma_proprio=0.5,
            sigma_visual=0.002,
            faults=faults,
        )
        frames.append(scene.draw(keys.belief("arm"), belief, wall=0.0))
    series = drawn(frames, Series)
    assert series["plots/free_energy/arm"].values == (1.5,)
    assert series["plots/sigma_proprio/arm"].values == (0.5,)
    assert series["plots/sigma_visual/arm"].values == (0.002,)
    assert series["plots/errors/arm/error_visual"].names == ("x", "y", "z")
    assert series["plots/errors/arm/error_proprio"].names == tuple(joints)
    assert series["plots/joints/arm/right_arm/elbow"].values == (0.1, 0.15)  # μ, encoder
    notes = [d.text for f in frames for d in f.drawings if isinstance(d, Note)]
    assert notes == ["faults: vision", "faults: none"]  # on change only


def test_unseen_targets_are_erased_and_events_are_noted():
    scene = Scene()
    reach = Reach(duration=0.1)
    messages = [(t, k, m) for t, k, m in reach.messages() if k == keys.VISION_HAND]
    unseen = dataclasses.replace(
        messages[0][2], left=dataclasses.replace(messages[0][2].left, visible=False), xyz=None
    )
    frame = scene.draw(keys.VISION_HAND, unseen, wall=0.0)
    by_path = {d.path: d for d in frame.drawings}
    assert isinstance(by_path["eyes/left/seen/hand"], Erase)
    assert isinstance(by_path["eyes/right/seen/hand"], Points)
    assert isinstance(by_path["scene/seen/hand"], Erase)

    def command(t: float, source: str) -> JointCommand:
        return JointCommand(t, 0, source, "velocity", ["elbow"], [0.0])

    notes = []
    for t, source in ((1.0, "arm_ai"), (1.02, "arm_ai"), (1.04, "arm_ik")):
        key = keys.command("icubSim", "right_arm", source)
        notes += scene.draw(key, command(t, source), wall=t).drawings
    assert notes == [Note("events/swaps", "right_arm: commands from arm_ik (was arm_ai)")]
    back = scene.draw(keys.command("icubSim", "right_arm", "arm_ik"), command(0.0, "arm_ik"), 2)
    assert back.drawings[0] == Note("events/clock", "sim time went back to 0.00 s (restart)")
    assert liveliness("sim", False) == Note("events/components", "sim gone")

    @dataclasses.dataclass(frozen=True)
    class SensorFault(Message):  # what issue #16 adds: shown as an event without a case
        t: float
        seq: int
        sensor: str

    (note,) = scene.draw("icubSim/world/faults", SensorFault(3.0, 7, "left_eye"), 3).drawings
    assert note == Note("events/icubSim/world/faults", "SensorFault: seq=7, sensor=left_eye")


def test_an_experiment_s_targets_become_its_vertices_once_each():
    scene = Scene()
    vertices = [[-0.3, 0.1, 0.1], [-0.3, 0.2, 0.1], [-0.3, 0.1, 0.1]]
    for i, target in enumerate(vertices):
        event = ExperimentEvent(i, i, "prism", "trial_start", i, "ik", "3d", target)
        frame = scene.draw(keys.experiment_events("prism"), event, wall=0.0)
    points = drawn([frame], Points)["scene/experiment/prism/vertices"]
    np.testing.assert_allclose(points.positions, vertices[:2])
    assert frame.drawings[0].text == "prism trial_start trial 2 (ik) at -0.300, 0.100, 0.100"


def test_the_real_time_factor_is_sim_seconds_per_wall_second():
    scene = Scene(model=nominal_model())
    names = list(PARTS["torso"])
    rtf = []
    for i in range(300):  # 3 s of sim time in 6 s of wall time
        state = JointState(i / 100, i, names, [0.0] * 3, [0.0] * 3)
        frame = scene.draw(keys.state("icubSim", "torso"), state, wall=100.0 + i / 50)
        rtf += [d.values[0] for d in frame.drawings if d.path == "plots/rtf"]
    assert len(rtf) == 5 and rtf == pytest.approx([0.5] * 5)


def test_the_inbox_keeps_the_latest_image_and_queues_the_rest_up_to_its_capacity():
    inbox = Inbox(lambda key: "/cam/" in key, capacity=3)
    for i in range(5):
        inbox.put(Delivery("icubSim/cam/left", bytes([i]), float(i)))
        inbox.put(Delivery("icubSim/torso/state", bytes([i]), float(i)))
    taken = inbox.take(0.0)  # the small messages first
    assert [(d.key, d.payload[0]) for d in taken] == [
        ("icubSim/torso/state", 2),
        ("icubSim/torso/state", 3),
        ("icubSim/torso/state", 4),
    ]
    inbox.put(Delivery("icubSim/cam/left", bytes([5]), 5.0))
    assert [(d.key, d.payload[0]) for d in inbox.take(0.0)] == [("icubSim/cam/left", 5)]
    assert inbox.dropped == {"icubSim/cam/left": 5, "icubSim/torso/state": 2}
    assert inbox.take(0.01) == []


def test_a_malformed_message_is_counted_and_skipped_never_shown():
    shown = []
    rejections = Rejections()
    pipeline = Pipeline(SceneView(shown.append), rejections)
    reach = Reach(duration=0.02)
    good = next(m for _t, k, m in reach.messages() if k == keys.belief("reach"))
    bad = [b"\x00garbage", b"\x81\xa1v\x01", good.encode()[:-3], bytes(50)]
    for payload in bad:
        pipeline.deliver(Delivery(keys.belief("reach"), payload, 0.0))
    pipeline.deliver(Delivery("icubSim/clock/tick", b"not ours", 0.0))  # no message type
    assert shown == [] and rejections.counts == {keys.belief("reach"): len(bad)}
    assert pipeline.deliver(Delivery(keys.belief("reach"), good.encode(), 0.0)) == good
    assert len(shown) == 1 and decode("some/other/key", b"") is None


def test_a_truncated_record_is_shown_up_to_where_it_ends_with_a_note(tmp_path):
    record = tmp_path / "killed.mcap"
    counts = Reach().write(record, close=False)
    shown = []
    view = SceneView(shown.append)
    pipeline = show_record(Recording(record), view)
    assert 0 < pipeline.shown < sum(counts.values())
    note = shown[-1].drawings[0]
    assert note.path == "events/record" and "cut short" in note.text
    assert math.isclose(shown[-1].t, view.scene.last_t)
