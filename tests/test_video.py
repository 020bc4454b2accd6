"""The video overlay (what is drawn where) and ``aicub video`` files, on exact records."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from components.analysis import video
from components.analysis.overlay import COLOURS, Mark, draw, marks_at
from components.analysis.series import load_run
from components.recorder.writer import RecordWriter
from kinematics.camera import ICUB_SIM_CAMERA
from protocols import keys
from tests.analysis_records import GREY, MODEL, OBJECT, T0, Reach

STILL = Reach(elbow_deg_per_s=0.0, shoulder_roll_deg_per_s=0.0, belief_offset_deg=0.0)


@pytest.fixture(scope="module")
def still(tmp_path_factory):
    path = tmp_path_factory.mktemp("still") / "still.mcap"
    STILL.write(path)
    return path


@pytest.fixture(scope="module")
def moving(tmp_path_factory):
    path = tmp_path_factory.mktemp("moving") / "moving.mcap"
    Reach(pixels=True).write(path)
    return path


def by_kind(marks: list[Mark]) -> dict[tuple[str, str], Mark]:
    return {(m.kind, m.label): m for m in marks}


def test_the_prediction_lands_where_the_reference_sees_the_marker(still):
    """At the seed's start pose the nominal marker (−0.3256, 0.1005, 0.0506) is seen at
    (165.5, 122.2) px in the left image and (114.4, 122.2) px in the right one (reference
    table); a belief equal to the encoders predicts exactly that hand."""
    run = load_run(still)
    np.testing.assert_allclose(
        run.beliefs["reach"].hand_predicted[0], (-0.3256, 0.1005, 0.0506), atol=1e-4
    )
    for eye, (u, v) in (("left", (165.5, 122.2)), ("right", (114.4, 122.2))):
        marks = by_kind(marks_at(run, eye, 0.1, ICUB_SIM_CAMERA, MODEL))
        prediction = marks["prediction", "reach"]
        assert (prediction.u, prediction.v) == pytest.approx((u, v), abs=0.1)
        hand = marks["hand", keys.VISION_HAND]  # perfect vision: on the prediction
        assert (hand.u, hand.v, hand.radius) == pytest.approx((u, v, 6.0), abs=0.1)
        target = marks["target", "reach"]
        expect = MODEL.pixel(eye, ICUB_SIM_CAMERA, STILL.q(0.1), OBJECT)
        assert (target.u, target.v) == pytest.approx(tuple(expect), abs=1e-9)


def test_marks_follow_the_image_time(moving):
    run = load_run(moving)
    reach = Reach(pixels=True)
    t = 10 / 30  # an image time: observations exist, beliefs at 0.32 s (last before it)
    marks = by_kind(marks_at(run, "left", t, ICUB_SIM_CAMERA, MODEL))
    hand = MODEL.pixel("left", ICUB_SIM_CAMERA, reach.q(t), reach.hands(t)[1])
    assert (marks["hand", keys.VISION_HAND].u, marks["hand", keys.VISION_HAND].v) == pytest.approx(
        tuple(hand), abs=1e-9
    )
    q_head = run.encoders_at(t, parts=("torso", "head"))
    predicted = MODEL.pixel("left", ICUB_SIM_CAMERA, q_head, reach.hands(0.32)[0])
    got = marks["prediction", "reach"]
    assert (got.u, got.v) == pytest.approx(tuple(predicted), abs=1e-9)
    # The 2-D controller's prediction is a left pixel already, and absent from the right eye.
    pixel = run.beliefs["reach2d"].hand_predicted[16]
    assert (marks["prediction", "reach2d"].u, marks["prediction", "reach2d"].v) == tuple(pixel)
    right = by_kind(marks_at(run, "right", t, ICUB_SIM_CAMERA, MODEL))
    assert ("prediction", "reach2d") not in right and ("prediction", "reach") in right
    # Between images no observation is drawn; after the run no belief is either.
    between = by_kind(marks_at(run, "left", t + 1 / 60, ICUB_SIM_CAMERA, MODEL))
    assert not any(kind in ("hand", "object") for kind, _ in between)
    assert marks_at(run, "left", 5.0, ICUB_SIM_CAMERA, MODEL) == []


def test_a_controller_without_beliefs_shows_its_last_target(tmp_path):
    """The IK baseline publishes targets, no Belief: its target is drawn from the Target."""
    path = tmp_path / "ik.mcap"
    writer = RecordWriter(path)
    for n, (t, key, message) in enumerate(STILL.messages()):
        if not key.endswith("/belief"):
            writer.write(key, T0 + round(t * 1e9) + n, message.encode())
    writer.close()
    run = load_run(path)
    assert not run.beliefs and "reach" in run.targets
    marks = by_kind(marks_at(run, "right", 0.5, ICUB_SIM_CAMERA, MODEL))
    expect = MODEL.pixel("right", ICUB_SIM_CAMERA, STILL.q(0.5), OBJECT)
    assert (marks["target", "reach"].u, marks["target", "reach"].v) == pytest.approx(tuple(expect))
    assert ("prediction", "reach") not in marks


def test_draw_paints_each_mark_in_its_colour_at_its_scaled_pixel():
    image = np.full((240, 320, 3), GREY, np.uint8)
    marks = [
        Mark("hand", "vision/hand", 100.0, 60.0, 10.0),
        Mark("prediction", "reach", 200.0, 150.0),
        Mark("target", "reach", 40.0, 200.0),
    ]
    out = draw(image, marks, "left  t = 0.000 s", scale=2)
    assert out.shape == (480, 640, 3)
    assert tuple(out[2 * 60, 2 * 100 + 20]) == COLOURS["hand"]  # on the circle, r = 20 px
    assert tuple(out[2 * 60, 2 * 100]) == (GREY,) * 3  # its centre untouched
    assert tuple(out[2 * 150, 2 * 200]) == COLOURS["prediction"]  # the cross's centre
    assert tuple(out[2 * 200, 2 * 40 - 7]) == COLOURS["target"]  # the diamond's left corner
    assert tuple(out[400, 600]) == (GREY,) * 3


def frames(path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, picture = capture.read()
        if not ok:
            break
        out.append(picture)
    capture.release()
    return out


def test_aicub_video_writes_one_frame_per_image_with_the_marks(still, tmp_path, capsys):
    out = tmp_path / "left.mp4"
    assert video.main([str(still), "-o", str(out)]) == 0
    assert "30 frames, 640×502, mp4v" in capsys.readouterr().out
    pictures = frames(out)
    assert len(pictures) == 30
    picture = pictures[5].astype(int)
    assert picture.shape == (502, 640, 3)
    b, g, r = picture[round(2 * 122.2), round(2 * 165.5)]  # the red cross of g_v(μ)
    assert r > 150 and g < 100 and b < 100
    assert np.abs(picture[400, 40] - GREY).max() < 8  # plain grey away from the marks
    both = tmp_path / "both.mp4"
    assert video.main([str(still), "-o", str(both), "--both", "--scale", "1"]) == 0
    pictures = frames(both)
    assert len(pictures) == 30 and pictures[0].shape == (262, 640, 3)
    b, g, r = pictures[5][122, 320 + 114].astype(int)  # right eye: right half
    assert r > 150 and g < 100 and b < 100


def test_only_the_robot_cameras_make_frames(tmp_path):
    """The vision service's annotated copies (vision/debug/cam/*) are not camera images."""
    path = tmp_path / "debug.mcap"
    replace(STILL, debug_images=True).write(path)
    pictures = frames(video.write_video([path], tmp_path / "v.mp4", both=True).path)
    assert len(pictures) == 30
    assert np.abs(pictures[3][400, 40].astype(int) - GREY).max() < 8  # grey, not white


def test_a_changed_run_changes_the_video(still, moving, tmp_path):
    first = frames(video.write_video([still], tmp_path / "a.mp4").path)
    again = frames(video.write_video([still], tmp_path / "b.mp4").path)
    other = frames(video.write_video([moving], tmp_path / "c.mp4").path)
    assert all(np.array_equal(x, y) for x, y in zip(first, again, strict=True))
    assert np.abs(first[-1].astype(int) - other[-1].astype(int)).max() > 100


def test_unwritable_container_falls_back_to_avi_and_says_so(still, tmp_path, capsys):
    assert video.main([str(still), "-o", str(tmp_path / "clip.xyz"), "--scale", "1"]) == 0
    captured = capsys.readouterr()
    assert "cannot write .xyz" in captured.err and "clip.avi (MJPG) instead" in captured.err
    assert len(frames(tmp_path / "clip.avi")) == 30


def test_a_record_without_images_is_a_clear_error(tmp_path, capsys):
    path = tmp_path / "blind.mcap"
    Reach(duration=0.2, images=False).write(path)
    assert video.main([str(path), "-o", str(tmp_path / "x.mp4")]) == 1
    assert "no left eye images in the record" in capsys.readouterr().err
