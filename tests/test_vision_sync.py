"""Pairing images by sim time and reading encoders at the image time (pure, no bus)."""

from __future__ import annotations

import numpy as np
import pytest

from components.history import JointHistory
from components.vision.sync import StereoPairer
from kinematics.camera import ICUB_SIM_CAMERA
from protocols.joints import PARTS
from protocols.messages import Image, JointState


def image(t: float, seq: int = 0, eye: str = "left") -> Image:
    cam = ICUB_SIM_CAMERA
    return Image(
        t=t,
        seq=seq,
        frame_id=eye,
        width=4,
        height=2,
        encoding="rgb8",
        data=bytes(4 * 2 * 3),
        K=cam.matrix.flatten().tolist(),
    )


def state(part: str, t: float, position: list[float], velocity: list[float]) -> JointState:
    return JointState(t=t, seq=0, names=list(PARTS[part]), position=position, velocity=velocity)


def test_pairs_images_of_the_same_time_whatever_the_order():
    pairer = StereoPairer()
    assert pairer.add("left", image(0.1, eye="left")) is None
    pair = pairer.add("right", image(0.1, eye="right"))
    assert pair is not None and pair.t == 0.1
    assert pair.left.frame_id == "left" and pair.right.frame_id == "right"
    # the right eye first this time, with a different seq counter
    assert pairer.add("right", image(0.2, seq=7, eye="right")) is None
    pair = pairer.add("left", image(0.2, seq=3, eye="left"))
    assert pair is not None and (pair.left.seq, pair.right.seq) == (3, 7)


def test_out_of_order_and_missing_images():
    pairer = StereoPairer()
    pairer.add("left", image(0.1))
    pairer.add("left", image(0.2))
    # the right image of 0.2 overtakes the one of 0.1
    pair = pairer.add("right", image(0.2, eye="right"))
    assert pair is not None and pair.t == 0.2
    assert pairer.unmatched == 1  # left 0.1 lost its chance
    # the late right image of 0.1 is stale now: no pair going back in time
    assert pairer.add("right", image(0.1, eye="right")) is None
    assert pairer.stale == 1
    # a right image never comes for 0.3: 0.4 still pairs
    pairer.add("left", image(0.3))
    pairer.add("left", image(0.4))
    pair = pairer.add("right", image(0.4, eye="right"))
    assert pair is not None and pair.t == 0.4
    assert pairer.unmatched == 2


def test_unmatched_images_are_bounded():
    pairer = StereoPairer(depth=4)
    for k in range(10):
        assert pairer.add("left", image(0.1 * k)) is None
    assert pairer.unmatched == 6
    assert pairer.add("right", image(0.9, eye="right")) is not None


def test_restart_of_the_simulation_starts_pairing_over():
    pairer = StereoPairer()
    pairer.add("left", image(50.0))
    assert pairer.add("right", image(50.0, eye="right")) is not None
    pairer.add("left", image(0.05))
    assert pairer.add("right", image(0.05, eye="right")) is not None


def test_monocular_uses_the_left_eye_alone():
    pairer = StereoPairer(monocular=True)
    assert pairer.add("right", image(0.1, eye="right")) is None
    pair = pairer.add("left", image(0.1))
    assert pair is not None and pair.right is None and pair.t == 0.1


def test_history_interpolates_between_the_states_around_the_image_time():
    history = JointHistory(["head"])
    n = len(PARTS["head"])
    for k in (2, 0, 1, 3):  # out of order
        t = 0.01 * k
        history.add("head", state("head", t, [10.0 * t] * n, [10.0] * n))
    q = history.at(0.0137)
    assert q is not None
    assert q["head/neck_pitch"] == pytest.approx(0.137, abs=1e-12)
    assert set(q) == {f"head/{j}" for j in PARTS["head"]}
    assert history.at(0.02)["head/eyes_version"] == pytest.approx(0.2)


def test_history_extrapolates_a_little_with_the_velocity():
    history = JointHistory(["torso"], max_extrapolation=0.05)
    history.add("torso", state("torso", 1.0, [0.5, 0.0, 0.0], [2.0, 0.0, 0.0]))
    assert history.at(1.03)["torso/torso_yaw"] == pytest.approx(0.56)
    assert history.at(0.98)["torso/torso_yaw"] == pytest.approx(0.46)
    assert history.at(1.06) is None
    assert history.at(0.9) is None


def test_history_needs_every_part_and_forgets_old_states():
    history = JointHistory(["torso", "head"], horizon=1.0)
    history.add("torso", state("torso", 0.0, [0.0] * 3, [0.0] * 3))
    assert history.at(0.0) is None  # no head state yet
    for k in range(300):
        t = 0.01 * k
        history.add("head", state("head", t, [t] * 6, [1.0] * 6))
        history.add("torso", state("torso", t, [t] * 3, [1.0] * 3))
    assert history.at(0.5) is None  # more than a second before the newest state
    assert history.at(2.5)["head/neck_yaw"] == pytest.approx(2.5)
    # a restart (time goes back by more than the horizon) starts a new history
    history.add("head", state("head", 0.0, [0.0] * 6, [0.0] * 6))
    history.add("torso", state("torso", 0.0, [0.0] * 3, [0.0] * 3))
    assert np.allclose(list(history.at(0.0).values()), 0.0)
