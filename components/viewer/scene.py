"""What the live view shows of each bus message: pure, message in, drawings out.

:meth:`Scene.draw` turns one decoded message (and the wall time it was seen, s) into
:class:`Drawing` instructions at its sim time ``t``; the page (``web.py``) paints them.
The scene keeps what later messages need: the encoders (for the links and for projecting
3-D points into the eyes), each eye's intrinsics, each part's commanding source, the
experiment's targets. Entity paths:

- ``eyes/<eye>/image``; on it ``eyes/<eye>/seen/<what>`` (the detections of ``vision/<what>``,
  circles of their radius), ``eyes/<eye>/predicted/<c>`` (a controller's g_v(μ): a 3-D
  prediction projected with the nominal kinematics at the current encoders and the image's K;
  a 2-D one is a left-image pixel already) and ``eyes/<eye>/target/<c>`` (ρ);
- ``scene/links/<chain>`` (the arm and eye chains by forward kinematics of the encoders),
  ``scene/truth/<what>``, ``scene/seen/<what>``, ``scene/predicted/<c>``, ``scene/target/<c>``,
  ``scene/experiment/<e>/vertices`` (every target an experiment's trials announced);
- time series (a :class:`Series` draws a message's components together, one line each),
  every number of a Belief, whatever fields it has (learned precisions once it carries
  them): ``plots/free_energy/<c>`` (F), ``plots/errors/<c>/<error>`` (each prediction error
  by joint or axis), ``plots/joints/<c>/<joint>`` (the belief μ against the encoder),
  ``plots/<field>/<c>`` (any other number: μ′, a, the hand predicted and seen, precisions);
  ``plots/touch/<hand>``; ``plots/rtf`` (sim seconds per wall second over the last second
  of wall time);
- ``events/<source>``: experiment marks, parameter changes, a part's commands changing source
  (a swap), components appearing and leaving (restarts), the robot's clock going back, and a
  change of a Belief's text lists (e.g. faults), and any message of a type not drawn
  otherwise (``events/<key>``, its fields as text).

Units as on the wire: m, rad, px, s.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from components.analysis.overlay import project
from kinematics import ICubModel, PinholeCamera, nominal_model
from protocols.codec import Message
from protocols.joints import joint_id
from protocols.messages import (
    Belief,
    ExperimentEvent,
    Image,
    JointCommand,
    JointState,
    Observation,
    ParameterChange,
    Target,
    Touch,
    WorldTruth,
)

RGB = tuple[int, int, int]
#: Colours (RGB) by what is drawn.
COLOURS: dict[str, RGB] = {
    "hand": (0, 200, 0),
    "hand_left": (200, 0, 200),
    "object": (255, 140, 0),
    "predicted": (255, 0, 0),
    "target": (255, 0, 255),
    "truth": (250, 220, 0),
    "links": (90, 110, 140),
    "vertices": (120, 120, 255),
}
#: Marker radii in the 3-D scene (m).
RADIUS_3D = {"seen": 0.012, "truth": 0.02, "predicted": 0.012, "target": 0.01, "vertices": 0.006}
#: Components of a 3-vector and of a pixel, for plot names.
AXES = {3: ("x", "y", "z"), 2: ("u", "v")}
#: Window of the real-time factor (wall s).
RTF_WINDOW = 1.0
#: The links are drawn at most this often (sim s): the encoders come at 100 Hz per part,
#: more than a browser drawing on the CPU keeps up with.
LINKS_PERIOD = 1 / 30


@dataclass(frozen=True)
class Picture:
    """An eye's image (H × W × 3 uint8, rgb)."""

    path: str
    pixels: np.ndarray


@dataclass(frozen=True)
class Points:
    """Points in 2-D (px) or 3-D (m, root frame), each with a radius and a colour."""

    path: str
    positions: np.ndarray  # (n, 2) or (n, 3)
    radius: float
    colour: RGB
    labels: tuple[str, ...] = ()


@dataclass(frozen=True)
class Strips:
    """Polylines in the 3-D scene (m, root frame)."""

    path: str
    strips: tuple[np.ndarray, ...]  # each (k, 3)
    colour: RGB


@dataclass(frozen=True)
class Series:
    """One sample of one or more time series drawn together (one line each, named)."""

    path: str
    values: tuple[float, ...]
    names: tuple[str, ...]


@dataclass(frozen=True)
class Note:
    """A text event on the timeline."""

    path: str
    text: str


@dataclass(frozen=True)
class Erase:
    """What was at ``path`` is no longer there (a target not seen any more)."""

    path: str


Drawing = Picture | Points | Strips | Series | Note | Erase


@dataclass(frozen=True)
class Frame:
    """The drawings of one message, at its sim time ``t`` (s)."""

    t: float
    drawings: tuple[Drawing, ...]


@dataclass
class _Pace:
    """Sim and wall time at the start of the real-time factor's window."""

    sim: float
    wall: float


@dataclass
class Scene:
    """The viewer's memory between messages (see the module docstring)."""

    model: ICubModel = field(default_factory=nominal_model)
    encoders: dict[str, float] = field(default_factory=dict)
    cameras: dict[str, PinholeCamera] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)
    vertices: dict[str, list[tuple[float, ...]]] = field(default_factory=dict)
    texts: dict[str, tuple[str, ...]] = field(default_factory=dict)
    last_t: float | None = None
    pace: _Pace | None = None
    links_t: float | None = None

    def draw(self, key: str, message: Message, wall: float) -> Frame:
        """The drawings of ``message``, received on ``key`` at wall time ``wall`` (s)."""
        drawings: list[Drawing] = []
        t = message.t
        if self.last_t is not None and t < self.last_t - 1.0:
            drawings.append(Note("events/clock", f"sim time went back to {t:.2f} s (restart)"))
            self.pace = None
        self.last_t = t if self.last_t is None else max(t, self.last_t)
        match message:
            case Image():
                drawings += self._image(key, message)
            case JointState():
                drawings += self._state(key, message, wall)
            case Observation():
                drawings += self._observation(key, message)
            case Belief():
                drawings += self._belief(message)
            case WorldTruth():
                for what in ("hand_right", "hand_left", "object"):
                    point = getattr(message, what)
                    drawings.append(_point3(f"scene/truth/{what}", point, "truth", "truth"))
            case Target():
                drawings += self._target(key.split("/")[-2], message.space, message.position)
            case Touch():
                hand = key.rsplit("/", 1)[-1]
                drawings.append(Series(f"plots/touch/{hand}", (message.force,), ("force",)))
            case ExperimentEvent():
                drawings += self._experiment(message)
            case ParameterChange():
                text = f"{message.controller}: {message.name} {message.previous:g} → "
                drawings.append(Note("events/params", f"{text}{message.value:g}"))
            case JointCommand():
                drawings += self._command(key, message)
            case _:  # a type the view does not draw (e.g. a sensor fault): an event
                fields = ", ".join(f"{k}={v}" for k, v in message.to_dict().items() if k != "t")
                drawings.append(Note(f"events/{key}", f"{type(message).__name__}: {fields}"))
        return Frame(t, tuple(drawings))

    # --- by message type -------------------------------------------------------------------

    def _image(self, key: str, image: Image) -> list[Drawing]:
        eye = key.rsplit("/", 1)[-1]
        self.cameras[eye] = PinholeCamera.from_matrix(image.width, image.height, image.K)
        return [Picture(f"eyes/{eye}/image", image.array())]

    def _state(self, key: str, state: JointState, wall: float) -> list[Drawing]:
        part = key.split("/")[-2]
        for name, position in zip(state.names, state.position, strict=True):
            self.encoders[joint_id(part, name)] = position
        drawings: list[Drawing] = []
        if part == "torso" or self.pace is None:  # one part's states pace the robot
            drawings += self._rtf(state.t, wall)
        if self.links_t is None or not 0 <= state.t - self.links_t < LINKS_PERIOD:
            self.links_t = state.t
            chains = (*self.model.arms.values(), *self.model.eyes.values())
            strips = tuple(c.pose(self.encoders).frames[:, :3, 3] for c in chains)
            drawings.append(Strips("scene/links", strips, COLOURS["links"]))
        return drawings

    def _rtf(self, t: float, wall: float) -> list[Drawing]:
        if self.pace is None:
            self.pace = _Pace(t, wall)
            return []
        elapsed = wall - self.pace.wall
        if elapsed < RTF_WINDOW:
            return []
        rtf = (t - self.pace.sim) / elapsed
        self.pace = _Pace(t, wall)
        return [Series("plots/rtf", (rtf,), ("sim s per wall s",))]

    def _observation(self, key: str, obs: Observation) -> list[Drawing]:
        what = key.rsplit("/", 1)[-1]
        colour = COLOURS.get(what, COLOURS["hand"])
        drawings: list[Drawing] = []
        for eye, seen in (("left", obs.left), ("right", obs.right)):
            path = f"eyes/{eye}/seen/{what}"
            if seen.visible:
                at = np.array([[seen.u, seen.v]], dtype=float)
                drawings.append(Points(path, at, float(seen.radius), colour, (what,)))
            else:
                drawings.append(Erase(path))
        drawings.append(_point3(f"scene/seen/{what}", obs.xyz, "seen", what))
        return drawings

    def _belief(self, belief: Belief) -> list[Drawing]:
        c = belief.controller
        drawings: list[Drawing] = []
        joints = belief.joints
        for f in dataclasses.fields(belief):
            value = getattr(belief, f.name)
            if f.name in ("t", "seq", "joints") or value is None:
                continue
            if "list[str]" in str(f.type):
                drawings += self._texts(c, f.name, tuple(value))
            elif isinstance(value, float):
                drawings.append(Series(f"plots/{f.name}/{c}", (value,), (f.name,)))
            elif _numbers(value) and value and f.name not in ("mu", "encoders"):
                names = joints if len(value) == len(joints) else AXES.get(len(value))
                names = names or tuple(str(i) for i in range(len(value)))
                error = f.name.startswith("error_")
                path = f"plots/errors/{c}/{f.name}" if error else f"plots/{f.name}/{c}"
                drawings.append(Series(path, tuple(value), tuple(names)))
        for joint, mu, encoder in zip(joints, belief.mu, belief.encoders, strict=True):
            drawings.append(Series(f"plots/joints/{c}/{joint}", (mu, encoder), ("μ", "encoder")))
        if belief.space != "joint":
            drawings += self._prediction(c, belief.space, belief.hand_predicted)
            if belief.attractor is not None:
                drawings += self._target(c, belief.space, belief.attractor[: _size(belief.space)])
        return drawings

    def _texts(self, c: str, name: str, value: tuple[str, ...]) -> list[Drawing]:
        """A Belief's list of words (such as its faults), noted when it changes."""
        if self.texts.get(f"{c}/{name}") == value:
            return []
        self.texts[f"{c}/{name}"] = value
        return [Note(f"events/{c}", f"{name}: {', '.join(value) or 'none'}")]

    def _prediction(self, c: str, space: str, point: Sequence[float] | None) -> list[Drawing]:
        drawings = self._on_images(f"predicted/{c}", space, point, "predicted", 4.0)
        if space == "3d":
            drawings.append(_point3(f"scene/predicted/{c}", point, "predicted", "predicted"))
        return drawings

    def _target(self, c: str, space: str, point: Sequence[float] | None) -> list[Drawing]:
        drawings = self._on_images(f"target/{c}", space, point, "target", 3.0)
        if space == "3d":
            drawings.append(_point3(f"scene/target/{c}", point, "target", "target"))
        return drawings

    def _on_images(
        self, what: str, space: str, point: Sequence[float] | None, style: str, radius: float
    ) -> list[Drawing]:
        """A point drawn on each eye's image: a 2-D one on the left image as it is, a 3-D
        one projected at the current encoders (not drawn before the eye's first image)."""
        drawings: list[Drawing] = []
        for eye in ("left", "right"):
            path = f"eyes/{eye}/{what}"
            pixel = None
            if point is not None and space == "2d" and eye == "left":
                pixel = (float(point[0]), float(point[1]))
            elif point is not None and space == "3d" and eye in self.cameras:
                pixel = project(self.model, eye, self.cameras[eye], self.encoders, point)
            if pixel is None:
                drawings.append(Erase(path))
            else:
                at = np.array([pixel], dtype=float)
                drawings.append(Points(path, at, radius, COLOURS[style], (what.split("/")[-1],)))
        return drawings

    def _experiment(self, event: ExperimentEvent) -> list[Drawing]:
        text = f"{event.experiment} {event.kind}"
        if event.trial >= 0:
            text += f" trial {event.trial}"
        if event.condition:
            text += f" ({event.condition})"
        if event.target is not None:
            text += " at " + ", ".join(f"{x:.3f}" for x in event.target)
        drawings: list[Drawing] = [Note(f"events/{event.experiment}", text)]
        if event.space == "3d" and event.target is not None:
            seen = self.vertices.setdefault(event.experiment, [])
            if tuple(event.target) not in seen:
                seen.append(tuple(event.target))
            drawings.append(
                Points(
                    f"scene/experiment/{event.experiment}/vertices",
                    np.array(seen, dtype=float),
                    RADIUS_3D["vertices"],
                    COLOURS["vertices"],
                )
            )
        return drawings

    def _command(self, key: str, command: JointCommand) -> list[Drawing]:
        part = key.split("/")[-3]
        before = self.sources.get(part)
        self.sources[part] = command.source
        if before is None or before == command.source:
            return []
        return [Note("events/swaps", f"{part}: commands from {command.source} (was {before})")]


def _point3(path: str, point: Sequence[float] | None, size: str, colour: str) -> Drawing:
    """A 3-D marker, or its erasure while the point is unknown."""
    if point is None or not all(math.isfinite(x) for x in point):
        return Erase(path)
    at = np.array([point[:3]], dtype=float)
    return Points(path, at, RADIUS_3D[size], COLOURS[colour], (path.rsplit("/", 1)[-1],))


def _numbers(value: object) -> bool:
    return isinstance(value, list) and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) for x in value
    )


def _size(space: str) -> int:
    return 3 if space == "3d" else 2


def liveliness(component: str, alive: bool) -> Note:
    """A component's token appeared or went (a start, an exit, a restart's two halves)."""
    return Note("events/components", f"{component} {'up' if alive else 'gone'}")
