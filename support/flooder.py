"""A process that floods the bus with large messages (overload tests and benchmarks).

    python -m support.flooder --connect tcp/127.0.0.1:7447 --mb-per-s 100 --seconds 6

Publishes ``--size-kib`` payloads alternately on ``flood/cam/0`` (bulk QoS from
``protocols.bus.qos_for``, as images travel: may be dropped under congestion) and on
``flood/bulk`` with blocking congestion control (a publisher that insists on delivery), at
``--mb-per-s`` in total (0: as fast as it can). Prints one JSON line: what it sent.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import zenoh

from protocols.bus import Bus, BusOptions

KEYS = ("flood/cam/0", "flood/bulk")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m support.flooder", description=__doc__)
    parser.add_argument("--size-kib", type=int, default=1024)
    parser.add_argument("--mb-per-s", type=float, default=100.0)
    parser.add_argument("--seconds", type=float, default=6.0)
    BusOptions.add_arguments(parser)
    args = parser.parse_args(argv)
    # Half noise, half flat, like a camera frame: what the recorder compresses costs it CPU.
    half = args.size_kib * 512
    payload = os.urandom(half) + bytes(args.size_kib * 1024 - half)
    with Bus(BusOptions.from_args(args)) as bus:
        bulk = bus.session.declare_publisher(
            KEYS[1], congestion_control=zenoh.CongestionControl.BLOCK
        )
        cam = bus.publisher(KEYS[0])
        interval = len(payload) / (args.mb_per_s * 1e6) if args.mb_per_s > 0 else 0.0
        sent = 0
        start = time.perf_counter()
        while (elapsed := time.perf_counter() - start) < args.seconds:
            (cam if sent % 2 == 0 else bulk).put(payload)
            sent += 1
            ahead = sent * interval - elapsed
            if ahead > 0:
                time.sleep(ahead)
        elapsed = time.perf_counter() - start
        bulk.undeclare()
    print(
        json.dumps(
            {"sent": sent, "seconds": elapsed, "mb_per_s": sent * len(payload) / elapsed / 1e6}
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
