"""The wire contract: round trips, strict validation, JSON Schemas, fuzzed decoders."""

from __future__ import annotations

import contextlib
import math

import jsonschema
import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols import (
    MESSAGE_TYPES,
    Belief,
    EyeDetection,
    Image,
    JointCommand,
    JointState,
    Observation,
    ParameterChange,
    ProtocolError,
    Target,
    Touch,
    WorldTruth,
)
from protocols.rpc import RpcError, decode_reply, decode_request, encode_reply, encode_request
from protocols.services import (
    SUPERVISOR,
    WORLD_RPC,
    SetObject,
    StatusReply,
    SwapReply,
    UnitStatus,
)

EXAMPLES = [
    JointState(t=1.5, seq=3, names=["a", "b"], position=[0.1, -0.2], velocity=[0.0, 1.0]),
    JointCommand(t=0.0, seq=1, source="ai", mode="velocity", names=["elbow"], values=[0.1]),
    JointCommand(
        t=0.0, seq=2, source="ik", mode="position", names=["elbow"], values=[0.5], ref_speed=[0.2]
    ),
    Image(
        t=0.1,
        seq=4,
        frame_id="left",
        width=4,
        height=2,
        encoding="rgb8",
        data=bytes(24),
        K=[1.0, 0, 2, 0, 1, 1, 0, 0, 1],
    ),
    WorldTruth(t=0.1, seq=5, hand_right=[0.0, 0.1, 0.2], hand_left=[0, 0, 0], object=[1, 2, 3]),
    Touch(t=0.2, seq=6, force=1.5, contact=True),
    Observation(
        t=0.3, seq=7, left=EyeDetection(True, 10.0, 20.0, 3.0), right=EyeDetection(False), xyz=None
    ),
    Target(t=0.0, seq=8, space="3d", position=[-0.3, 0.1, 0.05]),
    ParameterChange(t=2.5, seq=1, controller="ai", name="sigma_p", value=0.5, previous=1.0),
    Belief(
        t=0.4,
        seq=9,
        controller="ai",
        space="3d",
        joints=["torso/torso_yaw"],
        mu=[0.1],
        mu_dot=[0.0],
        action=[0.0],
        encoders=[0.1],
        free_energy=1.0,
        error_proprio=[0.0],
        error_dynamics=[0.0],
        error_visual=[0.0, 0.0, 0.0],
    ),
]


def to_json_compatible(value):
    if isinstance(value, bytes):
        return value.hex()
    if isinstance(value, dict):
        return {k: to_json_compatible(v) for k, v in value.items()}
    if isinstance(value, list):
        return [to_json_compatible(v) for v in value]
    return value


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip_and_schema(message):
    payload = message.encode()
    assert type(message).decode(payload) == message
    wire = msgpack.unpackb(payload, raw=False)
    assert wire["v"] == 1
    jsonschema.validate(to_json_compatible(wire), type(message).json_schema())


def test_every_type_has_a_valid_schema():
    for cls in MESSAGE_TYPES.values():
        jsonschema.Draft202012Validator.check_schema(cls.json_schema())


def encode_raw(**fields) -> bytes:
    return msgpack.packb({"v": 1, **fields}, use_bin_type=True)


STATE = {"t": 0.0, "seq": 0, "names": ["a"], "position": [0.0], "velocity": [0.0]}
THREE = {**STATE, "names": ["a", "b", "c"], "position": [0.0] * 3, "velocity": [0.0] * 3}


def test_decoding_converts_what_it_accepts():
    # Integers are numbers; a list of them comes back as floats, a list of floats as it is.
    state = JointState.decode(encode_raw(**(THREE | {"position": [0, 1.5, 2]})))
    assert state.position == [0.0, 1.5, 2.0]
    assert all(type(x) is float for x in state.position)
    assert JointState.decode(JointState(**THREE).encode()) == JointState(**THREE)


@pytest.mark.parametrize(
    ("fields", "needle"),
    [
        ({**STATE, "position": [0.0, 1.0]}, "lengths differ"),
        ({**STATE, "position": ["x"]}, "position[0]"),
        ({**STATE, "position": [math.nan]}, "position[0]: not finite"),
        ({**STATE, "velocity": [math.inf]}, "velocity[0]: not finite"),
        # Only the item that fails is named, wherever it is in the list.
        (THREE | {"position": [0.0, 1.0, math.nan]}, "position[2]: not finite"),
        (THREE | {"names": ["a", "b", 3]}, "names[2]: expected a string, got int"),
        (THREE | {"velocity": [0.0, True, 0.0]}, "velocity[1]: expected a number, got bool"),
        ({k: v for k, v in STATE.items() if k != "names"}, "names: missing"),
        ({**STATE, "seq": 1.5}, "seq: expected an integer"),
        ({**STATE, "seq": True}, "seq: expected an integer"),
        ({**STATE, "names": ["a", "a"], "position": [0, 0], "velocity": [0, 0]}, "repeated"),
    ],
)
def test_bad_joint_state_names_the_problem(fields, needle):
    with pytest.raises(ProtocolError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        JointState.decode(encode_raw(**fields))


def test_version_and_garbage():
    with pytest.raises(ProtocolError, match="schema version"):
        JointState.decode(msgpack.packb({**STATE, "v": 2}))
    with pytest.raises(ProtocolError, match="not msgpack"):
        JointState.decode(b"\xc1\xc1")
    with pytest.raises(ProtocolError, match="expected a map"):
        JointState.decode(msgpack.packb([1, 2]))


def test_command_rules():
    base = {
        "t": 0.0,
        "seq": 0,
        "source": "s",
        "mode": "velocity",
        "names": ["elbow"],
        "values": [0.1],
    }
    with pytest.raises(ProtocolError, match="mode"):
        JointCommand.decode(encode_raw(**{**base, "mode": "torque"}))
    with pytest.raises(ProtocolError, match="ref_speed"):
        JointCommand.decode(encode_raw(**{**base, "ref_speed": [-1.0]}))
    cmd = JointCommand.decode(encode_raw(**{**base, "names": ["elbow", "nose"], "values": [0, 0]}))
    with pytest.raises(ProtocolError, match="nose"):
        cmd.check_part("right_arm")


def test_image_size_must_match_data():
    raw = EXAMPLES[3].to_dict()
    with pytest.raises(ProtocolError, match="data: 23 bytes"):
        Image.decode(encode_raw(**{**raw, "data": bytes(23)}))
    with pytest.raises(ProtocolError, match="K: expected 9"):
        Image.decode(encode_raw(**{**raw, "K": [1.0]}))


def test_extra_fields_are_ignored():
    assert JointState.decode(encode_raw(**STATE, extra="x")).names == ["a"]


def test_rpc_round_trip():
    req = decode_request(encode_request("set_object", position=[0.1, 0.2, 0.3]))
    assert req.op == "set_object"
    assert WORLD_RPC.parse(req) == SetObject(position=[0.1, 0.2, 0.3])
    with pytest.raises(ProtocolError, match=r"set_object\.position: expected 3 items, got 2"):
        WORLD_RPC.parse(decode_request(encode_request("set_object", position=[0.1, 0.2])))
    with pytest.raises(ProtocolError, match="op"):
        decode_request(msgpack.packb({"x": 1}))
    assert decode_reply(encode_reply(True, value=3))["value"] == 3
    with pytest.raises(RpcError, match="nope"):
        decode_reply(encode_reply(False, error="nope"))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=256))
def test_random_bytes_never_crash_a_decoder(payload):
    for cls in MESSAGE_TYPES.values():
        with contextlib.suppress(ProtocolError):
            cls.decode(payload)


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**63 - 1)
    | st.floats()
    | st.text(max_size=8)
    | st.binary(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from(sorted(MESSAGE_TYPES)),
    st.dictionaries(
        st.sampled_from(
            [
                "v",
                "t",
                "seq",
                "names",
                "position",
                "velocity",
                "source",
                "mode",
                "values",
                "data",
                "width",
                "height",
                "left",
                "right",
                "xyz",
                "K",
            ]
        ),
        json_values,
        max_size=10,
    ),
)
def test_random_maps_raise_only_protocol_errors(type_name, fields):
    with contextlib.suppress(ProtocolError):
        MESSAGE_TYPES[type_name].decode(msgpack.packb(fields, use_bin_type=True))


def test_declared_replies_round_trip_and_name_what_is_missing():
    unit = UnitStatus("arm", "running", 42, True, 0, 1.5, None, None, ["right_arm"], "aic")
    status = StatusReply("reach", "/runs/1", 7, None, {"right_arm": "arm"}, [unit])
    wire = decode_reply(encode_reply(True, **status.to_dict()))
    assert SUPERVISOR.parse_reply("status", wire) == status
    swap = SwapReply("reach", "arm", "ik", ["right_arm"], 1.0, 0.5, 0.01, 0.2)
    assert swap.to_dict()["from"] == "arm"  # a Python keyword on the wire
    assert SUPERVISOR.parse_reply("swap", swap.to_dict()) == swap
    with pytest.raises(ProtocolError, match=r"status reply\.units\[0\]\.state: 'dozing'"):
        bad_unit = {**unit.to_dict(), "state": "dozing"}
        SUPERVISOR.parse_reply("status", {**status.to_dict(), "units": [bad_unit]})
