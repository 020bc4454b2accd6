"""What one message costs on the bus, by how it is published: express or batched, alone or in
a burst; through the router or over a direct link.

    .venv/bin/python -m benchmarks.bus_bench [--seconds 8] [--rate 700]

A router (``aicub router``), a subscriber process (one session on it, a zenoh ring channel
per key taken every 20 ms, as an :class:`~protocols.bus.Inbox` does) and this process
publishing 300-byte payloads at ``--rate`` messages a second: alone, or in bursts of seven
on seven keys at once (the robot's readings of one instant: four joint states, the truth,
two skins), with zenoh's ``express`` on (each message its own frame) and off (what is
queued together goes in one frame). For each it prints the CPU per message of the
publisher's process, the router's and the subscriber's (utime + stime from ``/proc``, every
thread: zenoh's runtime threads are most of it), and the median delay of single messages
from the publisher's ``put`` to the subscriber's callback, and of a round trip (a question
the subscriber answers at once, as a lockstep member answers a tick with its done).

Every case runs twice: both processes zenoh clients of the router (``routed``: every message
crosses it), and both peers linked to each other (``direct``, ``--direct``: the router only
introduced them).
"""

from __future__ import annotations

import argparse
import itertools
import multiprocessing
import os
import statistics
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from deploy.harness import RouterStack, cpu_seconds
from protocols.bus import BusOptions, qos_for

PAYLOAD = bytes(300)
BURST = 7


def subscriber(endpoint: str, direct: bool, ready, stop, out) -> None:
    session = zenoh.open(BusOptions(connect=[endpoint], direct=direct).zenoh_config())
    ring = session.declare_subscriber("bench/data/**", zenoh.handlers.RingChannel(1024))
    delays: list[float] = []

    def on_probe(sample: zenoh.Sample) -> None:
        delays.append(time.monotonic() - float(sample.payload.to_bytes().decode()))

    session.declare_subscriber("bench/probe", on_probe)
    answer = session.declare_publisher("bench/answer", **qos_for("bench/answer"))
    # Each question's number, echoed at once.
    session.declare_subscriber("bench/question", lambda sample: answer.put(sample.payload))
    ready.set()
    received, cpu0 = 0, cpu_seconds(os.getpid())
    while not stop.is_set():
        while ring.try_recv() is not None:
            received += 1
        time.sleep(0.02)
    out.put((received, cpu_seconds(os.getpid()) - cpu0, delays))
    session.close()


@dataclass
class Result:
    publisher_us: float
    router_us: float
    subscriber_us: float
    delay_ms: float
    round_trip_ms: float
    received: int
    sent: int


def round_trips(session: zenoh.Session, count: int = 200) -> list[float]:
    """``count`` numbered questions 5 ms apart, each waited for its own answer (one that comes
    after its wait gave up is not taken for the next's): their round trips (s)."""
    answered = threading.Condition()
    last = [-1]

    def on_answer(sample: zenoh.Sample) -> None:
        with answered:
            last[0] = int(sample.payload.to_bytes())
            answered.notify()

    session.declare_subscriber("bench/answer", on_answer)
    question = session.declare_publisher("bench/question", **qos_for("bench/question"))
    time.sleep(0.3)  # the subscription reaches the other side
    trips = []
    for number in range(count):
        start = time.monotonic()
        question.put(str(number).encode())
        with answered:
            if answered.wait_for(lambda n=number: last[0] == n, timeout=1.0):
                trips.append(time.monotonic() - start)
        time.sleep(0.005)
    return trips


def run(
    endpoint: str,
    router_pid: int,
    seconds: float,
    rate: float,
    burst: int,
    express: bool,
    direct: bool,
):
    ctx = multiprocessing.get_context("spawn")
    ready, stop, out = ctx.Event(), ctx.Event(), ctx.Queue()
    child = ctx.Process(target=subscriber, args=(endpoint, direct, ready, stop, out))
    child.start()
    ready.wait(30)
    session = zenoh.open(BusOptions(connect=[endpoint], direct=direct).zenoh_config())
    qos = {**qos_for("bench/data"), "express": express}  # a state's, express or not
    publishers = [session.declare_publisher(f"bench/data/{i}", **qos) for i in range(burst)]
    probe = session.declare_publisher("bench/probe", **qos)
    time.sleep(1.0)  # the subscriptions reach the router (and direct peers have linked)
    sent = 0
    cpu0, router0 = cpu_seconds(os.getpid()), cpu_seconds(router_pid)
    start = time.monotonic()
    while time.monotonic() - start < seconds:
        for publisher in publishers:
            publisher.put(PAYLOAD)
        sent += burst
        time.sleep(max(0.0, start + sent / rate - time.monotonic()))
    cpu, router = cpu_seconds(os.getpid()) - cpu0, cpu_seconds(router_pid) - router0
    for _ in range(200):  # single messages, 5 ms apart: the delay of one alone
        probe.put(f"{time.monotonic():.9f}".encode())
        time.sleep(0.005)
    time.sleep(0.3)
    trips = round_trips(session)
    stop.set()
    received, sub_cpu, delays = out.get(timeout=30)
    child.join(10)
    session.close()
    return Result(
        publisher_us=cpu / sent * 1e6,
        router_us=router / sent * 1e6,
        subscriber_us=sub_cpu / max(received, 1) * 1e6,
        delay_ms=statistics.median(delays) * 1e3 if delays else float("nan"),
        round_trip_ms=statistics.median(trips) * 1e3 if trips else float("nan"),
        received=received,
        sent=sent,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=8.0, help="wall seconds per case")
    parser.add_argument("--rate", type=float, default=700.0, help="messages per second")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        stack = RouterStack(Path(tmp))
        try:
            router_pid = stack.procs["router"].pid
            print(
                f"{args.rate:.0f} messages of {len(PAYLOAD)} B a second, {args.seconds:g} s per "
                f"case; CPU per message (µs) of each process, all its threads; load average "
                f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
            )
            print(
                f"{'case':<36}{'publisher':>10}{'router':>8}{'subscriber':>12}{'delay':>10}"
                f"{'round trip':>13}"
            )
            for burst, express, direct in itertools.product(
                (1, BURST), (True, False), (False, True)
            ):
                r = run(stack.endpoint, router_pid, args.seconds, args.rate, burst, express, direct)
                case = ", ".join(
                    (
                        "direct" if direct else "routed",
                        "alone" if burst == 1 else f"bursts of {burst}",
                        "express" if express else "batched",
                    )
                )
                print(
                    f"{case:<36}{r.publisher_us:>10.0f}{r.router_us:>8.0f}"
                    f"{r.subscriber_us:>12.0f}{r.delay_ms:>8.2f} ms{r.round_trip_ms:>10.2f} ms"
                    + ("" if r.received == r.sent else f"  ({r.received} of {r.sent})")
                )
        finally:
            stack.close()


if __name__ == "__main__":
    main()
