"""``aicub export --foxglove``: schemas, counts, frames, markers (exact records), the
messages decoded with Foxglove's own published definitions."""

from __future__ import annotations

import importlib
import json
import math

import jsonschema
import numpy as np
import pytest
from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import Descriptor
from google.protobuf.descriptor_pool import DescriptorPool
from mcap.reader import make_reader

from components.analysis import foxglove
from components.recorder.writer import RecordWriter
from components.records.reader import Recording
from protocols import keys
from protocols.joints import PARTS
from protocols.messages import MESSAGE_TYPES, EyeDetection, Image, JointState, Observation
from tests.analysis_records import T0, Reach

FOXGLOVE_TOPICS = {
    "icubSim/cam/left": "foxglove.RawImage",
    "icubSim/cam/right": "foxglove.RawImage",
    "icubSim/cam/left/calibration": "foxglove.CameraCalibration",
    "icubSim/cam/right/calibration": "foxglove.CameraCalibration",
    "icubSim/torso/state": "foxglove.JointStates",
    "icubSim/head/state": "foxglove.JointStates",
    "icubSim/right_arm/state": "foxglove.JointStates",
    "icubSim/left_arm/state": "foxglove.JointStates",
    "tf": "foxglove.FrameTransforms",
    "markers/truth": "foxglove.SceneUpdate",
    "markers/vision": "foxglove.SceneUpdate",
    "markers/controllers/reach": "foxglove.SceneUpdate",
}

# --- Foxglove's own definitions ------------------------------------------------------------
#
# foxglove-schemas-protobuf is Foxglove's package of its message definitions (protobuf,
# generated from the one source of its schemas); the export is written by foxglove-sdk.
# Every Foxglove message of the export is decoded with the former.

TIME_TYPES = {"google.protobuf.Timestamp", "google.protobuf.Duration"}


def upstream_class(name: str):
    """Foxglove's published message class of ``foxglove.<Name>``."""
    short = name.removeprefix("foxglove.")
    return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2"), short)


def upstream(name: str) -> Descriptor:
    return upstream_class(name).DESCRIPTOR


def plain(message) -> dict:
    """A decoded protobuf message as plain data: every field (defaults too), times as
    {sec, nsec}, bytes as bytes, enums as their numbers."""
    out = {}
    for f in message.DESCRIPTOR.fields:
        value = getattr(message, f.name)
        if f.message_type is not None and f.message_type.full_name in TIME_TYPES:

            def convert(v):
                return {"sec": v.seconds, "nsec": v.nanos}
        elif f.message_type is not None:
            convert = plain
        else:

            def convert(v):
                return v

        out[f.name] = [convert(v) for v in value] if f.is_repeated else convert(value)
    return out


def file_descriptor(schema) -> Descriptor:
    """The message type a protobuf MCAP schema (a FileDescriptorSet) defines."""
    pool = DescriptorPool()
    for proto in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(proto)
    return pool.FindMessageTypeByName(schema.name)


def descriptor_problems(written: Descriptor, published: Descriptor, where: str) -> list[str]:
    """Where a written message type differs from Foxglove's: a field missing or added, another
    number, type or label (nested types compared alike)."""
    ours, theirs = written.fields_by_name, published.fields_by_name
    problems = [f"{where}: no field {n!r} upstream" for n in sorted(set(ours) - set(theirs))]
    problems += [f"{where}: upstream field {n!r} missing" for n in sorted(set(theirs) - set(ours))]
    for name in sorted(set(ours) & set(theirs)):
        a, b, at = ours[name], theirs[name], f"{where}.{name}"
        if (a.number, a.type, a.is_repeated) != (b.number, b.type, b.is_repeated):
            problems.append(f"{at}: number, type or label differs from upstream")
        elif a.message_type is not None and a.message_type.full_name not in TIME_TYPES:
            problems += descriptor_problems(a.message_type, b.message_type, at)
    return problems


def read_export(path):
    """topic → (schema name, encoding, [(log_time, message as plain data)]), the schemas'
    problems against Foxglove's definitions."""
    topics: dict[str, tuple[str, str, list]] = {}
    problems: list[str] = []
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.topic not in topics:
                topics[channel.topic] = (schema.name, channel.message_encoding, [])
                if channel.message_encoding == "protobuf":
                    written = file_descriptor(schema)
                    problems += descriptor_problems(written, upstream(schema.name), schema.name)
            if channel.message_encoding == "protobuf":
                decoded = plain(upstream_class(schema.name).FromString(message.data))
            else:
                decoded = json.loads(message.data)
            topics[channel.topic][2].append((message.log_time, decoded))
    return topics, problems


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fox")
    record = folder / "reach.mcap"
    counts = Reach(pixels=True).write(record)
    out = folder / "reach.foxglove.mcap"
    summary = foxglove.export_foxglove([record], out)
    return record, counts, out, summary


def test_foxglove_topics_are_foxglove_s_types_and_the_rest_json_valid_against_its_schema(exported):
    _, _, out, summary = exported
    topics, problems = read_export(out)
    assert problems == []  # the written schemas are Foxglove's published definitions
    for topic, name in FOXGLOVE_TOPICS.items():
        assert topics[topic][:2] == (name, "protobuf")
    with open(out, "rb") as f:
        schemas = {c.topic: f_schema for f_schema, c, _ in make_reader(f).iter_messages()}
    for topic, (name, encoding, messages) in topics.items():
        if not name.startswith("foxglove."):
            assert encoding == "json"
            schema = json.loads(schemas[topic].data)
            assert schema == MESSAGE_TYPES[name].json_schema()
            validator = jsonschema.Draft202012Validator(schema)
            for _, message in messages:
                validator.validate(message)
        assert summary.topics[topic] == (name, len(messages))
    written = sum(n for name, n in summary.topics.values() if name.startswith("foxglove."))
    assert written > 800


def test_the_upstream_check_finds_a_field_foxglove_does_not_have():
    image = descriptor_pb2.FileDescriptorProto()
    upstream("foxglove.RawImage").file.CopyToProto(image)
    for field in image.message_type[0].field:
        if field.name == "frame_id":
            field.name = "frameId"
    pool = DescriptorPool()
    for dependency in upstream("foxglove.RawImage").file.dependencies:
        proto = descriptor_pb2.FileDescriptorProto()
        dependency.CopyToProto(proto)
        pool.Add(proto)
    pool.Add(image)
    renamed = pool.FindMessageTypeByName("foxglove.RawImage")
    assert descriptor_problems(renamed, upstream("foxglove.RawImage"), "RawImage") == [
        "RawImage: no field 'frameId' upstream",
        "RawImage: upstream field 'frame_id' missing",
    ]


def test_the_export_keeps_every_message_of_the_record(exported):
    record, counts, out, summary = exported
    topics, _ = read_export(out)
    for key, count in counts.items():
        assert len(topics[key][2]) == count, key
    assert len(topics["icubSim/cam/left/calibration"][2]) == counts["icubSim/cam/left"]
    assert len(topics["tf"][2]) == 100  # one per state tick
    assert len(topics["markers/truth"][2]) == counts[keys.world_truth("icubSim")]
    assert len(topics["markers/vision"][2]) == 60
    assert len(topics["markers/controllers/reach"][2]) == 50 + 1  # beliefs and the target
    assert summary.left_out == {}
    with open(out, "rb") as f:
        metadata = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert metadata["aicub"] == {"aicub": "test"} and str(record) in metadata["export"]["sources"]


def test_messages_are_stamped_with_sim_time_and_images_keep_their_pixels(exported):
    record, _, out, _ = exported
    topics, _ = read_export(out)
    recorded = [m.message for m in Recording(record).messages(["icubSim/cam/left"])]
    images = topics["icubSim/cam/left"][2]
    for (log_time, exported_image), image in zip(images, recorded, strict=True):
        assert log_time == round(image.t * 1e9)
        stamp = exported_image["timestamp"]
        assert stamp["sec"] * 10**9 + stamp["nsec"] == log_time
        assert exported_image["data"] == image.data
        assert exported_image["frame_id"] == "left_eye" and exported_image["step"] == 960
    _, calibration = topics["icubSim/cam/left/calibration"][2][0]
    assert calibration["K"] == recorded[0].K
    assert calibration["P"][3] == calibration["P"][7] == 0.0
    _, truth = topics["markers/truth"][2][3]
    assert truth["entities"][0]["timestamp"] == {"sec": 0, "nsec": 30_000_000}


def quaternion_matrix(q: dict) -> np.ndarray:
    """The rotation of a unit quaternion (Hamilton, x y z w), written out."""
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def state_record(path, poses_deg: list[dict[str, float]]) -> None:
    """All parts' states, one tick per pose (joint id → deg), 10 ms apart."""
    writer = RecordWriter(path)
    for i, pose in enumerate(poses_deg):
        for part, names in PARTS.items():
            position = [math.radians(pose.get(f"{part}/{n}", 0.0)) for n in names]
            state = JointState(i / 100, i, list(names), position, [0.0] * len(names))
            writer.write(keys.state("icubSim", part), T0 + i * 10**7, state.encode())
    writer.close()


def test_robot_frames_match_the_reference_table(tmp_path):
    """Sanity values (v1, torso 0): right palm with all joints 0 at (−0.0108, 0.0941, −0.1768),
    at the demo home pose at (−0.2982, 0.2105, 0.0292); eyes at (−0.0628, ±0.034, 0.3408)
    looking forward (−x of the root frame), image x to the robot's right (+y)."""
    home = {"right_arm/shoulder_pitch": -30, "right_arm/shoulder_roll": 30, "right_arm/elbow": 45}
    record = tmp_path / "poses.mcap"
    state_record(record, [{}, home])
    out = tmp_path / "poses.foxglove.mcap"
    foxglove.export_foxglove([record], out)
    ticks = [m for _, m in read_export(out)[0]["tf"][2]]
    assert len(ticks) == 2
    zero = {tf["child_frame_id"]: tf for tf in ticks[0]["transforms"]}
    assert {tf["parent_frame_id"] for tf in zero.values()} == {"root"}

    def position(tf):
        return [tf["translation"][a] for a in "xyz"]

    assert position(zero["right_palm"]) == pytest.approx([-0.0108, 0.0941, -0.1768], abs=1e-4)
    assert position(zero["left_palm"]) == pytest.approx([-0.0108, -0.0941, -0.1768], abs=1e-4)
    assert position(zero["right_eye"]) == pytest.approx([-0.0628, 0.034, 0.3408], abs=1e-4)
    assert position(zero["left_eye"]) == pytest.approx([-0.0628, -0.034, 0.3408], abs=1e-4)
    for eye in ("left_eye", "right_eye"):
        rotation = quaternion_matrix(zero[eye]["rotation"])
        np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(rotation[:, 2], [-1, 0, 0], atol=1e-9)  # optical axis
        np.testing.assert_allclose(rotation[:, 0], [0, 1, 0], atol=1e-9)  # image u
    moved = {tf["child_frame_id"]: tf for tf in ticks[1]["transforms"]}
    assert position(moved["right_palm"]) == pytest.approx([-0.2982, 0.2105, 0.0292], abs=1e-4)
    assert position(moved["left_palm"]) == position(zero["left_palm"])


def test_markers_follow_what_was_seen_and_delete_what_was_not(tmp_path):
    record = tmp_path / "seen.mcap"
    writer = RecordWriter(record)
    seen = EyeDetection(True, 100.0, 120.0, 5.0)
    unseen = EyeDetection(False)
    for i, (left, xyz) in enumerate(((seen, [-0.3, 0.1, 0.05]), (unseen, None))):
        obs = Observation(i / 30, i, left, left, xyz)
        writer.write(keys.VISION_HAND, T0 + i, obs.encode())
    writer.write("aicub/liveliness", T0 + 5, b"\x82\xa9component\xa3sim\xa5alive\xc3")
    writer.write("some/unknown/key", T0 + 6, b"\x01")
    writer.close()
    out = tmp_path / "seen.foxglove.mcap"
    summary = foxglove.export_foxglove([record], out)
    updates = [m for _, m in read_export(out)[0]["markers/vision"][2]]
    sphere = updates[0]["entities"][0]
    assert sphere["id"] == "vision/hand" and sphere["frame_id"] == "root"
    pose = sphere["spheres"][0]["pose"]["position"]
    assert [pose[a] for a in "xyz"] == [-0.3, 0.1, 0.05]
    assert updates[1] == {
        "deletions": [
            {"timestamp": {"sec": 0, "nsec": 33_333_333}, "type": 0, "id": "vision/hand"}
        ],
        "entities": [],
    }
    assert summary.left_out == {
        "aicub/liveliness: no message type, so no sim time": 1,
        "some/unknown/key: no message type, so no sim time": 1,
    }


def test_a_message_before_sim_time_zero_is_left_out_and_counted(tmp_path):
    """MCAP and Foxglove times are unsigned: a negative sim time cannot be exported."""
    record = tmp_path / "early.mcap"
    writer = RecordWriter(record)
    image = Image(0.5, 0, "left_eye", 2, 1, "rgb8", bytes(6), [1.0, 0, 1, 0, 1, 1, 0, 0, 1])
    writer.write("icubSim/cam/left", T0, image.encode())
    early = Image(-0.5, 1, "left_eye", 2, 1, "rgb8", bytes(6), [1.0, 0, 1, 0, 1, 1, 0, 0, 1])
    writer.write("icubSim/cam/left", T0 + 1, early.encode())
    writer.close()
    summary = foxglove.export_foxglove([record], tmp_path / "early.foxglove.mcap")
    assert summary.topics["icubSim/cam/left"] == ("foxglove.RawImage", 1)
    assert summary.left_out == {"icubSim/cam/left: negative sim time": 1}


def test_cli_needs_the_format_and_another_output(exported, tmp_path, capsys):
    record = exported[0]
    with pytest.raises(SystemExit) as exit_info:
        foxglove.main([str(record), "-o", str(tmp_path / "x.mcap")])
    assert exit_info.value.code == 2
    assert "--foxglove" in capsys.readouterr().err
    assert foxglove.main([str(record), "--foxglove", "-o", str(record)]) == 1
    assert "the output must differ from the record" in capsys.readouterr().err
    out = tmp_path / "sub" / "fox.mcap"
    assert foxglove.main([str(record), "--foxglove", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "tf" in printed and "foxglove.FrameTransforms" in printed and out.is_file()
