"""Bad input, property-based: every decoder of ``protocols/`` and the validators components add.

``tests/test_protocols.py`` fuzzes the decoders with random bytes and random maps; here the
input is *almost* right: a valid message of every type (generated) with one field mutated —
missing, null, of the wrong type, NaN/±inf, a fixed-length list of the wrong length — or with
extra fields, huge lengths, unknown joint names, unknown rpc operations. The properties:

- a valid message round-trips exactly, and extra fields do not change it;
- a mutated one raises ProtocolError (never anything else), and the error names the field's
  path (``position[2]``, ``left.u``), so a log line says what was wrong;
- no payload, however it is built, costs a decoder more than a bounded amount of memory and
  time (a 15 MB payload of nested empty lists once expanded to 1 GB in 5 s).
"""

from __future__ import annotations

import dataclasses
import math
import time

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from components.vision.detection import SIM_HAND, SIM_OBJECT
from components.vision.observe import Observer
from components.vision.service import VisionService
from components.vision.sync import ImagePair
from kinematics import nominal_model
from kinematics.camera import ICUB_SIM_CAMERA
from protocols import MESSAGE_TYPES, ProtocolError
from protocols.codec import MAX_PAYLOAD
from protocols.joints import PARTS
from protocols.messages import (
    FAULT_KINDS,
    Belief,
    ExperimentEvent,
    EyeDetection,
    Image,
    JointCommand,
    JointState,
    Observation,
    ParameterChange,
    SensorFault,
    Target,
    Touch,
    WorldTruth,
)
from protocols.rpc import Request, decode_request, encode_request
from protocols.services import (
    PART_RPC,
    RECORDER_STATUS,
    REPLAY_CONTROL,
    SUPERVISOR,
    VISION,
    WORLD_RPC,
    SetObject,
)
from support.faults import mutated, mutations

SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# --- valid messages of every type --------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)
times = st.floats(min_value=0.0, max_value=1e6)
seqs = st.integers(min_value=0, max_value=2**63 - 1)
short_text = st.text(min_size=1, max_size=12)


def vectors(n: int) -> st.SearchStrategy[list[float]]:
    return st.lists(finite, min_size=n, max_size=n)


@st.composite
def joint_states(draw) -> JointState:
    names = draw(st.lists(short_text, max_size=8, unique=True))
    n = len(names)
    effort = draw(st.none() | vectors(n))
    return JointState(draw(times), draw(seqs), names, draw(vectors(n)), draw(vectors(n)), effort)


@st.composite
def joint_commands(draw) -> JointCommand:
    names = draw(st.lists(short_text, min_size=1, max_size=8, unique=True))
    n = len(names)
    speeds = st.lists(st.floats(min_value=1e-6, max_value=1e3), min_size=n, max_size=n)
    return JointCommand(
        draw(times),
        draw(seqs),
        draw(short_text),
        draw(st.sampled_from(["velocity", "position"])),
        names,
        draw(vectors(n)),
        draw(st.none() | speeds),
    )


@st.composite
def images(draw) -> Image:
    width, height = draw(st.integers(1, 16)), draw(st.integers(1, 16))
    data = draw(st.binary(min_size=width * height * 3, max_size=width * height * 3))
    D = draw(st.none() | st.lists(finite, max_size=5))
    return Image(draw(times), draw(seqs), "left", width, height, "rgb8", data, draw(vectors(9)), D)


@st.composite
def eye_detections(draw) -> EyeDetection:
    if not draw(st.booleans()):
        return EyeDetection(visible=False)
    return EyeDetection(
        True, draw(finite), draw(finite), draw(finite), draw(st.none() | st.booleans())
    )


@st.composite
def observations(draw) -> Observation:
    xyz = draw(st.none() | vectors(3))
    return Observation(draw(times), draw(seqs), draw(eye_detections()), draw(eye_detections()), xyz)


@st.composite
def targets(draw) -> Target:
    space = draw(st.sampled_from(["3d", "2d"]))
    return Target(draw(times), draw(seqs), space, draw(vectors(3 if space == "3d" else 2)))


@st.composite
def beliefs(draw) -> Belief:
    joints = draw(st.lists(short_text, min_size=1, max_size=10, unique=True))
    n = len(joints)
    optional = st.none() | vectors(3)
    return Belief(
        draw(times),
        draw(seqs),
        draw(short_text),
        draw(st.sampled_from(["3d", "2d", "joint"])),
        joints,
        *(draw(vectors(n)) for _ in range(4)),
        draw(finite),
        draw(vectors(n)),
        draw(vectors(n)),
        *(draw(optional) for _ in range(4)),
    )


@st.composite
def experiment_events(draw) -> ExperimentEvent:
    kinds = ["start", "trial_start", "trial_end", "event", "end"]
    return ExperimentEvent(
        draw(times),
        draw(seqs),
        draw(short_text),
        draw(st.sampled_from(kinds)),
        draw(st.integers(-1, 1000)),
        draw(st.text(max_size=8)),
        draw(st.none() | st.sampled_from(["3d", "2d"])),
        draw(st.none() | vectors(3)),
        draw(st.text(max_size=8)),
    )


@st.composite
def sensor_faults(draw) -> SensorFault:
    names = st.none() | st.lists(short_text, min_size=1, max_size=3)
    return SensorFault(
        draw(times),
        draw(seqs),
        draw(st.integers(1, 1000)),
        draw(st.sampled_from(FAULT_KINDS)),
        draw(st.sampled_from(["onset", "end"])),
        *(draw(names) for _ in range(3)),
        *(draw(st.none() | finite) for _ in range(3)),
        draw(st.sampled_from(["", "expired", "cleared", "reset"])),
    )


VALID: dict[str, st.SearchStrategy] = {
    "JointState": joint_states(),
    "JointCommand": joint_commands(),
    "Image": images(),
    "WorldTruth": st.builds(WorldTruth, times, seqs, vectors(3), vectors(3), vectors(3)),
    "Touch": st.builds(Touch, times, seqs, st.floats(0, 1e3), st.booleans()),
    "Observation": observations(),
    "Target": targets(),
    "Belief": beliefs(),
    "ExperimentEvent": experiment_events(),
    "ParameterChange": st.builds(
        ParameterChange, times, seqs, short_text, short_text, finite, finite
    ),
    "SensorFault": sensor_faults(),
}


def test_every_message_type_has_a_generator():
    assert set(VALID) == set(MESSAGE_TYPES)


any_message = st.sampled_from(sorted(VALID)).flatmap(lambda name: VALID[name])


@SETTINGS
@given(any_message, st.dictionaries(st.text(max_size=8), seqs | st.text(), max_size=4))
def test_valid_messages_round_trip_and_extra_fields_change_nothing(message, extra):
    cls = type(message)
    assert cls.decode(message.encode()) == message
    fields = {f.name for f in dataclasses.fields(cls)} | {"v"}
    wire = {"v": cls.version, **{k: v for k, v in extra.items() if k not in fields}}
    wire |= message.to_dict()
    assert cls.decode(msgpack.packb(wire, use_bin_type=True)) == message


# --- one field mutated -------------------------------------------------------------------------


@SETTINGS
@given(any_message, st.data())
def test_one_wrong_field_is_refused_naming_its_path(message, data):
    cls = type(message)
    wire = {"v": cls.version, **message.to_dict()}
    path, value = data.draw(st.sampled_from(mutations(cls, message.to_dict())), label="mutation")
    payload = msgpack.packb(mutated(wire, path, value), use_bin_type=True)
    with pytest.raises(ProtocolError) as raised:
        cls.decode(payload)
    top = path.split(".")[0].split("[")[0]
    assert path.split("[")[0] in str(raised.value) or (
        "lengths differ" in str(raised.value) and top in str(raised.value)
    ), f"{path} = {value!r}: {raised.value}"


def test_a_nested_record_that_breaks_its_own_rule_is_named():
    wire = Observation(0.0, 0, EyeDetection(False), EyeDetection(False)).to_dict()
    wire["right"] = {"visible": True, "u": 1.0, "v": 2.0}  # no radius
    with pytest.raises(ProtocolError, match="right: visible detection needs u, v and radius"):
        Observation.decode(msgpack.packb({"v": 1, **wire}))


@pytest.mark.parametrize("version", [None, 0, 2, "1", 1.0000001])
def test_a_wrong_schema_version_is_refused(version):
    wire = {"v": version, **Touch(0.0, 0, 1.0, True).to_dict()}
    with pytest.raises(ProtocolError, match="v: expected schema version 1"):
        Touch.decode(msgpack.packb(wire))


# --- huge lengths: bounded cost ----------------------------------------------------------------

BOMBS = {
    # 15 MB of empty lists: msgpack alone would build 15 million Python lists (about 1 GB)
    "nested empty lists": lambda: msgpack.packb({"v": 1, "values": [[]] * 15_000_000}),
    "a 1.5-million-item list": lambda: msgpack.packb({"v": 1, "values": [0.1] * 1_500_000}),
    "a 1-million-key map": lambda: msgpack.packb({str(i): 0 for i in range(1_000_000)}),
    "deep nesting": lambda: b"\x91" * 100_000 + b"\xc0",
}


@pytest.mark.parametrize("bomb", sorted(BOMBS))
def test_huge_payloads_are_refused_within_bounded_time(bomb):
    payload = BOMBS[bomb]()
    assert len(payload) <= MAX_PAYLOAD
    for cls in (JointCommand, JointState, Image, Belief):
        start = time.process_time()
        with pytest.raises(ProtocolError, match="not msgpack or beyond the size limits"):
            cls.decode(payload)
        assert time.process_time() - start < 0.5, f"{cls.__name__} took too long on {bomb}"
    with pytest.raises(ProtocolError, match="request: not msgpack or beyond"):
        decode_request(payload)


def test_payloads_beyond_the_size_limit_are_refused_unread():
    payload = b"\x00" * (MAX_PAYLOAD + 1)
    with pytest.raises(ProtocolError, match=f"exceeds {MAX_PAYLOAD}"):
        Image.decode(payload)


def test_the_largest_legitimate_messages_still_decode():
    """The bounds leave room for what the stack sends: a 640×480 image, a Belief over every
    joint of the robot, a long world waypoint list."""
    image = Image(0.0, 0, "left", 640, 480, "rgb8", bytes(640 * 480 * 3), [1.0] * 9, [0.0] * 14)
    assert Image.decode(image.encode()) == image
    joints = [f"{p}/{j}" for p, js in PARTS.items() for j in js]
    n = len(joints)
    belief = Belief(0.0, 0, "ai", "3d", joints, *[[0.0] * n] * 4, 1.0, [0.0] * n, [0.0] * n)
    assert Belief.decode(belief.encode()) == belief
    waypoints = [[0.1, 0.2, 0.3]] * 200
    request = decode_request(encode_request("set_object", waypoints=waypoints, times=[0.0] * 200))
    assert len(request.args["waypoints"]) == 200


# --- unknown names -----------------------------------------------------------------------------


@SETTINGS
@given(
    st.sampled_from(sorted(PARTS)),
    st.lists(short_text, min_size=1, max_size=6, unique=True),
)
def test_commands_naming_joints_of_no_part_are_refused(part, names):
    assume(any(n not in PARTS[part] for n in names))
    cmd = JointCommand(0.0, 0, "s", "velocity", names, [0.0] * len(names))
    with pytest.raises(ProtocolError, match=f"names: unknown joints of {part}"):
        JointCommand.decode(cmd.encode()).check_part(part)


@SETTINGS
@given(st.data())
def test_vision_refuses_states_naming_joints_of_another_part(data):
    """Names of other parts, unknown names, or only some of the part's joints (a head state
    naming ``neck_pitch`` alone would set the other five to 0): refused, naming the problem;
    all of the part's joints, in any order, accepted."""
    part = data.draw(st.sampled_from(["head", "torso"]))
    joint = short_text | st.sampled_from(PARTS[part])
    names = data.draw(st.lists(joint, min_size=1, max_size=len(PARTS[part]) + 1, unique=True))
    state = JointState.decode(
        JointState(0.0, 0, names, [0.0] * len(names), [0.0] * len(names)).encode()
    )
    validate = VisionService._state_validator(part)
    if any(n not in PARTS[part] for n in names):
        with pytest.raises(ProtocolError, match=f"names: unknown joints of {part}"):
            validate(f"icubSim/{part}/state", state)
    elif set(names) != set(PARTS[part]):
        with pytest.raises(ProtocolError, match=f"names: missing joints of {part}"):
            validate(f"icubSim/{part}/state", state)
    else:
        validate(f"icubSim/{part}/state", state)


def test_vision_refuses_a_head_state_naming_one_joint_and_takes_a_reordered_full_one():
    validate = VisionService._state_validator("head")
    partial = JointState(0.0, 0, ["neck_pitch"], [0.3], [0.0])
    with pytest.raises(ProtocolError, match=r"names: missing joints of head: \['neck_roll'"):
        validate("icubSim/head/state", partial)
    names = list(reversed(PARTS["head"]))
    validate("icubSim/head/state", JointState(0.0, 0, names, [0.0] * 6, [0.0] * 6))


rpc_values = st.none() | st.booleans() | finite | st.text(max_size=6) | st.lists(finite, max_size=4)


@SETTINGS
@given(st.dictionaries(st.text(max_size=8), rpc_values, max_size=5))
def test_requests_decode_or_say_what_is_missing(fields):
    payload = msgpack.packb(fields)
    if isinstance(fields.get("op"), str):
        request = decode_request(payload)
        assert request.op == fields["op"] and "op" not in request.args
    else:
        with pytest.raises(
            ProtocolError, match="request: expected a msgpack map with a string 'op'"
        ):
            decode_request(payload)


@SETTINGS
@given(rpc_values)
def test_request_arguments_are_checked_and_named(value):
    request = Request("set_object", {"position": value})
    good = isinstance(value, list) and len(value) == 3 and all(math.isfinite(x) for x in value)
    if good:
        assert WORLD_RPC.parse(request) == SetObject(position=[float(x) for x in value])
    else:
        with pytest.raises(ProtocolError, match=r"set_object(\.position|: expected 'position')"):
            WORLD_RPC.parse(request)
    marker = Request("set_marker_offset", {"arm": value, "offset": [0.0, 0.0, 0.0]})
    if not isinstance(value, str):
        with pytest.raises(ProtocolError, match=r"set_marker_offset\.arm: "):
            WORLD_RPC.parse(marker)


@pytest.mark.parametrize(
    ("service", "op", "args", "needle"),
    [
        (PART_RPC, "explode", {}, "op: unknown operation 'explode' (part rpc knows: info, "),
        (PART_RPC, "info", {"log": True}, "info.log: expected an integer, got bool"),
        (PART_RPC, "set_active_source", {}, "set_active_source.source: missing field"),
        (PART_RPC, "set_active_source", {"source": 3}, "set_active_source.source: expected a"),
        (
            PART_RPC,
            "set_active_source",
            {"source": "a", "handover": 1},
            "set_active_source.handover: expected true or false, got int",
        ),
        (WORLD_RPC, "set_object", {"waypoints": [[0, 0, 0]]}, "set_object: times: missing"),
        (
            WORLD_RPC,
            "set_object",
            {"waypoints": [[0, 0]], "times": [1.0]},
            "set_object: waypoints[0]: expected 3 items",
        ),
        (
            WORLD_RPC,
            "set_object",
            {"waypoints": [[0, 0, 0]], "times": [1.0, 2.0]},
            "set_object: times: expected 1 items",
        ),
        (WORLD_RPC, "reset", {"pose": [1.0]}, "reset.pose: expected a map, got list"),
        (WORLD_RPC, "reset", {"pose": {"right_arm/knee": 0.3}}, "unknown joint 'right_arm/knee'"),
        (
            WORLD_RPC,
            "reset",
            {"pose": {"head/neck_yaw": "x"}},
            "reset.pose.head/neck_yaw: expected",
        ),
        (VISION, "status", {}, "op: unknown operation 'status' (vision/rpc knows: info)"),
        (
            RECORDER_STATUS,
            "flush",
            {},
            "op: unknown operation 'flush' (recorder/<name>/status knows: status)",
        ),
        (REPLAY_CONTROL, "rewind", {}, "op: unknown operation 'rewind' (replay/<name>/control"),
        (REPLAY_CONTROL, "seek", {}, "seek.offset: missing field"),
        (REPLAY_CONTROL, "seek", {"offset": "soon"}, "seek.offset: expected a number, got str"),
        (REPLAY_CONTROL, "rate", {"value": float("nan")}, "rate.value: not finite"),
        (REPLAY_CONTROL, "step", {"count": 1.5}, "step.count: expected an integer, got float"),
        (SUPERVISOR, "start", {"name": ""}, "start: name: must not be empty"),
        (
            SUPERVISOR,
            "swap",
            {"part": "tail", "controller": "ik"},
            "swap: part: unknown part 'tail'",
        ),
    ],
)
def test_declared_operations_name_the_field_at_fault(service, op, args, needle):
    with pytest.raises(ProtocolError) as caught:
        service.parse(Request(op, args))
    assert needle in str(caught.value)


# --- images that decode but are not what they claim --------------------------------------------


def marker_image(K: list[float], D: list[float] | None) -> Image:
    """A 320×240 frame with the hand marker's colour as a disc in the middle."""
    import cv2

    rgb = np.full((240, 320, 3), 40, np.uint8)
    cv2.circle(rgb, (160, 120), 10, (255, 200, 0), -1)  # yellow: inside SIM_HAND's range
    return Image(1.0, 0, "left", 320, 240, "rgb8", rgb.tobytes(), K, D)


OBSERVER = Observer(nominal_model(), [SIM_HAND, SIM_OBJECT])
SIM_K = ICUB_SIM_CAMERA.matrix.ravel().tolist()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the overflows the test provokes
@SETTINGS
@given(
    st.sampled_from([0.0, 1e-300, 1e-3, 1.0, 257.0, 1e6, 1e300]),
    st.sampled_from([0.0, 160.0, 1e300, -1e300]),
    st.none() | st.lists(st.sampled_from([0.0, 0.1, -0.3, 1e300]), max_size=16),
)
def test_vision_turns_any_decodable_pair_into_valid_observations_or_a_protocol_error(f, c, D):
    """A focal length, principal point or distortion that OpenCV or the maths cannot use is
    bad input like any other: refused with ProtocolError (counted by the service), never an
    exception that ends the vision worker, never a NaN published downstream."""
    K = [f, 0.0, c, 0.0, f, 120.0, 0.0, 0.0, 1.0]
    image = Image.decode(marker_image(K, D).encode())
    try:
        seen = OBSERVER.observe(ImagePair(1.0, image, image), {})
    except ProtocolError as exc:
        assert "K" in str(exc) or "D" in str(exc)
        return
    for s in seen.values():
        assert Observation.decode(s.observation.encode()) == s.observation


def test_the_simulator_camera_sees_the_marker():
    """The property above is not vacuous: with the simulator's K the disc is detected."""
    image = marker_image(SIM_K, None)
    hand = OBSERVER.observe(ImagePair(1.0, image, image), {})["hand"].observation
    assert hand.left.visible and abs(hand.left.u - 160.5) < 1.0
