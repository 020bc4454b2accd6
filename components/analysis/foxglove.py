"""``aicub export FILE… --foxglove -o OUT.mcap``: a record rewritten so that Foxglove opens it.

The native record is msgpack, which Foxglove does not decode. The export writes a new MCAP
file with Foxglove's own SDK (``foxglove-sdk``: its message types, protobuf-encoded with their
schemas, and its MCAP writer); ``aicub view --foxglove`` serves the same channels live over
Foxglove's WebSocket protocol (:class:`FoxgloveChannels` logs into a ``foxglove.Context``,
which either sink reads):

- ``<robot>/cam/<eye>`` → the same topic as ``foxglove.RawImage`` and ``<key>/calibration``
  as ``foxglove.CameraCalibration``;
- ``<robot>/<part>/state`` → the same topic as ``foxglove.JointStates`` (joint ids
  ``part/joint``); all parts' states of one tick → ``tf`` as ``foxglove.FrameTransforms``;
- ``<robot>/world/truth``, ``vision/<what>``, ``controllers/<c>/belief`` and ``…/target`` →
  the same topic as JSON with their own protocol schema (so Foxglove's plot panel reads every
  field), and ``markers/truth``, ``markers/vision``, ``markers/controllers/<c>`` as
  ``foxglove.SceneUpdate``;
- any other typed key → the same topic, JSON, with its protocol schema.

Frames (``tf``): ``root`` (iKin's root frame: x backward, y right, z up) → ``right_palm``,
``left_palm`` (the arm chains' end frames) and ``left_eye``, ``right_eye`` (the camera frames:
z forward, x = image u, y = image v, as Foxglove's image frames), from the nominal kinematics
at the encoders of each state tick (the parts' states of one sim time ``t``). The images carry
their eye's frame and a calibration, so Foxglove's image panel can overlay the 3-D markers.

Markers (spheres, root frame): the true hands and object, the stereo-seen hand and object
(deleted while not seen), each 3-D controller's predicted hand g_v(μ) and target ρ.

Time: every exported message is stamped (log time and ``timestamp`` fields) with its own
simulation time ``t``, so the Foxglove timeline reads in sim seconds like the plots. A record
spanning a simulator restart (``t`` going back) overlaps on that timeline. Liveliness events
and keys without a message type carry no sim time and are left out (counted).
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
from foxglove import channels as fc
from foxglove import messages as fm
from scipy.spatial.transform import Rotation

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
#: Sphere colours (r, g, b, a in 0…1) and diameters (m).
SPHERES: dict[str, tuple[tuple[float, float, float, float], float]] = {
    "truth_hand": ((1.0, 0.85, 0.0, 0.5), 0.03),
    "truth_object": ((0.0, 0.3, 1.0, 0.5), 0.05),
    "seen_hand": ((1.0, 0.5, 0.0, 1.0), 0.02),
    "seen_object": ((0.0, 0.8, 1.0, 1.0), 0.03),
    "predicted": ((1.0, 0.0, 0.0, 1.0), 0.02),
    "target": ((1.0, 0.0, 1.0, 1.0), 0.015),
}
#: Foxglove message type → its channel type in the SDK.
CHANNELS = {
    fm.RawImage: fc.RawImageChannel,
    fm.CameraCalibration: fc.CameraCalibrationChannel,
    fm.JointStates: fc.JointStatesChannel,
    fm.FrameTransforms: fc.FrameTransformsChannel,
    fm.SceneUpdate: fc.SceneUpdateChannel,
}


# --- Foxglove messages (pure) ----------------------------------------------------------------


def stamp(t: float) -> fm.Timestamp:
    """Foxglove ``time`` of a sim time ``t`` ≥ 0 (s)."""
    sec, nsec = divmod(round(t * 1e9), 10**9)
    return fm.Timestamp(sec=sec, nsec=nsec)


def raw_image(image: Image, frame_id: str) -> fm.RawImage:
    return fm.RawImage(
        timestamp=stamp(image.t),
        frame_id=frame_id,
        width=image.width,
        height=image.height,
        encoding=image.encoding,
        step=image.width * 3,
        data=image.data,
    )


def camera_calibration(image: Image, frame_id: str) -> fm.CameraCalibration:
    """The pinhole of an image: K as sent, P = [K | 0], no rectification (R = I)."""
    k = [float(x) for x in image.K]
    return fm.CameraCalibration(
        timestamp=stamp(image.t),
        frame_id=frame_id,
        width=image.width,
        height=image.height,
        distortion_model="plumb_bob",
        D=[float(x) for x in image.D] if image.D else [0.0] * 5,
        K=k,
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[*k[0:3], 0.0, *k[3:6], 0.0, *k[6:9], 0.0],
    )


def joint_states(state: JointState, part: str) -> fm.JointStates:
    joints = [
        fm.JointState(
            name=joint_id(part, name),
            position=state.position[i],
            velocity=state.velocity[i],
            effort=None if state.effort is None else state.effort[i],
        )
        for i, name in enumerate(state.names)
    ]
    return fm.JointStates(timestamp=stamp(state.t), joints=joints)


def transform(t: float, parent: str, child: str, pose: np.ndarray) -> fm.FrameTransform:
    """A FrameTransform of a 4×4 pose of ``child`` in ``parent`` (p_parent = R p_child + o)."""
    x, y, z, w = (float(v) for v in Rotation.from_matrix(pose[:3, :3]).as_quat())
    tx, ty, tz = (float(v) for v in pose[:3, 3])
    return fm.FrameTransform(
        timestamp=stamp(t),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=fm.Vector3(x=tx, y=ty, z=tz),
        rotation=fm.Quaternion(x=x, y=y, z=z, w=w),
    )


def robot_frames(t: float, q: dict[str, float], model: ICubModel) -> fm.FrameTransforms:
    """root → palms and eye cameras at joints ``q`` (rad)."""
    poses = {
        "right_palm": model.palm_pose("right", q),
        "left_palm": model.palm_pose("left", q),
        "left_eye": model.camera_pose("left", q),
        "right_eye": model.camera_pose("right", q),
    }
    return fm.FrameTransforms(
        transforms=[transform(t, ROOT_FRAME, child, p) for child, p in poses.items()]
    )


def sphere(entity_id: str, t: float, position: Sequence[float], style: str) -> fm.SceneEntity:
    """A SceneEntity of one sphere in the root frame, kept until replaced."""
    (r, g, b, a), diameter = SPHERES[style]
    x, y, z = (float(v) for v in position)
    primitive = fm.SpherePrimitive(
        pose=fm.Pose(
            position=fm.Vector3(x=x, y=y, z=z), orientation=fm.Quaternion(x=0, y=0, z=0, w=1)
        ),
        size=fm.Vector3(x=diameter, y=diameter, z=diameter),
        color=fm.Color(r=r, g=g, b=b, a=a),
    )
    return fm.SceneEntity(
        timestamp=stamp(t),
        frame_id=ROOT_FRAME,
        id=entity_id,
        lifetime=fm.Duration(sec=0, nsec=0),
        spheres=[primitive],
    )


def deletion(entity_id: str, t: float) -> fm.SceneEntityDeletion:
    return fm.SceneEntityDeletion(
        timestamp=stamp(t), type=fm.SceneEntityDeletionType.MatchingId, id=entity_id
    )


def scene_update(t: float, points: dict[str, tuple[Sequence[float] | None, str]]) -> fm.SceneUpdate:
    """Entity id → (root-frame point or None, style): spheres where known, deletions else."""
    entities, deletions = [], []
    for entity_id, (point, style) in points.items():
        if point is None:
            deletions.append(deletion(entity_id, t))
        else:
            entities.append(sphere(entity_id, t, point[:3], style))
    return fm.SceneUpdate(deletions=deletions, entities=entities)


def markers(key: str, message: Message) -> tuple[str, fm.SceneUpdate] | None:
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


# --- the channels ----------------------------------------------------------------------------


@dataclass
class ExportSummary:
    #: topic → (schema name, messages written)
    topics: dict[str, tuple[str, int]] = field(default_factory=dict)
    #: why → messages of the record not exported
    left_out: dict[str, int] = field(default_factory=dict)


class FoxgloveChannels:
    """Converts decoded bus messages and logs them on Foxglove channels of one context (an
    MCAP file, a WebSocket server, or both, read it)."""

    def __init__(self, context: foxglove.Context, model: ICubModel) -> None:
        self.context = context
        self.model = model
        self.summary = ExportSummary()
        self._channels: dict[str, Any] = {}
        self._q: dict[str, float] = {}
        self._tick: float | None = None  # sim time of the states not yet turned into frames

    def _channel(self, topic: str, message: object) -> Any:
        channel = self._channels.get(topic)
        if channel is None:
            if isinstance(message, Message):
                schema = type(message).json_schema()
                channel = foxglove.Channel(topic, schema=schema, context=self.context)
            else:
                channel = CHANNELS[type(message)](topic, context=self.context)
            self._channels[topic] = channel
        return channel

    def log(self, topic: str, t: float, message: Any) -> None:
        """Log a Foxglove message, or a protocol message as JSON, on ``topic`` at sim time
        ``t``."""
        channel = self._channel(topic, message)
        if isinstance(message, Message):
            name = type(message).__name__
            payload = json.dumps(protocol_json(message), allow_nan=False).encode()
            channel.log(payload, log_time=round(t * 1e9))
        else:
            name = f"foxglove.{type(message).__name__}"
            channel.log(message, log_time=round(t * 1e9))
        _, count = self.summary.topics.get(topic, (name, 0))
        self.summary.topics[topic] = (name, count + 1)

    def add_recorded(self, raw: RawMessage) -> None:
        """Decode and log one recorded message (or count it as left out)."""
        if raw.schema not in MESSAGE_TYPES:
            self._leave_out(f"{raw.key}: no message type, so no sim time")
            return
        try:
            message = decode_payload(raw.schema, raw.payload)
        except ProtocolError as exc:
            log.warning("%s at %d: undecodable payload left out: %s", raw.key, raw.log_time, exc)
            self._leave_out(f"{raw.key}: undecodable payload")
            return
        self.add(raw.key, message)

    def add(self, key: str, message: Message) -> None:
        """Log one decoded message."""
        if not message.t >= 0:  # MCAP and Foxglove times are unsigned
            self._leave_out(f"{key}: negative sim time")
        elif isinstance(message, JointState):
            self._state(key, message)
        elif isinstance(message, Image):
            frame = f"{key.rsplit('/', 1)[-1]}_eye"
            self.log(key, message.t, raw_image(message, frame))
            self.log(f"{key}/calibration", message.t, camera_calibration(message, frame))
        else:
            self.log(key, message.t, message)
            scene = markers(key, message)
            if scene is not None:
                self.log(scene[0], message.t, scene[1])

    def _state(self, key: str, state: JointState) -> None:
        part = key.split("/")[-2]
        if self._tick is not None and state.t != self._tick:
            self.frames()
        self.log(key, state.t, joint_states(state, part))
        self._q.update(
            {joint_id(part, n): p for n, p in zip(state.names, state.position, strict=True)}
        )
        self._tick = state.t

    def frames(self) -> None:
        """Log the frames of the states seen since the last ones (once a tick is complete)."""
        if self._tick is not None:
            self.log(TF_TOPIC, self._tick, robot_frames(self._tick, self._q, self.model))
            self._tick = None

    def _leave_out(self, why: str) -> None:
        self.summary.left_out[why] = self.summary.left_out.get(why, 0) + 1

    def finish(self) -> ExportSummary:
        """Log the frames of the last tick; returns what was logged."""
        self.frames()
        return self.summary


# --- the export ------------------------------------------------------------------------------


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
    context = foxglove.Context()
    try:
        with foxglove.open_mcap(partial, allow_overwrite=True, context=context) as writer:
            for recording in recordings:
                for name, data in recording.metadata().items():
                    writer.write_metadata(name, data)
            sources = {"sources": " ".join(str(p) for p in paths), "aicub": version("aicub")}
            writer.write_metadata("export", sources)
            exporter = FoxgloveChannels(context, model or nominal_model())
            for recording in recordings:
                for raw in recording.raw():
                    exporter.add_recorded(raw)
            summary = exporter.finish()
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
        "--foxglove", action="store_true", help="Foxglove's schemas (the only format)"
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
