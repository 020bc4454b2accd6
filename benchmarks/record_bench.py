"""Recorder figures: writer throughput, CPU at the system rate, bytes per second, headroom.

    MUJOCO_GL=egl .venv/bin/python -m benchmarks.record_bench [--seconds 5] [--scales 1 2 4 6 8]
        [--cpu-runs 5] [--sections writer cpu ...] [--records runs/*/record.mcap]

1. Writer alone (no bus): the traffic of a reach deployment (support.synthetic: 4
   joint states, the world truth and 2 skins at 100 Hz; two 320×240 rgb8 MuJoCo-rendered
   images and 3 vision observations at 30 Hz; 3 joint commands and 2 beliefs at 50 Hz: 1100
   messages, ~14.0 MB of payload per second) written as fast as it goes, chunks closed every
   0.5 s of data; for zstd and lz4: MB/s of payload the writer takes (÷ the system rate = the
   writer's own headroom), its CPU at the system rate, and the file's bytes per second of
   recorded time.
2. CPU at the system rate (``cpu``): router + ``aicub record`` as processes, a publisher in
   this process sending the system's traffic in real time for ``--seconds`` (congestion
   control BLOCK, so that only the recorder can lose anything), ``--cpu-runs`` times: the
   recorder process's utime + stime (all its threads, zenoh's included) over the run as a
   share of one core, what it dropped, and the file's bytes per second of traffic; then the
   median (the machine is shared: one run is no figure). The load average says how busy the
   machine was.
3. Headroom (``headroom``): the same at ``scale`` × the system rate. A scale is sustained
   when the publisher kept its schedule (within 5 %), the recorder dropped nothing and every
   message is in the file. The headroom factor is the largest sustained scale.
4. The bus itself (``bus``) at 1× with the project's live QoS (``protocols.bus.qos_for``:
   images may be dropped under congestion), zenoh's default queues: messages lost before they
   reach the recorder (not the recorder's doing, but what a run loses).
5. A real run (``real``): ``aicub sim`` (real-time, both cameras) recorded by ``aicub
   record``: bytes per second of the file, rate per key (from sim time), and gaps in each
   key's ``seq``.
6. kill -9 (``kill``): the recorder is killed 3.0, 3.1 … 3.5 s into a 1× run (every phase of
   the flush timer); the loss is the time from the last message found in the file to the kill
   (by the publisher's clock).
7. With ``--records``: each given record's bytes and messages per second of recorded time (a
   real deployment's ``runs/<name>/record.mcap``).
"""

from __future__ import annotations

import argparse
import itertools
import os
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import zenoh

from components.recorder.process import status_key
from components.recorder.writer import RecordWriter
from components.records.layout import LIVELINESS_TOPIC
from components.records.reader import Recording
from deploy.harness import RouterStack, cpu_seconds
from protocols.bus import qos_for
from protocols.rpc import RpcError, encode_request
from support.synthetic import SystemTraffic


def writer_throughput(traffic: SystemTraffic, seconds: float, compression: str, tmp: Path):
    """(payload MB/s the writer takes, its CPU seconds per recorded second, file bytes per
    recorded second)."""
    items = [(m.t, m.key, m.message.encode()) for m in traffic.messages(seconds)]
    payload = sum(len(p) for _, _, p in items)
    path = tmp / f"writer-{compression}.mcap"
    writer = RecordWriter(path, compression=compression)
    next_flush = 0.5
    start, cpu_start = time.perf_counter(), time.process_time()
    for n, (t, key, data) in enumerate(items):
        writer.write(key, 10**18 + n, data)
        if t >= next_flush:
            writer.flush()
            next_flush += 0.5
    writer.close()
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    return payload / elapsed / 1e6, cpu / seconds, path.stat().st_size / seconds


def wait_status(bus, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            return bus.call(status_key("recorder"), encode_request("status"), timeout=1.0)
        except RpcError:
            time.sleep(0.1)
    raise TimeoutError("recorder did not answer")


def live_run(traffic: SystemTraffic, seconds: float, reliable: bool, tmp: Path) -> dict:
    """One recorded run at ``traffic.scale`` × the system rate."""
    with tempfile.TemporaryDirectory(dir=tmp) as logs:
        stack = RouterStack(Path(logs))
        try:
            out = tmp / f"live-{traffic.scale:g}-{'block' if reliable else 'live'}.mcap"
            proc = stack.start("recorder", ["record", "-o", str(out)])
            bus = stack.bus()
            wait_status(bus)
            publishers = {}
            for key, _ in traffic.streams():
                qos = qos_for(key)
                if reliable:
                    qos["congestion_control"] = zenoh.CongestionControl.BLOCK
                publishers[key] = bus.session.declare_publisher(key, **qos)
            time.sleep(0.5)
            cpu0 = cpu_seconds(proc.pid)
            sent, sent_bytes = 0, 0
            start = time.monotonic()
            for item in traffic.messages(seconds):
                delay = start + item.t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                payload = item.message.encode()
                publishers[item.key].put(payload)
                sent += 1
                sent_bytes += len(payload)
            elapsed = time.monotonic() - start
            deadline = time.monotonic() + 30
            status = wait_status(bus)
            while status["written"] < sent + 1 and time.monotonic() < deadline:
                time.sleep(0.2)
                previous = status["written"]
                status = wait_status(bus)
                if status["written"] == previous and time.monotonic() > start + elapsed + 3:
                    break  # nothing more is coming
            cpu = cpu_seconds(proc.pid) - cpu0
            stack.stop("recorder")
            counts: dict[str, int] = {}
            for m in Recording(out).raw():
                counts[m.key] = counts.get(m.key, 0) + 1
            counts.pop(LIVELINESS_TOPIC, None)
            return {
                "scale": traffic.scale,
                "sent": sent,
                "recorded": sum(counts.values()),
                "counts": counts,
                "dropped": status["dropped"],
                "payload_mb_s": sent_bytes / elapsed / 1e6,
                "on_schedule": elapsed <= seconds * 1.05 + 0.05,
                "elapsed": elapsed,
                "cpu_share": cpu / elapsed,
                "file_bytes_s": out.stat().st_size / seconds,  # per second of traffic
                "queue_peak_mb": status["queue_peak_bytes"] / 1e6,
            }
        finally:
            stack.close()


def real_run(seconds: float, tmp: Path) -> None:
    with tempfile.TemporaryDirectory(dir=tmp) as logs:
        stack = RouterStack(Path(logs))
        try:
            out = tmp / "real.mcap"
            stack.start("sim", ["sim"])
            stack.wait_alive("sim")
            stack.start("recorder", ["record", "-o", str(out)])
            bus = stack.bus()
            wait_status(bus)
            time.sleep(seconds)
            status = wait_status(bus)
            stack.stop("recorder")
        finally:
            stack.close()
    rec = Recording(out)
    span = rec.time_range()
    duration = (span[1] - span[0]) / 1e9
    print(
        f"  {duration:.2f} s recorded, file {out.stat().st_size / duration / 1e6:.3f} MB/s,"
        f" recorder dropped {status['dropped']}"
    )
    series: dict[str, list[tuple[float, int]]] = {}
    for m in rec.messages():
        if m.key != LIVELINESS_TOPIC:
            series.setdefault(m.key, []).append((m.message.t, m.message.seq))
    for key, points in sorted(series.items()):
        sim_span = points[-1][0] - points[0][0]
        rate = (len(points) - 1) / sim_span if sim_span > 0 else 0.0
        gaps = sum(b[1] - a[1] - 1 for a, b in itertools.pairwise(points))
        print(f"    {key:<28} {len(points):6d} msgs {rate:7.2f} Hz (sim time), seq gaps {gaps}")


def kill_loss(traffic: SystemTraffic, seconds: float, tmp: Path) -> float:
    """Seconds of data lost by a kill -9 of the recorder ``seconds`` into a run."""
    with tempfile.TemporaryDirectory(dir=tmp) as logs:
        stack = RouterStack(Path(logs))
        try:
            out = tmp / "killed.mcap"
            proc = stack.start("recorder", ["record", "-o", str(out)])
            bus = stack.bus()
            wait_status(bus)
            sent_at: dict[bytes, float] = {}
            start = time.monotonic()
            for item in traffic.messages(seconds):
                delay = start + item.t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                payload = item.message.encode()
                bus.publish(item.key, payload)
                sent_at[payload] = time.monotonic()
            killed = time.monotonic()
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        finally:
            stack.close()
    last = max(sent_at[m.payload] for m in Recording(out).raw() if m.payload in sent_at)
    return killed - last


def record_rates(paths: list[Path]) -> None:
    """Bytes and messages per second of recorded (log) time of real records."""
    for path in paths:
        recording = Recording(path)
        span = recording.time_range()
        if span is None or span[1] <= span[0]:
            print(f"  {path}: no messages")
            continue
        seconds = (span[1] - span[0]) / 1e9
        counts = recording.channel_counts()
        messages = sum(count for _, count in counts.values())
        print(
            f"  {path}: {recording.size / 1e6:.2f} MB over {seconds:.1f} s ="
            f" {recording.size / seconds / 1e6:.3f} MB/s, {messages / seconds:.0f} messages/s"
            f" on {len(counts)} channels"
        )


SECTIONS = ("writer", "cpu", "headroom", "bus", "real", "kill")


def writer_alone(base: SystemTraffic, system_rate: float, tmp: Path) -> None:
    """Section 1 (the module docstring)."""
    for compression in ("zstd", "lz4"):
        mb_s, cpu_share, file_rate = writer_throughput(base, 4.0, compression, tmp)
        print(
            f"  {compression}: takes {mb_s:7.1f} MB/s = {mb_s * 1e6 / system_rate:5.1f}× the"
            f" system rate ({cpu_share:.1%} of a core at it); file {file_rate / 1e6:.3f} MB per"
            f" recorded second ({file_rate / system_rate:.1%} of the payload)"
        )


def cpu_at_system_rate(base: SystemTraffic, seconds: float, runs: int, tmp: Path) -> None:
    """Section 2."""
    shares = []
    for _ in range(runs):
        r = live_run(base, seconds, reliable=True, tmp=tmp)
        shares.append(r["cpu_share"])
        print(
            f"  recorder CPU {r['cpu_share']:5.1%} of a core, sent {r['sent']},"
            f" recorded {r['recorded']}, dropped {r['dropped']},"
            f" file {r['file_bytes_s'] / 1e6:.3f} MB per second of traffic,"
            f" load average {os.getloadavg()[0]:.2f}"
        )
    print(
        f"  median {statistics.median(shares):.1%} of a core"
        f" (min {min(shares):.1%}, max {max(shares):.1%}, {runs} runs)"
    )


def headroom_factor(base: SystemTraffic, scales: list[float], seconds: float, tmp: Path) -> None:
    """Section 3."""
    headroom = 0.0
    for scale in scales:
        traffic = base if scale == 1 else SystemTraffic(scale=scale)
        r = live_run(traffic, seconds, reliable=True, tmp=tmp)
        ok = r["on_schedule"] and r["dropped"] == 0 and r["recorded"] == r["sent"]
        print(
            f"  {scale:4g}×: {r['payload_mb_s']:6.1f} MB/s, sent {r['sent']:6d},"
            f" recorded {r['recorded']:6d}, dropped {r['dropped']},"
            f" publisher {'on schedule' if r['on_schedule'] else 'BEHIND'}"
            f" ({r['elapsed']:.2f} s), recorder CPU {r['cpu_share']:.0%},"
            f" queue peak {r['queue_peak_mb']:.1f} MB,"
            f" file {r['file_bytes_s'] / 1e6:.3f} MB/s  {'ok' if ok else 'NOT sustained'}"
        )
        if not ok:
            break
        headroom = scale
    print(f"  headroom factor: {headroom:g} (largest sustained scale tried)")


def bus_losses(base: SystemTraffic, seconds: float, tmp: Path) -> None:
    """Section 4."""
    r = live_run(base, seconds, reliable=False, tmp=tmp)
    lost = r["sent"] - r["recorded"] - r["dropped"]
    print(
        f"  sent {r['sent']}, recorded {r['recorded']}, recorder dropped {r['dropped']},"
        f" lost on the bus {lost} ({lost / r['sent']:.3%})"
    )
    expected = {key: round(rate * seconds) for key, rate in base.streams()}
    for key, count in expected.items():
        missing = count - r["counts"].get(key, 0)
        if missing:
            print(f"    {key}: {missing} of {count} lost")


def kill_losses(base: SystemTraffic, tmp: Path) -> None:
    """Section 6."""
    # run lengths spread over one flush interval, so that kills fall at every phase of it
    losses = [kill_loss(base, 3.0 + 0.1 * k, tmp) for k in range(6)]
    print("  data lost: " + ", ".join(f"{x:.2f}" for x in losses) + f" s (max {max(losses):.2f})")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--scales", type=float, nargs="+", default=[1, 2, 4, 8, 12, 16, 24])
    parser.add_argument("--cpu-runs", type=int, default=5, help="runs of the CPU figure")
    parser.add_argument(
        "--sections", nargs="+", choices=SECTIONS, default=SECTIONS, help="what to measure"
    )
    parser.add_argument("--records", type=Path, nargs="*", default=[], help="real records")
    args = parser.parse_args()
    base = SystemTraffic()
    system_rate = base.bytes_per_second
    messages = sum(1 for _ in base.messages(1.0))
    print(f"system rate: {system_rate / 1e6:.2f} MB/s of payload, {messages} messages/s")
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        if "writer" in args.sections:
            print("\n1. writer alone")
            writer_alone(base, system_rate, tmp)
        if "cpu" in args.sections:
            print(
                f"\n2. recorder CPU at the system rate, {args.seconds:g} s runs (publisher BLOCK)"
            )
            cpu_at_system_rate(base, args.seconds, args.cpu_runs, tmp)
        if "headroom" in args.sections:
            print(f"\n3. live recorder, {args.seconds:g} s per scale (publisher BLOCK)")
            headroom_factor(base, args.scales, args.seconds, tmp)
        if "bus" in args.sections:
            print("\n4. the bus at 1× with the live QoS (qos_for)")
            bus_losses(base, args.seconds, tmp)
        if "real" in args.sections:
            print(f"\n5. a real run: aicub sim + aicub record, {args.seconds:g} s")
            real_run(args.seconds, tmp)
        if "kill" in args.sections:
            print("\n6. kill -9 of the recorder at 1× (flush interval 0.5 s)")
            kill_losses(base, tmp)
    if args.records:
        print("\n7. real records")
        record_rates(args.records)
    return 0


if __name__ == "__main__":
    sys.exit(main())
