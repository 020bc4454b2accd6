"""The page's state at a sim time (record mode's scrubbing, a live page's memory), and the
drawings as the page reads them, without a server."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from components.viewer.scene import Erase, Note, Picture, Points, Series, Strips
from components.viewer.timeline import Jpeg, Timeline
from components.viewer.web import drawing_json, jpeg, state_messages

HAND = "eyes/left/seen/hand"


def point(x: float) -> Points:
    return Points(HAND, np.array([[x, 2.0]]), 6.0, (0, 200, 0))


def timeline() -> Timeline:
    """Hand seen at 1, 2, erased at 3, seen at 5; F every 0.5 s from 0 to 10; an image at 0
    and 4; events at 1 and 6; a restart's late frame at 2.5 added last."""
    line = Timeline(window=2.0)
    for i in range(21):
        line.add(i / 2, [Series("plots/free_energy/arm", (float(i),), ("F",))])
    line.add(0.0, [Jpeg("eyes/left/image", b"first"), Note("events/reach", "trial 0")])
    line.add(1.0, [point(1.0)])
    line.add(2.0, [point(2.0)])
    line.add(3.0, [Erase(HAND)])
    line.add(4.0, [Jpeg("eyes/left/image", b"second")])
    line.add(5.0, [point(5.0), Strips("scene/links", (np.zeros((2, 3)),), (1, 2, 3))])
    line.add(6.0, [Note("events/swaps", "right_arm: ik")])
    line.add(2.5, [Note("events/clock", "back")])
    return line


def test_the_state_at_a_time_is_each_path_s_latest_drawing_at_or_before_it():
    line = timeline()
    at = line.state_at(2.5)
    assert at.items[HAND][0] == 2.0 and at.items[HAND][1].positions[0, 0] == 2.0
    assert at.pictures["eyes/left/image"] == (0.0, Jpeg("eyes/left/image", b"first"))
    assert "scene/links" not in at.items
    assert [e.text for e in at.events] == ["trial 0", "back"]  # kept in time order
    names, samples = at.series["plots/free_energy/arm"]
    assert names == ("F",)
    assert [s.t for s in samples] == [1.0, 1.5, 2.0, 2.5]  # the window (0.5, 2.5]
    assert [s.values for s in samples] == [(2.0,), (3.0,), (4.0,), (5.0,)]


def test_an_erased_path_is_not_shown_until_drawn_again_and_nothing_before_the_start():
    line = timeline()
    assert HAND not in line.state_at(3.0).items and HAND not in line.state_at(4.9).items
    assert line.state_at(5.0).items[HAND][0] == 5.0
    assert line.state_at(4.0).pictures["eyes/left/image"][1].data == b"second"
    empty = line.state_at(-1.0)
    assert (empty.items, empty.pictures, empty.series, empty.events) == ({}, {}, {}, [])
    assert (line.start, line.end) == (0.0, 10.0)
    assert len(line.state_at(math.inf).events) == 3


def test_a_live_timeline_forgets_only_what_no_later_state_shows():
    line = timeline()
    later = [line.state_at(t) for t in (6.0, 8.0, 10.0)]
    line.forget_before(6.0)
    assert [line.state_at(t) for t in (6.0, 8.0, 10.0)] == later
    assert len(line.series["plots/free_energy/arm"].times) == 12  # (4, 10]: 4.5 … 10
    assert line.items[HAND].times == [5.0] and line.pictures["eyes/left/image"].times == [4.0]


def test_a_picture_is_kept_only_as_its_jpeg():
    with pytest.raises(TypeError, match="eyes/left/image"):
        Timeline().add(0.0, [Picture("eyes/left/image", np.zeros((2, 2, 3), np.uint8))])


def test_the_page_gets_json_and_each_eye_s_jpeg_after_a_header_line():
    pixels = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    image = jpeg(Picture("eyes/left/image", pixels))
    decoded = cv2.cvtColor(cv2.imdecode(np.frombuffer(image.data, np.uint8), 1), cv2.COLOR_BGR2RGB)
    assert decoded.shape == pixels.shape
    line = timeline()
    line.add(7.0, [image, Series("plots/rtf", (math.nan,), ("rtf",))])
    text, *images = state_messages(line.state_at(7.0))
    body = json.loads(text)  # strict JSON: NaN went as null
    assert body["series"]["plots/rtf"] == {"names": ["rtf"], "t": [7.0], "v": [[None]]}
    assert body["items"][0] == {**json.loads(json.dumps(drawing_json(point(5.0)))), "t": 5.0}
    header, _, data = images[0].partition(b"\n")
    assert json.loads(header) == {"path": "eyes/left/image", "t": 7.0} and data == image.data
