"""What the live view adds: the delay from a message on the bus to the viewer and to a page's
WebSocket, its install size.

    MUJOCO_GL=egl .venv/bin/python -m benchmarks.view_bench [--seconds 10]

A router (``aicub router``) and two sessions on it: one publishes the traffic of a robot's
view (both eyes at 30 Hz, 320×240 rgb8; a controller's Belief at 50 Hz; four parts' states at
100 Hz), the other runs the viewer's own pipeline (``components/viewer/process.py``: zenoh
callbacks into the inbox, one thread decoding, mapping and handing the drawings to the page's
server, ``web.py``), with one WebSocket client on ``/data`` reading what a page reads. The
delay of a Belief is from just before its ``put`` to just after the web sink took its drawings
(queued for every page), and to when its free energy arrived at the client, on one clock
(one process); the images' drops are the inbox's. Install size: the files of the ``[view]``
extra's distributions (foxglove-sdk, websockets) as installed. The robot's real-time factor,
ticks and CPU with and without the viewer: ``benchmarks/cost_bench.py`` with and without
``--view``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from importlib import metadata
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from websockets.sync.client import connect

from components.viewer.inbox import Inbox
from components.viewer.process import Pipeline, SceneView, is_image, serve_live
from components.viewer.web import WebSink, web_server
from deploy.harness import RouterStack, free_port
from kinematics.camera import ICUB_SIM_CAMERA
from protocols import keys
from protocols.component import Lifecycle
from protocols.joints import PARTS
from protocols.messages import Belief, Image, JointState

VIEW_DISTRIBUTIONS = ("foxglove-sdk", "websockets")
#: The series of the benchmark's Belief that marks its arrival at the page.
MARK = "plots/free_energy/arm"


def installed_mib(name: str) -> float:
    files = metadata.distribution(name).files or []
    return sum(f.locate().stat().st_size for f in files if Path(f.locate()).is_file()) / 2**20


class Timed:
    """The view, noting when each Belief's drawings were logged."""

    def __init__(self, view: SceneView, sent: dict[int, float]) -> None:
        self.view = view
        self.sent = sent
        self.delays: list[float] = []

    def message(self, key, message, wall) -> None:
        self.view.message(key, message, wall)
        if isinstance(message, Belief) and message.seq in self.sent:
            self.delays.append(time.perf_counter() - self.sent[message.seq])

    def note(self, note) -> None:
        self.view.note(note)


def belief(t: float, seq: int) -> Belief:
    joints = [
        "torso/torso_yaw",
        "right_arm/shoulder_roll",
        "right_arm/shoulder_yaw",
        "right_arm/elbow",
    ]
    zeros = [0.0] * 4
    return Belief(
        t, seq, "arm", "3d", joints, zeros, zeros, zeros, zeros, 1.0, zeros, zeros,
        [0.0] * 3, [-0.3, 0.1, 0.1], [-0.3, 0.1, 0.1], [-0.3, 0.1, 0.1],
    )  # fmt: skip


def publish(stack: RouterStack, seconds: float, sent: dict[int, float]) -> None:
    """The robot's traffic for ``seconds`` of wall time, paced at real time."""
    bus = stack.bus()
    rng_image = bytes(range(256)) * (320 * 240 * 3 // 256)
    K = [float(k) for k in ICUB_SIM_CAMERA.matrix.ravel()]
    start = time.perf_counter()
    tick = 0
    while (elapsed := time.perf_counter() - start) < seconds:
        t = tick / 100
        for part, names in PARTS.items():
            zeros = [0.0] * len(names)
            bus.publish(keys.state("icubSim", part), JointState(t, tick, list(names), zeros, zeros))
        if tick % 2 == 0:
            sent[tick] = time.perf_counter()
            bus.publish(keys.belief("arm"), belief(t, tick))
        if tick % 3 == 0:
            for eye in ("left", "right"):
                image = Image(t, tick, f"{eye}_eye", 320, 240, "rgb8", rng_image, K)
                bus.publish(keys.camera("icubSim", eye), image)
        tick += 1
        time.sleep(max(0.0, tick / 100 - elapsed))


def read_page(port: int, sent: dict[int, float], delays: list[float], stop: Lifecycle) -> None:
    """What a page gets: the delay of each benchmark Belief's free energy arriving."""
    with connect(f"ws://127.0.0.1:{port}/data", max_size=None) as page:
        while not stop.is_set():
            try:
                raw = page.recv(timeout=0.5)
            except TimeoutError:
                continue
            if isinstance(raw, bytes):
                continue
            arrived = time.perf_counter()
            message = json.loads(raw)
            for frame in message.get("frames", []):
                seq = round(frame["t"] * 100)
                if seq in sent and any(d.get("path") == MARK for d in frame["d"]):
                    delays.append(arrived - sent[seq])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="wall seconds of traffic")
    args = parser.parse_args()
    sizes = {name: installed_mib(name) for name in VIEW_DISTRIBUTIONS}
    print("install size of the [view] extra (MiB):")
    for name, size in sizes.items():
        print(f"  {name:<14} {size:8.1f}")
    print(f"  {'total':<14} {sum(sizes.values()):8.1f}")
    sent: dict[int, float] = {}
    at_page: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        stack = RouterStack(Path(tmp))
        port = free_port()
        try:
            with web_server(WebSink(live=True), port, "127.0.0.1") as sink:
                timed = Timed(SceneView(sink.show), sent)
                bus = stack.bus()
                pipeline = Pipeline(timed, bus.rejections)
                stop = Lifecycle(lambda: None)
                inbox = Inbox(is_image)
                viewer = threading.Thread(target=serve_live, args=(bus, stop, pipeline, inbox))
                viewer.start()
                page = threading.Thread(target=read_page, args=(port, sent, at_page, stop))
                page.start()
                time.sleep(1.0)  # the subscriptions reach the router
                publish(stack, args.seconds, sent)
                time.sleep(1.0)
                stop.set()
                viewer.join()
                page.join()
        finally:
            stack.close()
    print(f"beliefs published {len(sent)}, shown {len(timed.delays)}; inbox drops {inbox.dropped}")
    for where, seconds in (("viewer", timed.delays), ("page's WebSocket", at_page)):
        delays = sorted(1000 * d for d in seconds)
        median, p90 = statistics.median(delays), delays[int(0.9 * len(delays))]
        print(
            f"bus → {where} delay (ms), {len(delays)} beliefs: median {median:.2f}, "
            f"p90 {p90:.2f}, max {delays[-1]:.2f}"
        )
    print(f"load average (1 min) at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
