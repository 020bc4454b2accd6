"""What each component of the stack reads, and payloads it must refuse on each of those keys.

The corpora come from :func:`support.faults.malformed` (garbage, a memory bomb, another schema
version, every one-field mutation of a valid example) plus what only that receiver refuses:
unknown joints, a joint of another part, intrinsics OpenCV cannot use, a target in the wrong
space; the bad rpc requests are garbage, unknown operations and each operation's wrong
arguments. Every payload here is one the receiver must count as a rejection.
"""

from __future__ import annotations

import msgpack

from kinematics.camera import ICUB_SIM_CAMERA
from protocols import keys
from protocols.joints import PARTS
from protocols.messages import EyeDetection, Image, JointCommand, JointState, Observation, Target
from protocols.rpc import encode_request
from support.faults import GARBAGE, malformed

ROBOT = keys.DEFAULT_ROBOT

#: What each controller reads (they have no rpc: their counts are in their logs).
CONTROLLER_KEYS = {
    "head": [keys.state(ROBOT, "head"), keys.state(ROBOT, "torso"), keys.VISION_OBJECT],
    "arm_ai": [
        keys.state(ROBOT, "torso"),
        keys.state(ROBOT, "right_arm"),
        keys.VISION_HAND,
        keys.VISION_OBJECT,
        keys.target("arm_ai"),
        keys.skin(ROBOT, "right_hand"),
    ],
}

SIM_K = ICUB_SIM_CAMERA.matrix.ravel().tolist()


#: The sender whose command key the bad commands come on.
FUZZ_SOURCE = "fuzz"


def command_corpus(part: str) -> list[tuple[str, bytes]]:
    """Bad commands for ``part``, sent on the command key of :data:`FUZZ_SOURCE`."""
    example = JointCommand(0.0, 0, FUZZ_SOURCE, "velocity", [PARTS[part][0]], [0.0])
    unknown = JointCommand(0.0, 0, FUZZ_SOURCE, "velocity", ["nose"], [0.1])
    other_arm = "right_arm" if part != "right_arm" else "torso"
    wrong_part = JointCommand(0.0, 0, FUZZ_SOURCE, "velocity", [PARTS[other_arm][0]], [0.1])
    if PARTS[other_arm][0] in PARTS[part]:  # both arms share joint names
        wrong_part = unknown
    posing = JointCommand(0.0, 0, "arm_ai", "velocity", [PARTS[part][0]], [0.1])
    return malformed(
        example,
        [
            ("unknown joint", unknown.encode()),
            ("other part", wrong_part.encode()),
            ("another sender's source", posing.encode()),
        ],
    )


def image_corpus() -> list[tuple[str, bytes]]:
    def image(K: list[float], D: list[float] | None = None) -> bytes:
        return Image(0.0, 0, "left", 4, 2, "rgb8", bytes(24), K, D).encode()

    skewed = [*SIM_K[:1], 3.0, *SIM_K[2:]]
    extra = [
        ("skewed K", image(skewed)),
        ("zero focal length", image([0.0, 0, 160, 0, 0.0, 120, 0, 0, 1])),
        ("3 distortion coefficients", image(SIM_K, [0.1, 0.2, 0.3])),
    ]
    return malformed(Image.decode(image(SIM_K)), extra)


def state_corpus(part: str) -> list[tuple[str, bytes]]:
    example = JointState(0.0, 0, [PARTS[part][0]], [0.0], [0.0])
    other = "shoulder_pitch" if part in ("head", "torso") else "neck_pitch"
    unknown = JointState(0.0, 0, [other], [0.0], [0.0])
    return malformed(example, [("joint of another part", unknown.encode())])


def observation_corpus() -> list[tuple[str, bytes]]:
    seen = EyeDetection(True, 160.0, 120.0, 8.0, False)
    return malformed(Observation(0.0, 0, seen, EyeDetection(False), [-0.3, 0.1, 0.1]))


def target_corpus() -> list[tuple[str, bytes]]:
    pixel = Target(0.0, 0, "2d", [160.0, 120.0])  # the arm controller works in 3-D
    return malformed(Target(0.0, 0, "3d", [-0.3, 0.1, 0.1]), [("2d target", pixel.encode())])


def bad_requests(extra: list[dict]) -> list[bytes]:
    generic = [p for _, p in GARBAGE] + [
        msgpack.packb({"no_op": 1}),
        msgpack.packb({"op": 7}),
        msgpack.packb({"op": ""}),
        encode_request("no_such_op"),
    ]
    return generic + [msgpack.packb(r) for r in extra]


PART_REQUESTS = [
    {"op": "set_active_source"},
    {"op": "set_active_source", "source": 5},
    {"op": "info", "log": "all"},
    {"op": "info", "log": True},
]
WORLD_REQUESTS = [
    {"op": "set_object"},
    {"op": "set_object", "position": [0.1, float("nan"), 0.2]},
    {"op": "set_object", "position": [0.1, 0.2]},
    {"op": "set_object", "waypoints": "here", "times": [0.0]},
    {"op": "set_object", "waypoints": [[0, 0, 0], [1, 1]], "times": [0.0, 1.0]},
    {"op": "set_object", "waypoints": [[0, 0, 0], [0, 0, 1]], "times": [1.0, 0.0]},
    {"op": "set_object", "waypoints": [[0, 0, 0], [0, 0, 1]], "times": [0.0]},
    {"op": "set_object", "waypoints": [], "times": []},
    {"op": "set_marker_offset", "arm": "middle", "offset": [0, 0, 0]},
    {"op": "set_marker_offset", "arm": "right", "offset": [0, 0, float("inf")]},
    {"op": "reset", "pose": "home"},
    {"op": "reset", "pose": {"right_arm/nose": 0.1}},
    {"op": "reset", "pose": {"right_arm/elbow": float("nan")}},
    {"op": "reset", "pose": {"right_arm/elbow": "bent"}},
]
SUPERVISOR_REQUESTS = [
    {"op": "start"},
    {"op": "stop", "name": "nobody"},
    {"op": "restart", "name": 3},
    {"op": "swap", "part": "tail", "kind": "ik"},
    {"op": "swap"},
]
