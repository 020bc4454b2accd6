"""What an eye image shows of the model at its time ``t``, and drawing it (OpenCV).

The seed paper's robot-vision figure: the camera image with the detected hand and object, the
hand the controller predicts, g_v(μ), and its target ρ. :func:`marks_at` works out those pixels
from a run's series; :func:`draw` paints them.

- Detections: the vision observations of the image's own time (``vision/<what>`` is stamped
  with the time ``t`` of the images it was computed from; matched within 1 ms).
- A 3-D controller's prediction and target are root-frame points: they are projected into the
  eye with the nominal kinematics at the head and torso encoders of time ``t`` (linear between
  the two recorded states around ``t``) and the image's intrinsics K,
  pixel = K · R_camᵀ (p − o_cam) (see :meth:`kinematics.ICubModel.pixel`). A point behind the
  camera is not drawn.
- A 2-D controller's ``hand_predicted`` and target already are left-image pixels: drawn on the
  left eye only.
- The controller's state is its last Belief at or before ``t`` (at most ``MAX_BELIEF_AGE``);
  a controller that publishes targets but no beliefs (the IK baseline) gets its last target.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from components.analysis.series import Run
from kinematics import ICubModel, PinholeCamera
from protocols import keys

Kind = Literal["hand", "object", "prediction", "target"]

#: Observations carry their images' time exactly; this only absorbs rounding (s).
MATCH_TOLERANCE = 1e-3
#: A belief older than this (s) at the image time is not drawn (the controller stopped).
MAX_BELIEF_AGE = 0.1
#: Points nearer than this (m) to the camera plane, or behind it, are not projected.
MIN_DEPTH = 0.01

#: BGR colours (OpenCV order).
COLOURS: dict[Kind, tuple[int, int, int]] = {
    "hand": (0, 200, 0),  # green circle: the detected hand marker
    "object": (0, 140, 255),  # orange circle: the detected (blue) object
    "prediction": (0, 0, 255),  # red cross: g_v(μ)
    "target": (255, 0, 255),  # magenta diamond: ρ
}


@dataclass(frozen=True)
class Mark:
    """One thing to draw at pixel (u, v) of the original image; ``radius`` in px."""

    kind: Kind
    label: str
    u: float
    v: float
    radius: float | None = None


def project(
    model: ICubModel, eye: str, camera: PinholeCamera, q: dict[str, float], point
) -> tuple[float, float] | None:
    """Pixel of a root-frame point in ``eye`` at joints ``q``, None behind the camera."""
    if not np.all(np.isfinite(point)):
        return None
    if model.to_camera(eye, q, point)[2] < MIN_DEPTH:
        return None
    u, v = model.pixel(eye, camera, q, point)
    return float(u), float(v)


def marks_at(run: Run, eye: str, t: float, camera: PinholeCamera, model: ICubModel) -> list[Mark]:
    """Everything to draw on ``eye``'s image of time ``t`` (see the module docstring)."""
    marks: list[Mark] = []
    for key, kind in ((keys.VISION_HAND, "hand"), (keys.VISION_OBJECT, "object")):
        series = run.observations.get(key)
        i = None if series is None else series.index_at(t, MATCH_TOLERANCE)
        if i is not None and np.all(np.isfinite(series.eye(eye)[i])):
            u, v, radius = series.eye(eye)[i]
            marks.append(Mark(kind, key, float(u), float(v), float(radius)))
    q: dict[str, float] | None = None

    def pixel_of(space: str, point) -> tuple[float, float] | None:
        nonlocal q
        if space == "2d":
            ok = eye == "left" and bool(np.all(np.isfinite(point)))
            return (float(point[0]), float(point[1])) if ok else None
        if q is None:
            q = run.encoders_at(t, parts=("torso", "head"))
        return project(model, eye, camera, q, point)

    for belief in sorted(run.beliefs.values(), key=lambda b: b.controller):
        if belief.is_head:
            continue
        i = belief.index_before(t, MAX_BELIEF_AGE)
        if i is None:
            continue
        for kind, point in (("prediction", belief.hand_predicted[i]), ("target", belief.target[i])):
            pixel = pixel_of(belief.space, point)
            if pixel is not None:
                marks.append(Mark(kind, belief.controller, *pixel))
    for name, targets in sorted(run.targets.items()):
        # A controller without beliefs (the IK baseline): its last target holds until replaced.
        i = int(np.searchsorted(targets.t, t + 1e-9, side="right")) - 1
        if name not in run.beliefs and i >= 0:
            pixel = pixel_of(targets.space, targets.position[i])
            if pixel is not None:
                marks.append(Mark("target", name, *pixel))
    return marks


def draw(image_rgb: np.ndarray, marks: list[Mark], caption: str, scale: int = 2) -> np.ndarray:
    """The image enlarged ``scale`` times (BGR, for OpenCV writers) with the marks drawn."""
    h, w = image_rgb.shape[:2]
    out = cv2.resize(
        cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR),
        (w * scale, h * scale),
        interpolation=cv2.INTER_NEAREST,
    )
    for mark in marks:
        centre = (round(mark.u * scale), round(mark.v * scale))
        colour = COLOURS[mark.kind]
        if mark.kind in ("hand", "object"):
            radius = max(round((mark.radius or 3.0) * scale), 2)
            cv2.circle(out, centre, radius, colour, 2, cv2.LINE_AA)
        elif mark.kind == "prediction":
            cv2.drawMarker(out, centre, colour, cv2.MARKER_CROSS, 8 * scale, 2, cv2.LINE_AA)
            _label(out, mark.label, centre, colour)
        else:
            cv2.drawMarker(out, centre, colour, cv2.MARKER_DIAMOND, 7 * scale, 2, cv2.LINE_AA)
    cv2.putText(
        out, caption, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA
    )
    return out


def _label(out: np.ndarray, text: str, centre: tuple[int, int], colour) -> None:
    x, y = centre
    cv2.putText(out, text, (x + 8, y - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)


def legend(width: int) -> np.ndarray:
    """A strip (BGR, 22 px high) naming the marks' colours."""
    strip = np.zeros((22, width, 3), np.uint8)
    entries = (
        ("hand", "hand seen"),
        ("object", "object seen"),
        ("prediction", "g_v(mu) predicted"),
        ("target", "target rho"),
    )
    x = 6
    for kind, text in entries:
        cv2.circle(strip, (x + 5, 11), 5, COLOURS[kind], -1)
        cv2.putText(strip, text, (x + 14, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (230, 230, 230), 1)
        x += 26 + 7 * len(text)
    return strip
