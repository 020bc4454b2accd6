"""Replay: the player on real files with the real clock, then ``aicub replay`` on a real bus."""

from __future__ import annotations

import os
import re
import statistics
import subprocess
import sys
import threading
import time

import msgpack
import pytest

from components.recorder.writer import RecordWriter, liveliness_payload
from components.records.layout import LIVELINESS_TOPIC
from components.records.reader import Recording
from components.replay import process as replay_process
from components.replay.player import Player, Remap
from components.replay.process import control_key
from deploy.harness import ROOT
from protocols.codec import ProtocolError
from protocols.messages import JointState
from protocols.rpc import Request, RpcError, encode_request
from support.synthetic import SystemTraffic

T0 = 1_700_000_000 * 10**9
MS = 1_000_000


def state(i: int) -> bytes:
    return JointState(t=i * 0.001, seq=i, names=["j"], position=[0.0], velocity=[0.0]).encode()


def write_file(path, stamps, cut=False):
    """Messages on keys a/x and b/y at log times T0 + stamps (ns); liveliness first."""
    writer = RecordWriter(path)
    writer.write(LIVELINESS_TOPIC, T0, liveliness_payload("sim", True))
    written = []
    for i, dt in enumerate(stamps):
        key = "a/x" if i % 3 else "b/y"
        writer.write(key, T0 + dt, state(i))
        written.append((key, T0 + dt, state(i)))
    if cut:
        writer.flush()
        return written  # left open: no summary, as after a kill
    writer.close()
    return written


@pytest.fixture
def irregular(tmp_path):
    """0.9 s of messages with uneven gaps (0 to 6 ms), from 1 ms after the liveliness event."""
    stamps, t = [], MS
    for i in range(300):
        stamps.append(t)
        t += (i * 7 % 10) * 2 * MS // 3
    path = tmp_path / "irregular.mcap"
    return path, write_file(path, stamps)


class Collector:
    def __init__(self, clock=time.monotonic):
        self.clock = clock
        self.got: list[tuple[str, bytes, float]] = []
        self.lock = threading.Lock()

    def __call__(self, key, payload):
        with self.lock:
            self.got.append((key, payload, self.clock()))

    def count(self):
        with self.lock:
            return len(self.got)


def deviations(times, log_times, rate):
    """Replayed time minus recorded time / rate, both from the first message (s)."""
    return [
        (w - times[0]) - (log - log_times[0]) / 1e9 / rate
        for w, log in zip(times, log_times, strict=True)
    ]


@pytest.mark.parametrize("rate", [1.0, 3.0])
def test_player_keeps_order_count_and_timing(irregular, rate):
    path, written = irregular
    out = Collector()
    player = Player(Recording(path), out, rate=rate)
    started = time.monotonic()
    assert player.run() == len(written)
    assert [(k, p) for k, p, _ in out.got] == [(k, p) for k, _, p in written]  # no liveliness
    dev = deviations([w for _, _, w in out.got], [t for _, t, _ in written], rate)
    assert statistics.median(abs(d) for d in dev) < 0.005
    assert max(abs(d) for d in dev) < 0.1  # one scheduling hiccup on a loaded machine at most
    assert abs(dev[-1]) < 0.02  # no drift: the schedule is anchored, not chained
    span = (written[-1][1] - written[0][1]) / 1e9 / rate
    assert span - 0.01 < time.monotonic() - started < span + 0.5
    status = player.status()
    assert status["done"] and status["offset"] == pytest.approx((written[-1][1] - T0) / 1e9)


def test_player_range_keys_and_remap(irregular):
    path, written = irregular
    out = Collector()
    origin = T0  # the liveliness event is the file's first message
    player = Player(
        Recording(path),
        out,
        rate=20,
        keys=["a/**"],
        start=0.25,
        duration=0.5,
        remap=Remap.parse(["a=replayed/a"]),
    )
    player.run()
    lo, hi = origin + 250 * MS, origin + 750 * MS
    expected = [("replayed/" + k, p) for k, t, p in written if k == "a/x" and lo <= t < hi]
    assert [(k, p) for k, p, _ in out.got] == expected and len(expected) > 50


def test_player_pause_step_seek_resume(irregular):
    path, written = irregular
    out = Collector()
    player = Player(Recording(path), out, paused=True)
    thread = threading.Thread(target=player.run)
    thread.start()
    try:
        time.sleep(0.2)
        assert out.count() == 0 and player.status()["paused"]
        player.step(3)
        deadline = time.monotonic() + 5
        while out.count() < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.1)
        assert [p for _, p, _ in out.got] == [p for _, _, p in written[:3]]
        assert player.status()["paused"]
        player.seek(0.6)
        player.step()
        while out.count() < 4 and time.monotonic() < deadline:
            time.sleep(0.01)
        first_after = next(i for i, (_, t, _) in enumerate(written) if t >= T0 + 600 * MS)
        assert out.got[3][1] == written[first_after][2]
        player.resume()
        time.sleep(0.1)
        player.pause()
        time.sleep(0.05)
        held = out.count()
        time.sleep(0.2)
        assert out.count() == held < len(written)  # paused: nothing more
        player.set_rate(4.0)
        player.resume()
        thread.join(10)
        assert not thread.is_alive()
    finally:
        player.stop()
        thread.join()
    got = [p for _, p, _ in out.got]
    assert got == [p for _, _, p in written[:3] + written[first_after:]]
    assert player.status()["done"]


def test_player_loops_until_stopped(tmp_path):
    path = tmp_path / "short.mcap"
    written = write_file(path, [i * 5 * MS for i in range(1, 11)])
    out = Collector()
    player = Player(Recording(path), out, rate=5, loop=True)
    thread = threading.Thread(target=player.run)
    thread.start()
    deadline = time.monotonic() + 10
    while player.status()["loops"] < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    player.stop()
    thread.join()
    loops = player.status()["loops"]
    assert loops >= 3 and not player.status()["done"]
    payloads = [p for _, p, _ in out.got]
    assert payloads[: 3 * len(written)] == [p for _, _, p in written] * 3


def test_player_plays_a_file_that_was_not_closed(tmp_path):
    path = tmp_path / "open.mcap"
    written = write_file(path, [i * MS for i in range(1, 101)], cut=True)
    recording = Recording(path)
    assert not recording.closed_cleanly
    out = Collector()
    Player(recording, out, rate=10).run()
    assert [p for _, p, _ in out.got] == [p for _, _, p in written]


def test_remap_replaces_whole_segments_only():
    remap = Remap.parse(["icubSim=replayed/icubSim", "vision=old/vision"])
    assert remap("icubSim/torso/state") == "replayed/icubSim/torso/state"
    assert remap("icubSim2/torso/state") == "icubSim2/torso/state"
    assert remap("vision/hand") == "old/vision/hand"
    for bad in (["icubSim"], ["=x"], ["x="], ["icubSim=a/*"], ["a//b=c"], ["a=$*"]):
        with pytest.raises(ValueError, match="remap"):
            Remap.parse(bad)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--keys", "a/x/"], "--keys: 'a/x/' is not a zenoh key expression"),
        (["--remap", "icubSim=replayed/*"], "remap icubSim=replayed/*: 'replayed/*' has wildcards"),
        (["--remap", "icub//Sim=x"], "remap icub//Sim=x: 'icub//Sim' is not a zenoh key"),
        (["--name", "r/"], "--name 'r/': 'replay/r//control' is not a zenoh key expression"),
    ],
)
def test_replay_refuses_bad_keys_and_remaps_before_connecting(irregular, capsys, argv, message):
    with pytest.raises(SystemExit) as exit_info:
        replay_process.parse_args([str(irregular[0]), *argv])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_player_rejects_bad_settings(irregular):
    recording = Recording(irregular[0])
    for bad in ({"rate": 0}, {"rate": float("nan")}, {"start": -1}, {"duration": 0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            Player(recording, print, **bad)
    player = Player(recording, print)
    for control, value in ((player.seek, -0.5), (player.set_rate, -2), (player.step, 0)):
        with pytest.raises(ValueError):
            control(value)


def test_control_requests_drive_the_player_and_bad_ones_name_the_field(irregular):
    player = Player(Recording(irregular[0]), print)
    assert replay_process.handle(player, Request("step", {}))["paused"]
    assert not replay_process.handle(player, Request("toggle", {}))["paused"]
    assert replay_process.handle(player, Request("rate", {"value": 2}))["rate"] == 2.0
    assert replay_process.handle(player, Request("status", {})) == player.status()
    for op, args, needle in (
        ("seek", {"offset": "soon"}, "seek.offset: expected a number"),
        ("seek", {"offset": -0.5}, "seek -0.5: must be >= 0 s"),  # the player's range check
        ("step", {"count": True}, "step.count: expected an integer, got bool"),
        ("rewind", {}, "op: unknown operation 'rewind'"),
    ):
        with pytest.raises(ProtocolError, match=re.escape(needle)):
            replay_process.handle(player, Request(op, args))


# --- the process on a real bus ---------------------------------------------------------------


@pytest.fixture(scope="module")
def system_file(tmp_path_factory):
    """1.5 s of system-rate traffic written as the recorder would (log time = T0 + sim time)."""
    path = tmp_path_factory.mktemp("replay") / "system.mcap"
    writer = RecordWriter(path)
    written = []
    for n, item in enumerate(SystemTraffic(frames=10).messages(1.5)):
        log_time = T0 + round(item.t * 1e9) + n  # unique, in order
        writer.write(item.key, log_time, item.message.encode())
        written.append((item.key, log_time, item.message.seq))
    writer.close()
    return path, written


class Subscriber:
    def __init__(self, bus, expr):
        self.got: list[tuple[str, int, float]] = []  # key, seq, monotonic receive time
        self.lock = threading.Lock()
        bus.subscribe_raw(expr, self._on)

    def _on(self, sample):
        seq = msgpack.unpackb(sample.payload.to_bytes())["seq"]
        with self.lock:
            self.got.append((str(sample.key_expr), seq, time.monotonic()))


def call(bus, name, op, **args):
    return bus.call(control_key(name), encode_request(op, **args), timeout=2.0)


def wait_control(bus, proc, name="replay", timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            return call(bus, name, "status")
        except RpcError:
            if proc.poll() is not None:
                raise RuntimeError(f"replay exited with {proc.returncode}") from None
            time.sleep(0.1)
    raise TimeoutError("replay did not answer")


@pytest.mark.slow
@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_replay_process_order_count_timing(stack, system_file, rate):
    path, written = system_file
    bus = stack.bus()
    sub = Subscriber(bus, "icubSim/**")
    proc = stack.start(
        "replay", ["replay", str(path), "--rate", str(rate), "--paused", "--reliable"]
    )
    assert wait_control(bus, proc)["paused"]
    time.sleep(0.3)  # the subscriber's route is known to the router long before this
    call(bus, "replay", "resume")
    assert proc.wait(60) == 0, stack.log("replay")

    by_key: dict[str, list[int]] = {}
    for key, seq, _ in sub.got:
        by_key.setdefault(key, []).append(seq)
    expected: dict[str, list[int]] = {}
    for key, _, seq in written:
        if key.startswith("icubSim/"):
            expected.setdefault(key, []).append(seq)
    assert by_key == expected  # every message, each key in order

    log_of = {(k, s): t for k, t, s in written}
    times = [w for _, _, w in sub.got]
    logs = [log_of[(k, s)] for k, s, _ in sub.got]
    # the bus adds a latency: compare with the schedule shifted by the median offset
    dev = deviations(times, logs, rate)
    offset = statistics.median(dev)
    assert statistics.median(abs(d - offset) for d in dev) < 0.02
    assert abs(dev[-1] - offset) < 0.1  # no drift
    span = (written[-1][1] - written[0][1]) / 1e9 / rate
    assert span * 0.95 < times[-1] - times[0] < span + 0.5


@pytest.mark.slow
def test_replay_process_controls_filters_and_remap(stack, system_file):
    path, written = system_file
    bus = stack.bus()
    sub = Subscriber(bus, "replayed/**")
    live = Subscriber(bus, "icubSim/**")
    args = ["replay", str(path), "--paused", "--reliable", "--keys", "icubSim/*/state"]
    args += ["--start", "0.5", "--duration", "0.5", "--remap", "icubSim=replayed/icubSim"]
    proc = stack.start("replay", args)
    wait_control(bus, proc)
    origin = written[0][1]
    window = [
        (k, s, t)
        for k, t, s in written
        if k.endswith("/state") and origin + 500 * MS <= t < origin + 1000 * MS
    ]

    status = call(bus, "replay", "step", count=5)
    assert status["paused"]
    deadline = time.monotonic() + 10
    while len(sub.got) < 5 and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.2)
    assert [(k, s) for k, s, _ in sub.got] == [("replayed/" + k, s) for k, s, _ in window[:5]]

    with pytest.raises(RpcError, match="unknown op"):
        call(bus, "replay", "rewind")
    with pytest.raises(RpcError, match=r"seek\.offset"):
        call(bus, "replay", "seek", offset="soon")
    with pytest.raises(RpcError, match="rate"):
        call(bus, "replay", "rate", value=-1.0)
    call(bus, "replay", "seek", offset=0.8)
    status = call(bus, "replay", "resume")
    assert proc.wait(30) == 0, stack.log("replay")

    later = [(k, s) for k, s, t in window if t >= origin + 800 * MS]
    expected = [("replayed/" + k, s) for k, s, _ in window[:5]] + [
        ("replayed/" + k, s) for k, s in later
    ]
    assert sorted((k, s) for k, s, _ in sub.got) == sorted(expected)
    assert live.got == []  # remapped: nothing on the live robot's keys


@pytest.mark.slow
def test_space_bar_pauses_a_replay_in_a_terminal(stack, system_file):
    path, _ = system_file
    bus = stack.bus()
    controller, terminal = os.openpty()
    cmd = [sys.executable, "-m", "deploy.cli", "replay", str(path), "--loop"]
    proc = subprocess.Popen(
        [*cmd, "--connect", stack.endpoint],
        cwd=ROOT,
        stdin=terminal,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        assert not wait_control(bus, proc)["paused"]
        time.sleep(0.5)  # the keyboard thread is up once the terminal is in cbreak mode
        os.write(controller, b" ")
        deadline = time.monotonic() + 10
        while not call(bus, "replay", "status")["paused"] and time.monotonic() < deadline:
            time.sleep(0.05)
        assert call(bus, "replay", "status")["paused"]
        os.write(controller, b"q")
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(controller)
        os.close(terminal)
