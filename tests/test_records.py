"""Recorder files and the records reader, without a bus: real MCAP files on disk."""

from __future__ import annotations

import json
import shutil

import msgpack
import pytest
from mcap.reader import make_reader

from components.recorder import process as recorder_process
from components.recorder.queue import ReceiveQueue
from components.recorder.recorder import Recorder
from components.recorder.writer import RecordWriter, RotatingWriter, Rotation, liveliness_payload
from components.records import info, repair
from components.records.layout import LIVELINESS_TOPIC, MESSAGE_ENCODING, SCHEMA_ENCODING
from components.records.reader import Recording
from protocols.keys import message_type_for
from protocols.messages import (
    MESSAGE_TYPES,
    Belief,
    ExperimentEvent,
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
from support.synthetic import SystemTraffic

T0 = 1_700_000_000 * 10**9  # log times on the Unix epoch, ns


@pytest.fixture(scope="module")
def traffic() -> SystemTraffic:
    return SystemTraffic(frames=6)


def write_run(path, traffic, duration=1.0, flush_every=None, extra=()):
    """Write ``duration`` s of system traffic (log time = T0 + sim time + 1 ms); returns the
    (key, log_time, payload) list written, and the writer left open."""
    writer = RecordWriter(path, {"aicub": {"aicub": "test"}, "run": {"experiment": "unit"}})
    written = []
    for n, item in enumerate(traffic.messages(duration)):
        log_time = T0 + round(item.t * 1e9) + 1_000_000 + n  # strictly increasing
        payload = item.message.encode()
        writer.write(item.key, log_time, payload)
        written.append((item.key, log_time, payload))
        if flush_every and n % flush_every == flush_every - 1:
            writer.flush()
    for key, payload in extra:
        log_time = written[-1][1] + 1
        writer.write(key, log_time, payload)
        written.append((key, log_time, payload))
    return writer, written


def test_key_layout_picks_message_types():
    expect = {
        "icubSim/torso/state": JointState,
        "icubSim/right_arm/command/arm_ai": JointCommand,
        "icubSim/right_arm/command": None,  # a command key names its sender
        "icubSim/cam/left": Image,
        "icubSim/world/truth": WorldTruth,
        "icubSim/world/faults": SensorFault,
        "icubSim/skin/right_hand": Touch,
        "vision/hand": Observation,
        "controllers/aif_arm/belief": Belief,
        "controllers/ik/target": Target,
        "controllers/ik/param_changes": ParameterChange,
        "replayed/icubSim/head/state": JointState,  # remapped keys keep their type
        "icubSim/world/rpc": None,
        "something/else": None,
        "controllers/aif_arm/status": None,
        "experiments/reach/events": ExperimentEvent,
        "experiments/reach/other": None,
    }
    assert {k: message_type_for(k) for k in expect} == expect
    # every protocol message type has its key in the layout (a new type needs a rule there)
    assert set(expect.values()) - {None} == set(MESSAGE_TYPES.values())


def test_synthetic_traffic_has_every_stream_of_a_reach_deployment(traffic):
    """deploy/reach.toml's streams at their rates, each with the type its key is recorded as."""
    counts: dict[str, int] = {}
    for item in traffic.messages(1.0):
        assert isinstance(item.message, message_type_for(item.key)), item.key
        counts[item.key] = counts.get(item.key, 0) + 1
    robot = [f"icubSim/{p}/state" for p in ("torso", "head", "right_arm", "left_arm")]
    robot += ["icubSim/world/truth", "icubSim/skin/right_hand", "icubSim/skin/left_hand"]
    assert counts == {
        **dict.fromkeys(robot, 100),
        **dict.fromkeys(["icubSim/cam/left", "icubSim/cam/right"], 30),
        **dict.fromkeys(["vision/hand", "vision/hand_left", "vision/object"], 30),
        **dict.fromkeys(["icubSim/torso/command/arm_ai", "icubSim/right_arm/command/arm_ai"], 50),
        **dict.fromkeys(["icubSim/head/command/head", "controllers/head/belief"], 50),
        "controllers/arm_ai/belief": 50,
    }
    beliefs = {m.key: m.message for m in traffic.messages(0.1) if m.key.endswith("/belief")}
    assert beliefs["controllers/arm_ai/belief"].space == "3d"
    assert beliefs["controllers/head/belief"].attractor == [160.0, 120.0]


def test_clean_file_reads_back_exactly(tmp_path, traffic):
    path = tmp_path / "run.mcap"
    writer, written = write_run(path, traffic, extra=[("junk/key", b"\xc1 not msgpack")])
    writer.close({"recorder": {"dropped": "0"}})

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert sum(c.compressed_size for c in summary.chunk_indexes) < 0.5 * sum(
        c.uncompressed_size for c in summary.chunk_indexes
    )
    for channel in summary.channels.values():
        assert channel.message_encoding == MESSAGE_ENCODING
        expected_type = message_type_for(channel.topic)
        if expected_type is None:
            assert channel.schema_id == 0
        else:
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == SCHEMA_ENCODING
            assert schema.name == expected_type.__name__
            assert json.loads(schema.data) == expected_type.json_schema()

    rec = Recording(path)
    assert rec.closed_cleanly
    raw = list(rec.raw())
    assert [(m.key, m.log_time, m.payload) for m in raw] == written
    counts = {}
    for key, _, _ in written:
        counts[key] = counts.get(key, 0) + 1
    assert {k: c for k, (_, c) in rec.channel_counts().items()} == counts
    assert counts["icubSim/torso/state"] == 100 and counts["icubSim/cam/left"] == 30
    # publish time is the message's own sim time t, in ns; log time is the receive clock
    for m in raw:
        if m.key != "junk/key":
            t = msgpack.unpackb(m.payload)["t"]
            assert m.publish_time == round(t * 1e9)
    assert raw[-1].publish_time == raw[-1].log_time  # undatable payload: publish = log time
    assert rec.time_range() == (written[0][1], written[-1][1])
    meta = rec.metadata()
    assert meta["run"] == {"experiment": "unit"} and meta["recorder"] == {"dropped": "0"}


def test_decoded_messages_with_key_filter(tmp_path, traffic):
    path = tmp_path / "run.mcap"
    writer, written = write_run(path, traffic, extra=[("icubSim/torso/state", b"\x93bad")])
    writer.close()
    rec = Recording(path)
    states = list(rec.messages(["icubSim/*/state"]))
    # 4 parts × 100 good states; the bad payload on a typed channel is skipped, not raised
    assert len(states) == 400
    assert {type(m.message) for m in states} == {JointState}
    assert {m.key.split("/")[1] for m in states} == {"torso", "head", "right_arm", "left_arm"}
    images = list(rec.messages(["**/cam/*"]))
    assert len(images) == 60 and all(isinstance(m.message, Image) for m in images)
    assert images[0].message.array().shape == (240, 320, 3)
    start, end = written[100][1], written[200][1]
    window = list(rec.raw(start=start, end=end))
    assert [m.log_time for m in window] == [w[1] for w in written[100:200]]


def test_flushed_chunks_survive_without_close(tmp_path, traffic):
    """What a kill -9 leaves: the file as written so far, no summary. Everything flushed is
    recovered; the open chunk (in memory) is not."""
    path = tmp_path / "live.mcap"
    writer, written = write_run(path, traffic, duration=0.5)
    writer.flush()
    flushed = len(written)
    for n, item in enumerate(traffic.messages(0.2)):
        writer.write(item.key, written[-1][1] + 1 + n, item.message.encode())  # in memory only
    snapshot = tmp_path / "killed.mcap"
    shutil.copy(path, snapshot)  # the bytes on disk at the moment of the kill
    writer.close()

    rec = Recording(snapshot)
    assert not rec.closed_cleanly
    recovered = list(rec.raw())
    assert [(m.key, m.log_time, m.payload) for m in recovered] == written[:flushed]
    assert rec.scan().stopped is not None and "after its last record" in rec.scan().stopped
    assert rec.metadata()["run"] == {"experiment": "unit"}


def test_cut_anywhere_recovers_a_prefix(tmp_path, traffic):
    path = tmp_path / "run.mcap"
    writer, written = write_run(path, traffic, flush_every=40)
    writer.close()
    data = path.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    recovered_counts = []
    for cut in [20, 200, *range(1000, len(data), len(data) // 37), len(data) - 3]:
        cut_path.write_bytes(data[:cut])
        rec = Recording(cut_path)
        assert not rec.closed_cleanly
        got = [(m.key, m.log_time, m.payload) for m in rec.raw()]
        assert got == written[: len(got)], f"cut at {cut}: not a prefix"
        assert len(got) % 40 == 0 or len(got) == len(written)  # whole chunks only
        assert rec.scan().good_bytes <= cut
        recovered_counts.append(len(got))
    assert recovered_counts == sorted(recovered_counts)
    assert recovered_counts[-1] == len(written)  # only the summary was cut


def test_repair_rewrites_a_cut_file_into_an_indexed_one(tmp_path, traffic, capsys):
    path = tmp_path / "run.mcap"
    writer, written = write_run(path, traffic, flush_every=50)
    writer.close()
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    expected = list(Recording(cut).raw())
    assert 0 < len(expected) < len(written)

    assert repair.main([str(cut)]) == 0
    out = tmp_path / "cut.repaired.mcap"
    assert f"wrote {out}: {len(expected)} messages" in capsys.readouterr().out
    fixed = Recording(out)
    assert fixed.closed_cleanly
    with open(out, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == len(expected)
    assert list(fixed.raw()) == expected  # keys, times and payloads unchanged
    meta = fixed.metadata()
    assert meta["run"] == {"experiment": "unit"}
    assert meta["repair"]["messages"] == str(len(expected))
    assert cut.read_bytes() == data[: len(data) * 2 // 3]  # the source is untouched

    assert repair.main([str(path)]) == 0  # a clean file: nothing to do
    assert "nothing to repair" in capsys.readouterr().out
    assert repair.main([str(cut), "-o", str(cut)]) == 1
    assert "must differ" in capsys.readouterr().err


def test_info_on_clean_and_cut_files(tmp_path, traffic, capsys):
    path = tmp_path / "run.mcap"
    writer, written = write_run(path, traffic, duration=2.0, flush_every=100)
    writer.close()
    assert info.main([str(path)]) == 0
    text = capsys.readouterr().out
    assert "closed:    cleanly" in text
    duration = (written[-1][1] - written[0][1]) / 1e9
    assert f"duration:  {duration:.3f} s" in text
    line = next(x for x in text.splitlines() if x.strip().startswith("icubSim/cam/left"))
    assert line.split()[1:] == ["Image", "60", f"{60 / duration:.2f}"]

    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    assert info.main([str(cut), "--json"]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["closed_cleanly"] is False
    assert facts["message_count"] == len(list(Recording(cut).raw()))
    assert facts["recovered_bytes"] <= cut.stat().st_size
    assert "aicub repair" in info.format_info(info.describe(Recording(cut)))

    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    assert info.main([str(junk)]) == 1
    assert "not an MCAP file" in capsys.readouterr().err
    assert info.main([str(tmp_path / "missing.mcap")]) == 1


def test_rotation_by_size_writes_complete_files(tmp_path, traffic):
    files = RotatingWriter(
        tmp_path / "run.mcap", {"aicub": {"aicub": "test"}}, Rotation(max_bytes=400_000)
    )
    files.write(LIVELINESS_TOPIC, T0, liveliness_payload("sim", True))
    total = 1
    for n, item in enumerate(traffic.messages(2.0)):
        files.write(item.key, T0 + 1 + n * 1000, item.message.encode())
        total += 1
        if n % 50 == 0:
            files.flush()
    files.close()
    assert len(files.paths) >= 3
    assert [p.name for p in files.paths[:2]] == ["run_000.mcap", "run_001.mcap"]
    seen = 0
    for path in files.paths:
        rec = Recording(path)
        assert rec.closed_cleanly
        assert rec.metadata()["aicub"] == {"aicub": "test"}
        first = next(rec.messages())
        assert first.key == LIVELINESS_TOPIC and first.message == {
            "component": "sim",
            "alive": True,
        }
        seen += sum(1 for m in rec.raw() if m.key != LIVELINESS_TOPIC)
    assert seen == total - 1


def test_rotation_by_duration(tmp_path, traffic):
    files = RotatingWriter(tmp_path / "run.mcap", rotation=Rotation(max_seconds=0.5))
    items = list(traffic.messages(1.6))
    for item in items:
        files.write(item.key, T0 + round(item.t * 1e9), item.message.encode())
    files.close()
    spans = []
    for path in files.paths:
        first, last = Recording(path).time_range()
        spans.append((first - T0, last - T0))
    assert len(spans) == 4  # [0, 0.5), [0.5, 1.0), [1.0, 1.5), [1.5, 1.6)
    assert all(last - first < 0.5e9 for first, last in spans)
    counts = [c for p in files.paths for _, c in Recording(p).channel_counts().values()]
    assert sum(counts) == len(items)


def test_receive_queue_is_bounded_in_bytes():
    clock = iter(range(100, 200))
    queue = ReceiveQueue(capacity=1000, clock=lambda: next(clock))
    assert queue.put("a", b"x" * 600)
    assert not queue.put("b", b"x" * 500)  # would overflow: dropped and counted
    assert queue.put("c", b"x" * 400)
    assert queue.dropped == {"b": 1} and queue.received == 3 and queue.peak_bytes == 1000
    items = queue.take()
    assert [(i.key, i.log_time) for i in items] == [("a", 100), ("c", 102)]
    assert queue.queued_bytes == 0 and queue.put("b", b"x" * 900)
    assert queue.take()[0].key == "b" and queue.take() == []


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--keys", "a/x/"], "--keys: 'a/x/' is not a zenoh key expression"),
        (["--keys", "icubSim/**", "a//b"], "--keys: 'a//b' is not a zenoh key expression"),
        (["--name", "rec/*"], "--name 'rec/*': 'recorder/rec/*/status' has wildcards"),
    ],
)
def test_record_refuses_bad_keys_before_writing_anything(tmp_path, capsys, argv, message):
    output = tmp_path / "run.mcap"
    with pytest.raises(SystemExit) as exit_info:
        recorder_process.main(["-o", str(output), *argv])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # no stub file left behind


def test_a_run_that_fails_still_finishes_its_file(tmp_path, traffic):
    """The recorder's block closes the file (summary, index) when the session in it raises."""
    path = tmp_path / "failed.mcap"
    recorder = Recorder(RotatingWriter(path), flush_interval=0.05)
    items = list(traffic.messages(0.2))
    with pytest.raises(ConnectionError), recorder.start():
        for item in items:
            recorder.submit(item.key, item.message.encode())
        raise ConnectionError("the session failed")
    recording = Recording(path)
    assert recording.closed_cleanly
    assert sum(count for _, count in recording.channel_counts().values()) == len(items)
