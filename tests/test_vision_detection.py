"""Blob detection: synthetic images for the selection rules, OpenCV for the distortion step."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from components.vision.detection import (
    AUTHORS_HAND,
    SIM_HAND,
    SIM_OBJECT,
    HsvRange,
    TargetColour,
    detect,
    detect_all,
    is_whole,
    largest_blob,
    search_rows,
    to_hsv,
)
from components.vision.observe import camera_of, ideal_pixel
from kinematics.camera import ICUB_SIM_CAMERA
from protocols.codec import ProtocolError
from protocols.messages import Image
from robot_sim import mjcf

GREY = (140, 140, 140)
YELLOW = tuple(round(255 * c) for c in mjcf.MARKER_RGBA[:3])
BLUE = tuple(round(255 * c) for c in mjcf.OBJECT_RGBA[:3])


def canvas(width: int = 320, height: int = 240) -> np.ndarray:
    return np.full((height, width, 3), GREY, np.uint8)


def disc(rgb: np.ndarray, centre: tuple[float, float], radius: float, colour) -> None:
    """An anti-aliased disc centred at (u, v) in the detector's pixel convention."""
    shift = 4  # sub-pixel: coordinates in 1/16 px
    at = tuple(round((c - 0.5) * 2**shift) for c in centre)
    cv2.circle(rgb, at, round(radius * 2**shift), colour, -1, cv2.LINE_AA, shift)


def test_centroid_is_sub_pixel_in_the_pinhole_convention():
    for centre in ((100.25, 80.75), (200.5, 150.1), (33.9, 200.4)):
        rgb = canvas()
        disc(rgb, centre, 9.0, YELLOW)
        blob = detect(to_hsv(rgb), SIM_HAND)
        assert blob is not None and not blob.clipped
        assert np.hypot(blob.u - centre[0], blob.v - centre[1]) < 0.05
        assert blob.radius == pytest.approx(9.0, abs=0.75)  # AA edge pixels count


def test_the_largest_blob_wins_whatever_the_contour_order():
    for big, small in (((80.0, 60.0), (240.0, 180.0)), ((240.0, 180.0), (80.0, 60.0))):
        rgb = canvas()
        disc(rgb, big, 10.0, YELLOW)
        disc(rgb, small, 6.0, YELLOW)
        blob = detect(to_hsv(rgb), SIM_HAND)
        assert (blob.u, blob.v) == pytest.approx(big, abs=0.05)


def test_blobs_below_the_minimum_area_and_other_colours_are_not_seen():
    rgb = canvas()
    rgb[100:102, 100:103] = YELLOW  # a speck, under 12 px²
    disc(rgb, (200.0, 100.0), 10.0, BLUE)
    hsv = to_hsv(rgb)
    assert detect(hsv, SIM_HAND) is None
    blob = detect(hsv, SIM_OBJECT)
    assert (blob.u, blob.v) == pytest.approx((200.0, 100.0), abs=0.05)


def test_a_highlight_or_thin_occluder_inside_the_blob_does_not_pull_the_centroid():
    rgb = canvas()
    disc(rgb, (150.0, 120.0), 12.0, BLUE)
    disc(rgb, (146.0, 116.0), 3.0, (255, 255, 255))  # specular highlight
    blob = detect(to_hsv(rgb), SIM_OBJECT)
    assert (blob.u, blob.v) == pytest.approx((150.0, 120.0), abs=0.05)


def test_a_blob_on_the_border_is_clipped():
    rgb = canvas()
    disc(rgb, (5.0, 120.0), 10.0, YELLOW)
    blob = detect(to_hsv(rgb), SIM_HAND)
    assert blob is not None and blob.clipped
    assert largest_blob(np.zeros((240, 320), np.uint8), 12.0) is None


def test_a_ball_partly_hidden_is_not_whole():
    """A disc with a grey link across a quarter of it: its fill drops below 0.75."""
    rgb = canvas()
    disc(rgb, (160.0, 120.0), 12.0, BLUE)
    hsv = to_hsv(rgb)
    whole = detect(hsv, SIM_OBJECT)
    assert whole.fill > 0.9 and is_whole(whole, SIM_OBJECT)
    rgb[:, 166:] = GREY  # the right quarter of the disc hidden
    hidden = detect(to_hsv(rgb), SIM_OBJECT)
    assert hidden is not None and not hidden.clipped
    assert hidden.fill < 0.75 and not is_whole(hidden, SIM_OBJECT)
    not_a_ball = replace(SIM_OBJECT, ball=False)
    assert is_whole(hidden, not_a_ball)


def test_a_ball_a_tenth_hidden_fills_its_circle_but_its_centroid_is_off():
    """A link's edge 0.69 r from the centre hides a tenth of the disc: the fill stays above
    0.75, but the centroid moves ~1 px from the centre of the hull's ellipse (the offset)."""
    rgb = canvas()
    disc(rgb, (160.0, 120.0), 12.0, BLUE)
    whole = detect(to_hsv(rgb), SIM_OBJECT)
    assert whole.offset < 0.1
    rgb[:, 168:] = GREY
    hidden = detect(to_hsv(rgb), SIM_OBJECT)
    assert hidden.fill > 0.75 and not hidden.clipped
    assert 0.6 < 160.0 - hidden.u < 1.5  # the centroid's bias
    assert hidden.offset > 0.5 and not is_whole(hidden, SIM_OBJECT)


def test_the_authors_thresholds_lose_the_shaded_side():
    """A marker lit from above, its lower half darker (V ≈ 110): the authors' V ≥ 144 keeps the
    upper half only; the simulator defaults keep the whole disc."""
    rgb = canvas()
    disc(rgb, (160.0, 120.0), 10.0, YELLOW)
    lower = np.zeros(rgb.shape[:2], bool)
    lower[120:, :] = True
    shaded = lower & np.all(rgb == YELLOW, axis=2)
    rgb[shaded] = (rgb[shaded] * 0.45).astype(np.uint8)
    hsv = to_hsv(rgb)
    assert detect(hsv, SIM_HAND).v == pytest.approx(120.0, abs=0.3)
    assert detect(hsv, AUTHORS_HAND).v < 117.0


def test_the_searched_rows_meet_every_kernel():
    """Every three consecutive rows hold a searched one, and so do the top two and the bottom
    two (a kernel centred on the border row has pixels in those two only)."""
    for height in range(1, 30):
        searched = set(range(height)[search_rows(height)])
        for top in range(max(height - 2, 1)):
            assert searched & set(range(top, min(top + 3, height))), (height, top)
        assert searched & {0, 1} and searched & {height - 2, height - 1}, height


#: A red target whose hue wraps around 0 (two ranges, united).
RED = TargetColour(
    "red", (HsvRange((0, 100, 50), (8, 255, 255)), HsvRange((170, 100, 50), (179, 255, 255)))
)
#: Every blob counts, specks included.
ANY_SIZE = TargetColour("any size", SIM_HAND.ranges, min_area=0.0)


def test_the_windowed_search_finds_exactly_the_full_image_blobs():
    """Specks, lines and clumps in the targets' colours (and shades outside them) scattered
    over small images of every size, against the border too: :func:`detect_all` gives the
    blobs of the full-image pipeline, bit for bit. OpenCV's ellipse fit perturbs degenerate
    point sets with its random generator, seeded alike for both."""
    rng = np.random.default_rng(0)
    colours = [YELLOW, BLUE, (230, 30, 20), (200, 20, 120), (120, 110, 40)]
    targets = [SIM_HAND, SIM_OBJECT, RED, ANY_SIZE]
    found = 0
    for trial in range(1500):
        height, width = (int(n) for n in rng.integers(1, 48, size=2))
        rgb = np.full((height, width, 3), GREY, np.uint8)
        for _ in range(rng.integers(0, 7)):
            size = int(rng.integers(1, 10))
            ys, xs = np.nonzero(rng.random((size, size)) < rng.uniform(0.3, 1.0))
            ys, xs = ys + rng.integers(-4, height), xs + rng.integers(-4, width)
            inside = (ys >= 0) & (ys < height) & (xs >= 0) & (xs < width)
            rgb[ys[inside], xs[inside]] = colours[rng.integers(len(colours))]
        hsv = to_hsv(rgb)
        cv2.setRNGSeed(trial)
        expected = [detect(hsv, target) for target in targets]
        cv2.setRNGSeed(trial)
        assert detect_all(rgb, targets) == expected, (trial, height, width)
        found += sum(blob is not None for blob in expected)
    assert found > 900
    assert detect_all(canvas(), []) == []


def test_hsv_ranges_parse_and_reject_nonsense():
    assert HsvRange.parse("15,101,144:34,231,255") == HsvRange((15, 101, 144), (34, 231, 255))
    for text in ("15,101:34,231,255", "a,b,c:1,2,3", "200,0,0:210,255,255", "30,0,0:20,255,255"):
        with pytest.raises(ValueError, match="HSV"):
            HsvRange.parse(text)


def _image(K: list[float], D: list[float] | None = None) -> Image:
    return Image(
        t=0.0,
        seq=0,
        frame_id="left",
        width=320,
        height=240,
        encoding="rgb8",
        data=bytes(320 * 240 * 3),
        K=K,
        D=D,
    )


def test_distorted_centroids_are_moved_to_the_ideal_pinhole_pixel():
    """Distort known ideal pixels with OpenCV's own model; ideal_pixel must undo it."""
    K = [219.057, 0.0, 174.742, 0.0, 219.028, 102.874, 0.0, 0.0, 1.0]  # the real left eye
    D = [-0.374173, 0.205428, 0.0, 0.0]
    image = _image(K, D)
    camera = camera_of(image)
    rng = np.random.default_rng(0)
    for _ in range(20):
        ray = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), 1.0])
        ideal = camera.matrix @ ray
        seen, _ = cv2.projectPoints(ray[None], np.zeros(3), np.zeros(3), camera.matrix, np.array(D))
        u, v = ideal_pixel(image, camera, *seen[0, 0])
        assert np.hypot(u - ideal[0], v - ideal[1]) < 1e-3
    undistorted = _image(K)
    assert ideal_pixel(undistorted, camera, 10.0, 20.0) == (10.0, 20.0)


def test_intrinsics_that_are_not_a_pinhole_are_refused():
    good = ICUB_SIM_CAMERA.matrix.flatten().tolist()
    assert camera_of(_image(good)).fx == pytest.approx(257.34, abs=0.01)
    skewed = [good[0], 0.5, *good[2:]]
    tiny = [1e-300, *good[1:4], 1e-300, *good[5:]]  # its fx·fy underflows to 0
    for bad in ([0.0, *good[1:]], skewed, [*good[:6], 0.0, 1.0, 1.0], [*good[:8], 2.0], tiny):
        with pytest.raises(ProtocolError, match="K"):
            camera_of(_image(bad))
