"""``aicub export FILE… --foxglove -o OUT.mcap``: a record rewritten so that Foxglove opens it.

The native record is msgpack, which Foxglove does not decode. The export writes a new MCAP
file, JSON-encoded (``message_encoding = "json"``, ``jsonschema`` schemas), every message
validated against its channel's schema before it is written:

- ``<robot>/cam/<eye>`` → the same topic as ``foxglove.RawImage`` and ``<key>/calibration``
  as ``foxglove.CameraCalibration``;
- ``<robot>/<part>/state`` → the same topic as ``foxglove.JointStates`` (joint ids
  ``part/joint``); all parts' states of one tick → ``tf`` as ``foxglove.FrameTransforms``;
- ``<robot>/world/truth``, ``vision/<what>``, ``controllers/<c>/belief`` and ``…/target`` →
  the same topic with their own protocol schema (so Foxglove's plot panel reads every field),
  and ``markers/truth``, ``markers/vision``, ``markers/controllers/<c>`` as
  ``foxglove.SceneUpdate``;
- any other typed key → the same topic with its protocol schema.

Frames (``tf``): ``root`` (iKin's root frame: x backward, y right, z up) → ``right_palm``,
``left_palm`` (the arm chains' end frames) and ``left_eye``, ``right_eye`` (the camera frames:
z forward, x = image u, y = image v, as Foxglove's image frames), from the nominal kinematics
at the encoders of each state tick (the parts' states of one sim time ``t``). The images carry
their eye's frame and a calibration, so Foxglove's image panel can overlay the 3-D markers.

Markers (spheres, root frame): the true hands and object, the stereo-seen hand and object
(deleted while not seen), each 3-D controller's predicted hand g_v(μ) and target ρ.

Time: every exported message is stamped (log, publish and ``timestamp`` fields) with its own
simulation time ``t``, so the Foxglove timeline reads in sim seconds like the plots. A record
spanning a simulator restart (``t`` going back) overlaps on that timeline. Liveliness events
and keys without a message type carry no sim time and are left out (counted).
"""

from __future__ import annotations

import argparse
import base64
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
from mcap.writer import CompressionType, Writer
from scipy.spatial.transform import Rotation

from components.analysis.foxglove_schemas import SCHEMAS
from components.records import failure
from components.records.layout import decode_payload
from components.records.reader import RawMessage, Recording
from kinematics import ICubModel, nominal_model
from protocols.codec import Message, ProtocolError
from protocols.joints import joint_id
from protocols.messages import (
    MESSAGE_TYPES,
    Belief,
    Image,
    JointState,
    Observation,
    Target,
    WorldTruth,
)

log = logging.getLogger("aicub.analysis")

ROOT_FRAME = "root"
TF_TOPIC = "tf"
MARKER_PREFIX = "markers"
JSON_ENCODING = "json"
#: Sphere colours (r, g, b, a in 0…1) and diameters (m).
SPHERES: dict[str, tuple[tuple[float, float, float, float], float]] = {
    "truth_hand": ((1.0, 0.85, 0.0, 0.5), 0.03),
    "truth_object": ((0.0, 0.3, 1.0, 0.5), 0.05),
    "seen_hand": ((1.0, 0.5, 0.0, 1.0), 0.02),
    "seen_object": ((0.0, 0.8, 1.0, 1.0), 0.03),
    "predicted": ((1.0, 0.0, 0.0, 1.0), 0.02),
    "target": ((1.0, 0.0, 1.0, 1.0), 0.015),
}


# --- Foxglove messages (pure) ----------------------------------------------------------------


def stamp(t: float) -> dict[str, int]:
    """Foxglove ``time`` of a sim time ``t`` ≥ 0 (s)."""
    sec, nsec = divmod(round(t * 1e9), 10**9)
    return {"sec": sec, "nsec": nsec}


def raw_image(image: Image, frame_id: str) -> dict[str, Any]:
    return {
        "timestamp": stamp(image.t),
        "frame_id": frame_id,
        "width": image.width,
        "height": image.height,
        "encoding": image.encoding,
        "step": image.width * 3,
        "data": base64.b64encode(image.data).decode("ascii"),
    }


def camera_calibration(image: Image, frame_id: str) -> dict[str, Any]:
    """The pinhole of an image: K as sent, P = [K | 0], no rectification (R = I)."""
    k = [float(x) for x in image.K]
    return {
        "timestamp": stamp(image.t),
        "frame_id": frame_id,
        "width": image.width,
        "height": image.height,
        "distortion_model": "plumb_bob",
        "D": [float(x) for x in image.D] if image.D else [0.0] * 5,
        "K": k,
        "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "P": [*k[0:3], 0.0, *k[3:6], 0.0, *k[6:9], 0.0],
    }


def joint_states(state: JointState, part: str) -> dict[str, Any]:
    joints = []
    for i, name in enumerate(state.names):
        joint = {
            "name": joint_id(part, name),
            "position": state.position[i],
            "velocity": state.velocity[i],
        }
        if state.effort is not None:
            joint["effort"] = state.effort[i]
        joints.append(joint)
    return {"timestamp": stamp(state.t), "joints": joints}


def transform(t: float, parent: str, child: str, pose: np.ndarray) -> dict[str, Any]:
    """A FrameTransform of a 4×4 pose of ``child`` in ``parent`` (p_parent = R p_child + o)."""
    x, y, z, w = Rotation.from_matrix(pose[:3, :3]).as_quat()
    tx, ty, tz = (float(v) for v in pose[:3, 3])
    return {
        "timestamp": stamp(t),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": tx, "y": ty, "z": tz},
        "rotation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)},
    }


def robot_frames(t: float, q: dict[str, float], model: ICubModel) -> dict[str, Any]:
    """root → palms and eye cameras at joints ``q`` (rad)."""
    poses = {
        "right_palm": model.palm_pose("right", q),
        "left_palm": model.palm_pose("left", q),
        "left_eye": model.camera_pose("left", q),
        "right_eye": model.camera_pose("right", q),
    }
    return {"transforms": [transform(t, ROOT_FRAME, child, p) for child, p in poses.items()]}


def sphere(entity_id: str, t: float, position: Sequence[float], style: str) -> dict[str, Any]:
    """A SceneEntity of one sphere in the root frame, kept until replaced."""
    (r, g, b, a), diameter = SPHERES[style]
    x, y, z = (float(v) for v in position)
    return {
        "timestamp": stamp(t),
        "frame_id": ROOT_FRAME,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
        "arrows": [],
        "cubes": [],
        "spheres": [
            {
                "pose": {
                    "position": {"x": x, "y": y, "z": z},
                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                },
                "size": {"x": diameter, "y": diameter, "z": diameter},
                "color": {"r": r, "g": g, "b": b, "a": a},
            }
        ],
        "cylinders": [],
        "lines": [],
        "triangles": [],
        "texts": [],
        "models": [],
    }


def deletion(entity_id: str, t: float) -> dict[str, Any]:
    return {"timestamp": stamp(t), "type": 0, "id": entity_id}


def scene_update(t: float, points: dict[str, tuple[Sequence[float] | None, str]]) -> dict:
    """Entity id → (root-frame point or None, style): spheres where known, deletions else."""
    entities, deletions = [], []
    for entity_id, (point, style) in points.items():
        if point is None:
            deletions.append(deletion(entity_id, t))
        else:
            entities.append(sphere(entity_id, t, point[:3], style))
    return {"deletions": deletions, "entities": entities}


def markers(key: str, message: Message) -> tuple[str, dict[str, Any]] | None:
    """(topic, SceneUpdate) for a message that places something in the scene, else None."""
    if isinstance(message, WorldTruth):
        points = {
            "truth/hand_right": (message.hand_right, "truth_hand"),
            "truth/hand_left": (message.hand_left, "truth_hand"),
            "truth/object": (message.object, "truth_object"),
        }
        return f"{MARKER_PREFIX}/truth", scene_update(message.t, points)
    if isinstance(message, Observation):
        what = key.rsplit("/", 1)[-1]
        style = "seen_hand" if what == "hand" else "seen_object"
        return f"{MARKER_PREFIX}/vision", scene_update(message.t, {key: (message.xyz, style)})
    if isinstance(message, Belief) and message.space == "3d":
        name = message.controller
        target = (
            message.attractor[:3] if message.attractor and len(message.attractor) >= 3 else None
        )
        points = {
            f"{name}/predicted": (message.hand_predicted, "predicted"),
            f"{name}/target": (target, "target"),
        }
        return f"{MARKER_PREFIX}/controllers/{name}", scene_update(message.t, points)
    if isinstance(message, Target) and message.space == "3d":
        name = key.split("/")[-2]
        points = {f"{name}/target": (message.position, "target")}
        return f"{MARKER_PREFIX}/controllers/{name}", scene_update(message.t, points)
    return None


def protocol_json(message: Message) -> dict[str, Any]:
    """A protocol message as the JSON object its own JSON Schema describes."""
    return {"v": message.version, **message.to_dict()}


# --- the export ------------------------------------------------------------------------------


@dataclass
class ExportSummary:
    #: topic → (schema name, messages written)
    topics: dict[str, tuple[str, int]] = field(default_factory=dict)
    #: why → messages of the record not exported
    left_out: dict[str, int] = field(default_factory=dict)


class FoxgloveWriter:
    """Converts decoded record messages and writes them, validated, into an MCAP writer."""

    def __init__(self, writer: Writer, model: ICubModel) -> None:
        self.writer = writer
        self.model = model
        self.summary = ExportSummary()
        self._schemas: dict[str, int] = {}
        self._validators: dict[str, jsonschema.Draft202012Validator] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._q: dict[str, float] = {}
        self._tick: float | None = None  # sim time of the states not yet turned into frames

    def _schema_id(self, name: str, schema: dict[str, Any]) -> int:
        if name not in self._schemas:
            self._schemas[name] = self.writer.register_schema(
                name, "jsonschema", json.dumps(schema).encode()
            )
            self._validators[name] = jsonschema.Draft202012Validator(schema)
        return self._schemas[name]

    def write(self, topic: str, schema_name: str, schema: dict[str, Any], t: float, obj) -> None:
        """Validate ``obj`` against ``schema`` and write it on ``topic`` at sim time ``t``."""
        if topic not in self._channels:
            channel = self.writer.register_channel(
                topic, JSON_ENCODING, self._schema_id(schema_name, schema)
            )
            self._channels[topic] = (channel, schema_name)
        channel, name = self._channels[topic]
        error = jsonschema.exceptions.best_match(self._validators[name].iter_errors(obj))
        if error is not None:
            raise ValueError(f"{topic}: exported message is not a valid {name}: {error.message}")
        ns = round(t * 1e9)
        self.writer.add_message(channel, ns, json.dumps(obj, allow_nan=False).encode(), ns)
        _, count = self.summary.topics.get(topic, (name, 0))
        self.summary.topics[topic] = (name, count + 1)

    def _foxglove(self, topic: str, name: str, t: float, obj: dict[str, Any]) -> None:
        self.write(topic, name, SCHEMAS[name], t, obj)

    def add_recorded(self, raw: RawMessage) -> None:
        """Decode and export one recorded message (or count it as left out)."""
        if raw.schema not in MESSAGE_TYPES:
            self._leave_out(f"{raw.key}: no message type, so no sim time")
            return
        try:
            message = decode_payload(raw.schema, raw.payload)
        except ProtocolError as exc:
            log.warning("%s at %d: undecodable payload left out: %s", raw.key, raw.log_time, exc)
            self._leave_out(f"{raw.key}: undecodable payload")
            return
        if not message.t >= 0:  # MCAP and Foxglove times are unsigned
            self._leave_out(f"{raw.key}: negative sim time")
            return
        self.add(raw.key, message)

    def add(self, key: str, message: Message) -> None:
        """Export one decoded record message."""
        if isinstance(message, JointState):
            self._state(key, message)
        elif isinstance(message, Image):
            frame = f"{key.rsplit('/', 1)[-1]}_eye"
            self._foxglove(key, "foxglove.RawImage", message.t, raw_image(message, frame))
            calibration = camera_calibration(message, frame)
            self._foxglove(
                f"{key}/calibration", "foxglove.CameraCalibration", message.t, calibration
            )
        else:
            schema = type(message).json_schema()
            self.write(key, type(message).__name__, schema, message.t, protocol_json(message))
            scene = markers(key, message)
            if scene is not None:
                self._foxglove(scene[0], "foxglove.SceneUpdate", message.t, scene[1])

    def _state(self, key: str, state: JointState) -> None:
        part = key.split("/")[-2]
        if self._tick is not None and state.t != self._tick:
            self._frames()
        self._foxglove(key, "foxglove.JointStates", state.t, joint_states(state, part))
        self._q.update(
            {joint_id(part, n): p for n, p in zip(state.names, state.position, strict=True)}
        )
        self._tick = state.t

    def _frames(self) -> None:
        if self._tick is not None:
            frames = robot_frames(self._tick, self._q, self.model)
            self._foxglove(TF_TOPIC, "foxglove.FrameTransforms", self._tick, frames)
            self._tick = None

    def _leave_out(self, why: str) -> None:
        self.summary.left_out[why] = self.summary.left_out.get(why, 0) + 1

    def finish(self) -> ExportSummary:
        """Write the frames of the last tick; returns what was written."""
        self._frames()
        return self.summary


def export_foxglove(
    paths: Sequence[str | Path], output: str | Path, model: ICubModel | None = None
) -> ExportSummary:
    """Export the run in ``paths`` (one file, or a rotated run's files) into ``output``."""
    output = Path(output)
    if any(output.resolve() == Path(p).resolve() for p in paths):
        raise ValueError(f"{output}: the output must differ from the record")
    recordings = [Recording(p) for p in paths]
    output.parent.mkdir(parents=True, exist_ok=True)
    partial = output.with_name(output.name + ".part")
    try:
        with open(partial, "wb") as f:
            writer = Writer(f, compression=CompressionType.ZSTD)
            writer.start(library=f"aicub-export/{version('aicub')}")
            for recording in recordings:
                for name, data in recording.metadata().items():
                    writer.add_metadata(name, data)
            writer.add_metadata("export", {"sources": " ".join(str(p) for p in paths)})
            exporter = FoxgloveWriter(writer, model or nominal_model())
            for recording in recordings:
                for raw in recording.raw():
                    exporter.add_recorded(raw)
            summary = exporter.finish()
            writer.finish()
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    partial.replace(output)
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="aicub export",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("files", nargs="+", type=Path, help="MCAP record (a rotated run: all)")
    parser.add_argument(
        "--foxglove", action="store_true", help="Foxglove's schemas, JSON (the only format)"
    )
    parser.add_argument("-o", "--output", type=Path, required=True, help="MCAP file to write")
    args = parser.parse_args(argv)
    if not args.foxglove:
        parser.error("choose the format: --foxglove (the only one so far)")
    try:
        summary = export_foxglove(args.files, args.output)
    except Exception as exc:  # any record: a one-line reason, never a traceback
        return failure.report("aicub export", exc)
    width = max((len(t) for t in summary.topics), default=5)
    print(f"{args.output}:")
    for topic, (schema, count) in sorted(summary.topics.items()):
        print(f"  {topic:<{width}}  {schema:<28}  {count:>7}")
    for why, count in sorted(summary.left_out.items()):
        print(f"  left out: {count} messages ({why})")
    return 0
