"""Named robot poses and their human form (degrees, in TOML files and on the command line).

A pose is a map joint id → angle (rad on the wire, deg at the human edge); joints it does not
name are 0. The TOML form has one table per part::

    [torso]
    torso_yaw = -10.49
    [right_arm]
    shoulder_pitch = -25.0
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from protocols.joints import PARTS, joint_id, split_joint_id

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: The seed's initial pose (deg): the head looks at the right hand, whose marker both eyes see.
SEED_START_POSE_DEG: dict[str, float] = {
    "torso/torso_yaw": -10.49,
    "right_arm/shoulder_pitch": -25.0,
    "right_arm/shoulder_roll": 22.14,
    "right_arm/shoulder_yaw": 5.40,
    "right_arm/elbow": 55.48,
    "right_arm/wrist_prosup": 45.0,
    "head/neck_pitch": -30.0,
    "head/neck_yaw": -28.8,
    "head/eyes_tilt": -20.0,
}

#: Soft ranges (deg) of the joints the seed's reaching moves, with head poses around the hand:
#: where tests draw reaching poses from.
REACHING_RANGES_DEG: dict[str, tuple[float, float]] = {
    "torso/torso_yaw": (-50, 45),
    "right_arm/shoulder_roll": (10, 150),
    "right_arm/shoulder_yaw": (-30, 70),
    "right_arm/elbow": (15, 100),
    "head/neck_pitch": (-35, 25),
    "head/neck_yaw": (-50, 50),
    "head/eyes_tilt": (-20, 5),
}


def radians(pose_deg: Mapping[str, float]) -> dict[str, float]:
    return {jid: math.radians(v) for jid, v in pose_deg.items()}


def check_pose(pose: Mapping[str, Any], where: str = "pose") -> dict[str, float]:
    """Validate a joint id → finite number map; raises ValueError naming the bad entry."""
    out: dict[str, float] = {}
    for jid, value in pose.items():
        try:
            split_joint_id(jid)
        except (ValueError, TypeError, AttributeError):
            raise ValueError(f"{where}: unknown joint {jid!r}") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}.{jid}: expected a number, got {type(value).__name__}")
        if not math.isfinite(value):
            raise ValueError(f"{where}.{jid}: not finite ({value})")
        out[jid] = float(value)
    return out


def pose_from_toml(path: str | Path) -> dict[str, float]:
    """A pose (deg) from a TOML file of ``[part]`` tables of ``joint = degrees``."""
    with open(path, "rb") as f:
        data = tomllib.load(f)
    flat: dict[str, Any] = {}
    for part, joints in data.items():
        if part not in PARTS or not isinstance(joints, dict):
            raise ValueError(f"{path}: [{part}] is not a part ({', '.join(PARTS)})")
        for joint, value in joints.items():
            flat[joint_id(part, joint)] = value
    return check_pose(flat, str(path))


def pose_from_assignments(items: Iterable[str]) -> dict[str, float]:
    """A pose (deg) from ``part/joint=deg`` strings (command-line form)."""
    flat: dict[str, Any] = {}
    for item in items:
        jid, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--joint {item!r}: expected part/joint=degrees")
        try:
            flat[jid] = float(value)
        except ValueError:
            raise ValueError(f"--joint {item!r}: {value!r} is not a number") from None
    return check_pose(flat, "--joint")
