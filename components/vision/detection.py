"""Colour-blob detection of one target in one eye's image (pure OpenCV, no I/O).

Pipeline per target: RGB → HSV (OpenCV scale: H 0–179, S and V 0–255), ``inRange`` for each
of the target's ranges (a union, so that a red target can wrap the hue circle), a morphological
opening (removes specks) and closing (fills the specular highlight), the external contours,
the LARGEST one above ``min_area`` (the authors' code kept the last contour found, which is an
arbitrary blob when there are several: a bug not reproduced here), then the centroid from the
image moments of the filled contour and the radius of the disc of equal area.

Two figures tell a whole ball (a disc, or the mildly stretched ellipse of a ball seen off the
axis) from one partly hidden by an arm link or another target. The *fill*, the blob's area
over that of its smallest enclosing circle, drops when much is hidden (a quarter: fill ≈ 0.72;
whole balls ≥ 0.8 over the simulator sweeps). The *offset* catches the rest: the distance from
the centroid to the centre of the ellipse fitted (``cv2.fitEllipse``) to the vertices of the
blob's convex hull. A cut or a bite into the ball spans a single hull edge, so the vertices
stay on the visible arc and the ellipse near the whole silhouette, while the centroid moves
away from the hidden part. Over 1600 simulator poses (3200 blobs per target) whole balls had
offsets ≤ 0.16 px (the marker; ≤ 0.12 px the object), while 17 of the 18 partly hidden objects
that passed the fill test had 0.3–2.4 px, and 1–23 mm of 3-D error (a centroid 1 px off in
one eye is about 10 mm of depth at 0.4 m); the stereo check of the ball's size in
:mod:`components.vision.observe` catches the last one (0.22 px, 10 mm).

Pixel convention: continuous coordinates with the image's top-left corner at (0, 0), so the
centre of pixel (row i, column j) is at (u, v) = (j + ½, i + ½). That is the convention in
which a MuJoCo camera (and the ideal pinhole ``u = fx·X/Z + cx`` with cx = width/2) puts its
principal point at the image centre; OpenCV's moments count pixel centres at integers, hence
the ½ added below.

:func:`detect` runs that pipeline on the whole image; :func:`detect_all`, which the service
uses, gives exactly the same blobs and touches most pixels only once, to look for the targets'
colours in every third row. Why nothing can be missed so (the cleaned mask and its contours are
the full image's, bit for bit):

- the opening keeps a pixel only if the raw (``inRange``) mask holds a whole kernel, a plus of
  five pixels, within L1 distance 1 of it (the erosion treats pixels beyond the image border
  as set); the closing adds pixels only within L1 distance 1 of the opened mask. A plus spans
  three consecutive rows in its column and so has a pixel in a searched row, within 1 of its
  centre; near the top or bottom border, where the plus may stick out of the image, the
  searched rows are chosen to include row 0 or 1 and row H−2 or H−1. So every pixel of the
  cleaned mask lies within L1 distance :data:`SEARCH_REACH` = 3 of a raw pixel in a searched
  row: inside the *region*, the bounding box of those hits grown by 3 px;
- a pixel of the cleaned mask depends only on the raw mask within L1 distance
  :data:`MORPHOLOGY_REACH` = 4 (erosion, dilation, dilation, erosion, one pixel each). The
  pipeline runs on the *window*, the region grown by 4 px (both cut at the image border,
  where the window's border handling is the full image's), so it is exact in the region.
  Outside the region the full image's mask is zero, and ``findContours`` takes what lies
  beyond an image's edge for background: the region's contours (found with its offset, in
  image coordinates and in the same raster order) are the full image's.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

HsvTriple = tuple[int, int, int]


@dataclass(frozen=True)
class HsvRange:
    """An inclusive box in OpenCV's HSV space (H 0–179, S 0–255, V 0–255)."""

    lower: HsvTriple
    upper: HsvTriple

    def __post_init__(self) -> None:
        for name, triple in (("lower", self.lower), ("upper", self.upper)):
            if len(triple) != 3:
                raise ValueError(f"HSV {name}: expected 3 values, got {len(triple)}")
            h, s, v = triple
            if not (0 <= h <= 179 and 0 <= s <= 255 and 0 <= v <= 255):
                raise ValueError(f"HSV {name} {triple}: H must be 0–179, S and V 0–255")
        if any(lo > hi for lo, hi in zip(self.lower, self.upper, strict=True)):
            raise ValueError(f"HSV range: lower {self.lower} exceeds upper {self.upper}")

    def __str__(self) -> str:
        """The command-line form :meth:`parse` reads, ``"H,S,V:H,S,V"``."""
        return ":".join(",".join(str(x) for x in triple) for triple in (self.lower, self.upper))

    @classmethod
    def parse(cls, text: str) -> HsvRange:
        """From ``"H,S,V:H,S,V"`` (lower:upper), the form used on the command line."""
        try:
            lower, upper = (
                tuple(int(x) for x in part.split(",")) for part in text.split(":", maxsplit=1)
            )
        except ValueError:
            raise ValueError(f"HSV range {text!r}: expected 'H,S,V:H,S,V' with integers") from None
        return cls(lower, upper)  # type: ignore[arg-type]


@dataclass(frozen=True)
class TargetColour:
    """How one target looks: its HSV ranges (united), the smallest blob that counts (px²),
    and whether it is a ball (then its centre is corrected for perspective, see
    :mod:`components.vision.sphere`; the simulator's marker and object are balls)."""

    name: str
    ranges: tuple[HsvRange, ...]
    min_area: float = 12.0
    ball: bool = True
    #: a ball's blob with a smaller fill (see the module docstring) is taken as partly hidden
    min_fill: float = 0.75
    #: ... and so is one whose centroid is farther than this (px) from the centre of the
    #: ellipse through its hull (whole balls ≤ 0.16 px: ``benchmarks/vision_bench.py``)
    max_offset_px: float = 0.25
    #: no 3-D point when the two eyes' ball radii differ by more than this, |ln(R_l / R_r)|
    #: (whole balls ≤ 0.018, see :mod:`components.vision.observe`)
    max_size_mismatch: float = 0.025


#: The authors' thresholds on the real iCub's 320×240 images (their yellow marker, blue ball).
AUTHORS_HAND = TargetColour("hand", (HsvRange((15, 101, 144), (34, 231, 255)),))
AUTHORS_OBJECT = TargetColour("object", (HsvRange((90, 75, 0), (105, 255, 255)),))

#: Defaults for this project's simulator (``robot_sim.mjcf``): the yellow right-hand marker
#: (rgb (0.95, 0.80, 0.18): H ≈ 24, S ≈ 207), the magenta left-hand marker (rgb (0.85, 0.15,
#: 0.75): H 150–155, S ≈ 210) and the blue ball (rgb (0.10, 0.60, 0.90): H ≈ 101, S ≈ 227),
#: shaded by its lights. The hues are the authors' windows, widened a little (the left marker's
#: a window of the same width around its hue, 50 units from the others); the S and V floors are
#: low enough to keep the shaded side of a sphere (the authors' V ≥ 144 drops the marker's dark
#: crescent and shifts its centroid by about a pixel).
SIM_HAND = TargetColour("hand", (HsvRange((15, 100, 50), (35, 255, 255)),))
SIM_HAND_LEFT = TargetColour("hand_left", (HsvRange((142, 100, 50), (165, 255, 255)),))
SIM_OBJECT = TargetColour("object", (HsvRange((90, 100, 40), (110, 255, 255)),))


@dataclass(frozen=True)
class Blob:
    """The chosen blob: centroid (px, convention above), radius (px), area (px²), fill (area
    over the enclosing circle's), offset (px, centroid to the centre of the hull's ellipse), and
    whether it touches the image border (then it is partly outside the image and its centroid
    biased)."""

    u: float
    v: float
    radius: float
    area: float
    fill: float
    offset: float
    clipped: bool


_KERNEL = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))


def to_hsv(rgb: np.ndarray) -> np.ndarray:
    """An (H, W, 3) uint8 RGB image in OpenCV's HSV (done once per image for all targets)."""
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)


def colour_hits(hsv: np.ndarray, ranges: Sequence[HsvRange]) -> np.ndarray:
    """The raw binary mask (uint8, 0/255) of pixels inside any of ``ranges``."""
    mask = cv2.inRange(hsv, ranges[0].lower, ranges[0].upper)
    for r in ranges[1:]:
        mask |= cv2.inRange(hsv, r.lower, r.upper)
    return mask


def colour_mask(hsv: np.ndarray, ranges: Sequence[HsvRange]) -> np.ndarray:
    """The cleaned binary mask (uint8, 0/255) of pixels inside any of ``ranges``."""
    mask = cv2.morphologyEx(colour_hits(hsv, ranges), cv2.MORPH_OPEN, _KERNEL)
    return cv2.morphologyEx(mask, cv2.MORPH_CLOSE, _KERNEL)


def largest_blob(
    mask: np.ndarray,
    min_area: float,
    origin: tuple[int, int] = (0, 0),
    image_size: tuple[int, int] | None = None,
) -> Blob | None:
    """The largest external contour of ``mask`` whose filled area is ≥ ``min_area`` px², or None.

    The centroid (m10/m00, m01/m00) is taken over the pixels of the filled contour, so holes
    (highlights, a thin occluder crossing the blob) do not pull it. ``mask`` may be a window
    of the image: ``origin`` is its top-left pixel (x, y) in the image and ``image_size`` the
    image's (width, height) (default: the mask is the whole image).
    """
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE, offset=origin)
    if not contours:
        return None
    best = max(contours, key=cv2.contourArea)
    x, y, w, h = cv2.boundingRect(best)
    filled = np.zeros((h, w), np.uint8)
    cv2.drawContours(filled, [best], -1, 255, thickness=cv2.FILLED, offset=(-x, -y))
    m = cv2.moments(filled, binaryImage=True)
    area = m["m00"]
    if area < min_area:
        return None
    width, height = image_size or mask.shape[::-1]
    _, enclosing = cv2.minEnclosingCircle(best)  # through pixel centres: ½ px inside the edge
    u, v = x + m["m10"] / area + 0.5, y + m["m01"] / area + 0.5
    return Blob(
        u=u,
        v=v,
        radius=float(np.sqrt(area / np.pi)),
        area=float(area),
        fill=float(area / (np.pi * (enclosing + 0.5) ** 2)),
        offset=hull_ellipse_offset(best, u - 0.5, v - 0.5),
        clipped=x == 0 or y == 0 or x + w == width or y + h == height,
    )


def hull_ellipse_offset(contour: np.ndarray, u: float, v: float) -> float:
    """Distance (px) from (u, v) to the centre of the ellipse fitted to the convex hull's
    vertices of ``contour`` (both in OpenCV's pixel-centre coordinates); 0 when the hull has
    fewer than the 5 vertices an ellipse needs (a blob of a few pixels: the fill decides)."""
    hull = cv2.convexHull(contour)
    if len(hull) < 5:
        return 0.0
    (cu, cv), _, _ = cv2.fitEllipse(hull)
    return float(np.hypot(u - cu, v - cv))


def is_whole(blob: Blob, target: TargetColour) -> bool:
    """Whether the blob shows all of the target: not cut by the border, and for a ball not
    partly hidden (fill ≥ ``min_fill``, offset ≤ ``max_offset_px``). Only a whole blob's
    centroid is unbiased."""
    if blob.clipped:
        return False
    return not target.ball or (blob.fill >= target.min_fill and blob.offset <= target.max_offset_px)


def detect(hsv: np.ndarray, target: TargetColour) -> Blob | None:
    """The target's blob in an HSV image (see :func:`to_hsv`), or None when it is not seen."""
    return largest_blob(colour_mask(hsv, target.ranges), target.min_area)


#: Every pixel of a cleaned mask lies within this L1 distance (px) of a raw-mask pixel in a
#: searched row (see the module docstring).
SEARCH_REACH = 3
#: A pixel of a cleaned mask depends on the raw mask within this L1 distance (px): the four
#: one-pixel steps of the opening and the closing.
MORPHOLOGY_REACH = 4


def search_rows(height: int) -> slice:
    """The rows :func:`detect_all` looks at first: every third, from row 0 or 1 so that row 0
    or 1 and row H−2 or H−1 are among them (a kernel centred on the top or bottom row has
    pixels in those two rows only)."""
    return slice(1 if height % 3 == 0 else 0, None, 3)


def detect_all(rgb: np.ndarray, targets: Sequence[TargetColour]) -> list[Blob | None]:
    """Each target's blob in an (H, W, 3) uint8 RGB image, or None: exactly
    ``detect(to_hsv(rgb), target)`` for each, found by a search of every third row and the
    pipeline run in a window around the hits only (the module docstring says why it is exact).

    The search first bounds the pixels inside the box spanning every range of every target (one
    ``inRange``: most of an image is in none of the targets' colours), then each target's hits
    within those bounds."""
    if not targets:
        return []
    height, width = rgb.shape[:2]
    rows = search_rows(height)
    searched = to_hsv(rgb[rows])
    x, k, w, n = cv2.boundingRect(cv2.inRange(searched, *_hull(tuple(targets))))
    if not w:
        return [None] * len(targets)
    near = searched[k : k + n, x : x + w]
    blobs: list[Blob | None] = []
    for target in targets:
        # columns x + dx … x + dx + dw − 1 and searched rows k + dk … k + dk + dn − 1
        dx, dk, dw, dn = cv2.boundingRect(colour_hits(near, target.ranges))
        if not dw:
            blobs.append(None)
            continue
        top, bottom = rows.start + 3 * (k + dk), rows.start + 3 * (k + dk + dn - 1)
        # the region (where the cleaned mask can be set), then the window around it
        rx0, ry0 = max(x + dx - SEARCH_REACH, 0), max(top - SEARCH_REACH, 0)
        rx1 = min(x + dx + dw + SEARCH_REACH, width)
        ry1 = min(bottom + 1 + SEARCH_REACH, height)
        wx0, wy0 = max(rx0 - MORPHOLOGY_REACH, 0), max(ry0 - MORPHOLOGY_REACH, 0)
        wx1, wy1 = min(rx1 + MORPHOLOGY_REACH, width), min(ry1 + MORPHOLOGY_REACH, height)
        mask = colour_mask(to_hsv(rgb[wy0:wy1, wx0:wx1]), target.ranges)
        region = mask[ry0 - wy0 : ry1 - wy0, rx0 - wx0 : rx1 - wx0]
        blobs.append(largest_blob(region, target.min_area, (rx0, ry0), (width, height)))
    return blobs


@functools.lru_cache(maxsize=8)
def _hull(targets: tuple[TargetColour, ...]) -> tuple[HsvTriple, HsvTriple]:
    """The smallest HSV box holding every range of ``targets`` (lower, upper)."""
    ranges = [r for target in targets for r in target.ranges]
    h, s, v = zip(*(r.lower for r in ranges), strict=True)
    lower = (min(h), min(s), min(v))
    h, s, v = zip(*(r.upper for r in ranges), strict=True)
    return lower, (max(h), max(s), max(v))
