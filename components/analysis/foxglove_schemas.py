"""JSON Schemas of the Foxglove well-known message types the export writes (facts).

Transcribed from Foxglove's published definitions (``schemas/jsonschema/*.json`` of the
foxglove-sdk repository, generated from its schema sources): field names, types, bounds and
required lists as published, descriptions shortened. Foxglove recognises a channel by the
schema *name* (``foxglove.RawImage``…) and, for JSON-encoded messages, reads the schema to find
binary fields (``contentEncoding: base64``, here ``RawImage.data``).

One deliberate restriction: a ``foxglove.SceneEntity`` requires all of its primitive lists
(arrows, cubes, spheres, cylinders, lines, triangles, texts, models); the export draws spheres
only, so the other lists are constrained here to be empty (``maxItems: 0``). Every message
valid against this schema is valid against the published one.
"""

from __future__ import annotations

from typing import Any

Schema = dict[str, Any]


def _object(
    title: str, description: str, properties: Schema, required: list[str] | None = None
) -> Schema:
    """An object type; every property required unless ``required`` says otherwise."""
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": list(properties) if required is None else required,
    }


def _numbers(*names: str) -> Schema:
    return {n: {"type": "number"} for n in names}


def _time(description: str) -> Schema:
    """``time``: sec ≥ 0, 0 ≤ nsec ≤ 999 999 999 (no required fields, as published)."""
    return {
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
        "description": description,
    }


def _duration(description: str) -> Schema:
    """``duration``: sec any integer, 0 ≤ nsec ≤ 999 999 999."""
    return {
        "type": "object",
        "title": "duration",
        "properties": {
            "sec": {"type": "integer"},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
        "description": description,
    }


def vector3(description: str) -> Schema:
    return _object("foxglove.Vector3", description, _numbers("x", "y", "z"))


def quaternion(description: str) -> Schema:
    return _object("foxglove.Quaternion", description, _numbers("x", "y", "z", "w"))


def color(description: str) -> Schema:
    return _object("foxglove.Color", description, _numbers("r", "g", "b", "a"))


def pose(description: str) -> Schema:
    return _object(
        "foxglove.Pose",
        description,
        {
            "position": vector3("Point denoting position in 3D space"),
            "orientation": quaternion("Quaternion denoting orientation in 3D space"),
        },
    )


def _array(items: Schema, description: str, **bounds: int) -> Schema:
    return {"type": "array", "items": items, **bounds, "description": description}


SPHERE_PRIMITIVE = _object(
    "foxglove.SpherePrimitive",
    "A primitive representing a sphere or ellipsoid",
    {
        "pose": pose("Position of the center of the sphere and orientation of the sphere"),
        "size": vector3("Size (diameter) of the sphere along each axis"),
        "color": color("Color of the sphere"),
    },
)

KEY_VALUE_PAIR = _object(
    "foxglove.KeyValuePair",
    "A key with its associated value",
    {"key": {"type": "string"}, "value": {"type": "string"}},
)

#: Primitive lists of a SceneEntity the export never fills (see the module docstring).
_UNUSED_PRIMITIVES = ("arrows", "cubes", "cylinders", "lines", "triangles", "texts", "models")

SCENE_ENTITY = _object(
    "foxglove.SceneEntity",
    "A visual element in a 3D scene, made of primitives sharing one frame of reference",
    {
        "timestamp": _time("Timestamp of the entity"),
        "frame_id": {"type": "string", "description": "Frame of reference"},
        "id": {"type": "string", "description": "Replaces any prior entity of this id"},
        "lifetime": _duration("Time after which the entity is removed; zero: until replaced"),
        "frame_locked": {"type": "boolean", "description": "Whether to follow frame_id"},
        "metadata": _array(KEY_VALUE_PAIR, "Additional user-provided metadata"),
        "spheres": _array(SPHERE_PRIMITIVE, "Sphere primitives"),
        **{
            name: _array({}, f"{name} primitives (none written)", maxItems=0)
            for name in _UNUSED_PRIMITIVES
        },
    },
)

SCENE_ENTITY_DELETION = _object(
    "foxglove.SceneEntityDeletion",
    "Command to remove previously published entities",
    {
        "timestamp": _time("Only matching entities earlier than this are deleted"),
        "type": {
            "title": "foxglove.SceneEntityDeletionType",
            "description": "Type of deletion action to perform",
            "oneOf": [
                {"title": "MATCHING_ID", "const": 0, "description": "the entity with `id`"},
                {"title": "ALL", "const": 1, "description": "all entities on the topic"},
            ],
        },
        "id": {"type": "string", "description": "Identifier, for MATCHING_ID"},
    },
)

SCENE_UPDATE = _object(
    "foxglove.SceneUpdate",
    "An update to the entities displayed in a 3D scene",
    {
        "deletions": _array(SCENE_ENTITY_DELETION, "Scene entities to delete"),
        "entities": _array(SCENE_ENTITY, "Scene entities to add or replace"),
    },
)

FRAME_TRANSFORM = _object(
    "foxglove.FrameTransform",
    "A transform between two reference frames in 3D space",
    {
        "timestamp": _time("Timestamp of transform"),
        "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
        "child_frame_id": {"type": "string", "description": "Name of the child frame"},
        "translation": vector3("Translation component of the transform"),
        "rotation": quaternion("Rotation component of the transform"),
    },
)

FRAME_TRANSFORMS = _object(
    "foxglove.FrameTransforms",
    "An array of FrameTransform messages",
    {"transforms": _array(FRAME_TRANSFORM, "Array of transforms")},
)

RAW_IMAGE = _object(
    "foxglove.RawImage",
    "A raw image",
    {
        "timestamp": _time("Timestamp of image"),
        "frame_id": {
            "type": "string",
            "description": "Camera frame: origin at the optical centre, +x right, +y down, "
            "+z into the image",
        },
        "width": {"type": "integer", "minimum": 0, "description": "Image width in pixels"},
        "height": {"type": "integer", "minimum": 0, "description": "Image height in pixels"},
        "encoding": {"type": "string", "description": "Encoding of the raw image data"},
        "step": {"type": "integer", "minimum": 0, "description": "Byte length of one row"},
        "data": {
            "type": "string",
            "contentEncoding": "base64",
            "description": "Raw image data (rgb8: [R, G, B] per pixel, step ≥ width · 3)",
        },
    },
)


def _fixed(length: int, description: str) -> Schema:
    return _array({"type": "number"}, description, minItems=length, maxItems=length)


CAMERA_CALIBRATION = _object(
    "foxglove.CameraCalibration",
    "Camera calibration parameters",
    {
        "timestamp": _time("Timestamp of calibration data"),
        "frame_id": {"type": "string", "description": "Camera frame (as RawImage.frame_id)"},
        "width": {"type": "integer", "minimum": 0, "description": "Image width"},
        "height": {"type": "integer", "minimum": 0, "description": "Image height"},
        "distortion_model": {
            "type": "string",
            "description": "plumb_bob (k1, k2, p1, p2, k3), rational_polynomial or kannala_brandt",
        },
        "D": _array({"type": "number"}, "Distortion parameters"),
        "K": _fixed(9, "Intrinsic camera matrix (3x3 row-major)"),
        "R": _fixed(9, "Rectification matrix (3x3 row-major)"),
        "P": _fixed(12, "Projection matrix (3x4 row-major)"),
    },
)

JOINT_STATE = _object(
    "foxglove.JointState",
    "The state of a single joint (revolute or prismatic).",
    {
        "name": {"type": "string", "description": "Joint name"},
        **{
            name: {"type": "number", "description": description}
            for name, description in (
                ("position", "rad for revolute joints"),
                ("velocity", "rad/s for revolute joints"),
                ("acceleration", "rad/s² for revolute joints"),
                ("effort", "N·m for revolute joints"),
            )
        },
    },
    required=["name"],
)

JOINT_STATES = _object(
    "foxglove.JointStates",
    "The state of a set of joints at a given time.",
    {
        "timestamp": _time("Timestamp of the joint states"),
        "joints": _array(JOINT_STATE, "Joint states"),
    },
)

#: Every schema the export writes, by its Foxglove name.
SCHEMAS: dict[str, Schema] = {
    s["title"]: s
    for s in (RAW_IMAGE, CAMERA_CALIBRATION, JOINT_STATES, FRAME_TRANSFORMS, SCENE_UPDATE)
}
