"""``aicub info --digest``: one SHA-256 per channel over its payloads in order, and the record's.

Oracles from hashlib directly, over the payloads the test wrote.
"""

from __future__ import annotations

import hashlib
import subprocess
import sys

from components.recorder.writer import RecordWriter
from components.records.digest import channel_digests, record_digest
from components.records.reader import Recording
from protocols.messages import JointCommand, JointState


def state(t: float, position: float) -> bytes:
    return JointState(t=t, seq=0, names=["torso_yaw"], position=[position], velocity=[0.0]).encode()


def write(path, messages) -> None:
    writer = RecordWriter(path)
    for i, (key, payload) in enumerate(messages):
        writer.write(key, 1_000_000 * (i + 1), payload)
    writer.close()


def sha(*payloads: bytes) -> str:
    digest = hashlib.sha256()
    for p in payloads:
        digest.update(len(p).to_bytes(8, "little") + p)
    return digest.hexdigest()


RUN = [
    ("icubSim/torso/state", state(0.01, 0.1)),
    ("aicub/liveliness", b"\x82\xa9component\xa3sim\xa5alive\xc3"),
    ("icubSim/torso/state", state(0.02, 0.2)),
    ("icubSim/clock/tick", b"\x80"),
]


def test_each_channel_hashes_its_payloads_in_order_and_the_digest_leaves_out_undetermined(
    tmp_path,
):
    write(tmp_path / "a.mcap", RUN)
    channels = {c.key: c for c in channel_digests(Recording(tmp_path / "a.mcap"))}
    assert channels["icubSim/torso/state"].sha256 == sha(RUN[0][1], RUN[2][1])
    assert channels["icubSim/torso/state"].count == 2
    assert not channels["aicub/liveliness"].deterministic
    assert not channels["icubSim/clock/tick"].deterministic
    line = f"icubSim/torso/state 2 {sha(RUN[0][1], RUN[2][1])}\n"
    assert record_digest(list(channels.values())) == hashlib.sha256(line.encode()).hexdigest()


def test_the_digest_changes_with_a_payload_but_not_with_the_wall_clock(tmp_path):
    write(tmp_path / "a.mcap", RUN)
    changed_liveliness = [RUN[0], (RUN[1][0], b"\x80"), RUN[2], RUN[3]]
    write(tmp_path / "b.mcap", changed_liveliness)
    moved = [RUN[0], RUN[1], ("icubSim/torso/state", state(0.02, 0.21)), RUN[3]]
    write(tmp_path / "c.mcap", moved)
    digest = {n: record_digest(channel_digests(Recording(tmp_path / f"{n}.mcap"))) for n in "abc"}
    assert digest["a"] == digest["b"]
    assert digest["a"] != digest["c"]


def command(t: float, source: str) -> bytes:
    return JointCommand(
        t=t, seq=0, source=source, mode="velocity", names=["torso_yaw"], values=[0.1]
    ).encode()


def test_two_senders_of_one_channel_may_interleave_in_any_order(tmp_path):
    # A part's command key during a handover: which sender's command of one instant, or of
    # the next, arrived first is the scheduler's doing.
    one = [("c", command(0.02, "ai")), ("c", command(0.02, "ik")), ("c", command(0.04, "ai"))]
    other = [one[1], one[2], one[0]]
    write(tmp_path / "a.mcap", one)
    write(tmp_path / "b.mcap", other)
    a, b = (channel_digests(Recording(tmp_path / f"{n}.mcap")) for n in "ab")
    assert a == b
    assert a[0].sha256 == sha(*sorted([one[0][1], one[1][1]]), one[2][1])


def test_aicub_info_digest_ends_with_the_digest_line(tmp_path):
    write(tmp_path / "a.mcap", RUN)
    done = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "info", "--digest", str(tmp_path / "a.mcap")],
        capture_output=True,
        text=True,
        check=True,
    )
    expected = record_digest(channel_digests(Recording(tmp_path / "a.mcap")))
    assert done.stdout.splitlines()[-1] == f"digest {expected}"
    assert any(line.split()[1] == "-aicub/liveliness" for line in done.stdout.splitlines()[:-1])
