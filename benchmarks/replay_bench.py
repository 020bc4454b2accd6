"""Replay timing fidelity: how far the replayed schedule strays from the recorded one.

    MUJOCO_GL=egl .venv/bin/python -m benchmarks.replay_bench [--seconds 10]

A record of ``--seconds`` of a reach deployment's traffic (:mod:`support.synthetic`:
4 joint states, the world truth and 2 skins at 100 Hz, two 320×240 images and 3 observations at
30 Hz, 3 commands and 2 beliefs at 50 Hz) with exact nominal log times is replayed two ways:

1. The player alone (no bus): the deviation of each publish call from its due time
   w₀ + (Lᵢ − L₀)/rate, i.e. the scheduler's own error.
2. ``aicub replay --reliable`` as a process on a router, received by a subscriber in this
   process: the deviation of each receive time from the recorded schedule, after removing the
   median offset (the bus latency). Both at rate 1 and 2; median, p99 and max of |deviation|,
   and the drift (mean deviation of the last second minus that of the first).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import msgpack

from components.recorder.writer import RecordWriter
from components.records.reader import Recording
from components.replay.player import Player
from components.replay.process import control_key
from deploy.harness import RouterStack
from protocols.rpc import RpcError, encode_request
from support.synthetic import SystemTraffic

T0 = 1_700_000_000 * 10**9


def write_record(path: Path, seconds: float) -> dict[tuple[str, int], int]:
    """The record, and (key, seq) → log time."""
    writer = RecordWriter(path)
    log_times = {}
    for item in SystemTraffic().messages(seconds):
        log_time = T0 + round(item.t * 1e9)
        writer.write(item.key, log_time, item.message.encode())
        log_times[(item.key, item.message.seq)] = log_time
    writer.close()
    return log_times


def summary(deviations: list[float], log_times: list[int]) -> str:
    offset = statistics.median(deviations)
    dev = [d - offset for d in deviations]
    mags = sorted(abs(d) for d in dev)
    p99 = mags[min(len(mags) - 1, int(0.99 * len(mags)))]
    first = [d for d, t in zip(dev, log_times, strict=True) if t - log_times[0] < 1e9]
    last = [d for d, t in zip(dev, log_times, strict=True) if log_times[-1] - t < 1e9]
    drift = statistics.mean(last) - statistics.mean(first)
    return (
        f"median {statistics.median(mags) * 1e3:6.3f} ms, p99 {p99 * 1e3:6.3f} ms,"
        f" max {mags[-1] * 1e3:7.3f} ms, drift {drift * 1e3:+6.3f} ms, n={len(dev)}"
    )


def player_alone(path: Path, rate: float) -> str:
    recording = Recording(path)
    log_times = iter([m.log_time for m in recording.raw()])  # the order the player sends in
    sent: list[float] = []
    logs: list[int] = []

    def publish(key: str, payload: bytes) -> None:
        sent.append(time.monotonic())
        logs.append(next(log_times))

    Player(recording, publish, rate=rate).run()
    pairs = zip(sent, logs, strict=True)
    deviations = [(w - sent[0]) - (t - logs[0]) / 1e9 / rate for w, t in pairs]
    return summary(deviations, logs)


def over_the_bus(path: Path, log_of: dict[tuple[str, int], int], rate: float) -> str:
    with tempfile.TemporaryDirectory() as logs_dir:
        stack = RouterStack(Path(logs_dir))
        try:
            bus = stack.bus()
            got: list[tuple[float, int]] = []
            lock = threading.Lock()

            def on_sample(sample) -> None:
                now = time.monotonic()
                seq = msgpack.unpackb(sample.payload.to_bytes())["seq"]
                with lock:
                    got.append((now, log_of[(str(sample.key_expr), seq)]))

            bus.subscribe_raw("**", on_sample)  # every stream the record holds
            args = ["replay", str(path), "--rate", str(rate), "--paused", "--reliable"]
            proc = stack.start("replay", args)
            deadline = time.monotonic() + 30
            while True:
                try:
                    bus.call(control_key("replay"), encode_request("status"), timeout=1.0)
                    break
                except RpcError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.1)
            time.sleep(0.5)
            bus.call(control_key("replay"), encode_request("resume"))
            proc.wait(600)
            with lock:
                received = sorted(got, key=lambda x: x[1])
        finally:
            stack.close()
    times = [w for w, _ in received]
    logs = [t for _, t in received]
    deviations = [(w - times[0]) - (t - logs[0]) / 1e9 / rate for w, t in received]
    missing = len(log_of) - len(received)
    return summary(deviations, logs) + (f", {missing} NOT RECEIVED" if missing else "")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "system.mcap"
        log_of = write_record(path, args.seconds)
        print(f"record: {args.seconds:g} s, {len(log_of)} messages")
        for rate in (1.0, 2.0):
            print(f"rate {rate:g}")
            print(f"  player alone:  {player_alone(path, rate)}")
            print(f"  over the bus:  {over_the_bus(path, log_of, rate)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
