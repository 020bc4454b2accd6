"""Parts and joint names in the iCub motor-board order."""

from __future__ import annotations

PARTS: dict[str, tuple[str, ...]] = {
    "torso": ("torso_yaw", "torso_roll", "torso_pitch"),
    "head": ("neck_pitch", "neck_roll", "neck_yaw", "eyes_tilt", "eyes_version", "eyes_vergence"),
    "right_arm": (
        "shoulder_pitch",
        "shoulder_roll",
        "shoulder_yaw",
        "elbow",
        "wrist_prosup",
        "wrist_pitch",
        "wrist_yaw",
    ),
    "left_arm": (
        "shoulder_pitch",
        "shoulder_roll",
        "shoulder_yaw",
        "elbow",
        "wrist_prosup",
        "wrist_pitch",
        "wrist_yaw",
    ),
}


def joint_id(part: str, joint: str) -> str:
    """The model-wide joint id ``"<part>/<joint>"`` used by :mod:`kinematics`."""
    return f"{part}/{joint}"


def split_joint_id(jid: str) -> tuple[str, str]:
    """``"right_arm/elbow"`` → ``("right_arm", "elbow")``; raises ValueError if malformed."""
    part, sep, joint = jid.partition("/")
    if not sep or part not in PARTS or joint not in PARTS[part]:
        raise ValueError(f"unknown joint id {jid!r}")
    return part, joint


ALL_JOINT_IDS: tuple[str, ...] = tuple(joint_id(p, j) for p, js in PARTS.items() for j in js)
