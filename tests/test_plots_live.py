"""A real short run — router, ``aicub sim``, ``aicub vision``, ``aicub record`` — looked at with
``aicub plot``, ``aicub video`` and ``aicub export --foxglove`` (run as the CLI, in processes).

The test side plays an arm controller: while it moves the right arm by velocity commands it
publishes a 3-D Belief every 20 ms of sim time, with μ = the encoders plus an offset that
decays, g_v(μ) the nominal marker at μ, s_v and ρ the hand and the object as vision reports
them. The simulated body has no discrepancy, so once μ has met the encoders the prediction
projected into the left image must land on the hand the vision service finds in the rendered
image.
"""

from __future__ import annotations

import contextlib
import math
import subprocess
import sys
import threading
import time

import cv2
import numpy as np
import pytest

from components.analysis.overlay import marks_at
from components.analysis.series import load_run
from components.recorder.process import status_key
from components.records.reader import Recording
from deploy.harness import ROOT, wait_until
from kinematics import nominal_model
from protocols import keys
from protocols.bus import Bus
from protocols.joints import joint_id
from protocols.messages import Belief, JointCommand, JointState, Observation
from protocols.rpc import encode_request
from tests.test_foxglove import read_export

pytestmark = pytest.mark.slow

ROBOT = keys.DEFAULT_ROBOT
JOINTS = ("torso/torso_yaw", "right_arm/shoulder_roll", "right_arm/shoulder_yaw", "right_arm/elbow")
RUN_SECONDS = 3.0  # of sim time, after the first state
OFFSET = math.radians(3.0)  # μ − q at the start, decaying with 0.3 s


class Controller:
    """The latest encoders and observations, and the Beliefs published from them."""

    def __init__(self, bus) -> None:
        self.bus = bus
        self.lock = threading.Lock()
        self.q: dict[str, float] = {}
        self.t: float | None = None
        self.seen: dict[str, Observation] = {}
        self.published = 0
        for part in ("torso", "head", "right_arm"):
            bus.subscribe(keys.state(ROBOT, part), JointState, self._state)
        for key in (keys.VISION_HAND, keys.VISION_OBJECT):
            bus.subscribe(key, Observation, self._seen)

    def _state(self, key: str, state: JointState) -> None:
        part = key.split("/")[-2]
        with self.lock:
            self.q.update(
                {joint_id(part, n): x for n, x in zip(state.names, state.position, strict=True)}
            )
            if part == "right_arm":
                self.t = state.t

    def _seen(self, key: str, observation: Observation) -> None:
        with self.lock:
            self.seen[key] = observation

    def step(self, t0: float, model) -> None:
        with self.lock:
            t, q = self.t, dict(self.q)
            hand = self.seen.get(keys.VISION_HAND)
            target = self.seen.get(keys.VISION_OBJECT)
        sp = np.array([q.get(j, 0.0) for j in JOINTS])
        mu = sp + OFFSET * math.exp(-(t - t0) / 0.3)
        config = {**q, **dict(zip(JOINTS, mu, strict=True))}
        predicted = model.marker_position("right", config)
        seen = None if hand is None or hand.xyz is None else np.array(hand.xyz)
        ev = None if seen is None else list(seen - predicted)
        belief = Belief(
            t=t,
            seq=self.published,
            controller="live",
            space="3d",
            joints=list(JOINTS),
            mu=list(mu),
            mu_dot=[0.0] * 4,
            action=[0.0] * 4,
            encoders=list(sp),
            free_energy=0.5 * float(np.sum((sp - mu) ** 2) / 0.1),
            error_proprio=list(sp - mu),
            error_dynamics=[0.0] * 4,
            error_visual=ev,
            hand_predicted=list(predicted),
            hand_seen=None if seen is None else list(seen),
            attractor=None if target is None or target.xyz is None else [*target.xyz, 1.0],
        )
        self.bus.publish(keys.belief("live"), belief)
        self.published += 1
        command = JointCommand(t, self.published, "live", "velocity", ["elbow"], [-math.radians(6)])
        self.bus.publish(keys.command(ROBOT, "right_arm", command.source), command)


def recorded_beliefs(bus: Bus) -> int:
    """How many of the live controller's beliefs the recorder has written so far."""
    status = bus.call(status_key("recorder"), encode_request("status"))
    return status["counts"].get(keys.belief("live"), 0)


def cli(*args: str, timeout: float = 120.0) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "deploy.cli", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_a_real_run_plots_films_and_exports(stack, tmp_path):
    record = tmp_path / "run.mcap"
    stack.start("sim", ["sim"])
    stack.wait_alive("sim")
    stack.start("vision", ["vision"])
    stack.wait_alive("vision")
    stack.start("recorder", ["record", "-o", str(record)])
    stack.wait_alive("recorder")
    controller = Controller(stack.bus())
    model = nominal_model()
    deadline = time.monotonic() + 60
    while controller.t is None or not controller.seen:
        assert time.monotonic() < deadline, "no states or observations"
        time.sleep(0.05)
    t0 = controller.t
    last = -1.0
    while controller.t < t0 + RUN_SECONDS:
        assert time.monotonic() < deadline, "the run took too long"
        if controller.t >= last + 0.02:  # every 20 ms of sim time
            last = controller.t
            controller.step(t0, model)
        time.sleep(0.002)
    # The last beliefs reach the recorder (it may drop a few: the check below allows 10 %).
    with contextlib.suppress(TimeoutError):
        wait_until(
            "every belief recorded",
            lambda: recorded_beliefs(controller.bus) >= controller.published,
            5.0,
            0.1,
        )
    assert stack.stop("recorder") == 0
    assert Recording(record).closed_cleanly

    run = load_run(record)
    live = run.beliefs["live"]
    assert controller.published > 50 and len(live.t) >= 0.9 * controller.published
    assert np.isfinite(live.hand_seen).any() and np.isfinite(live.target).any()

    # Figures of this run.
    figures = tmp_path / "figures"
    printed = cli("plot", str(record), "-o", str(figures))
    names = {p.name for p in figures.iterdir()}
    assert {"paths_live.png", "belief_live.png", "prediction_errors_live.png"} <= names
    assert {"free_energy.png", "target_error.png", "encoders.png"} <= names
    assert "paths_live.png: live: seen, predicted, target and true hand paths (3d)" in printed
    elbow = run.joints["right_arm"].names.index("elbow")
    moved = np.degrees(np.ptp(run.joints["right_arm"].position[:, elbow]))
    assert moved > 10  # 6 deg/s for 3 s: the paths figure shows a real motion

    # The prediction projected into the left image sits on the hand vision found there.
    camera = run.cameras["left"]
    hand = run.observations[keys.VISION_HAND]
    gaps = []
    for i, t in enumerate(hand.t):
        if t < t0 + 1.5 or not np.isfinite(hand.left[i]).all():
            continue  # μ has not met the encoders yet, or the hand is not seen
        marks = {m.kind: m for m in marks_at(run, "left", t, camera, model) if m.label == "live"}
        if "prediction" in marks:
            gaps.append(
                np.hypot(
                    marks["prediction"].u - hand.left[i, 0], marks["prediction"].v - hand.left[i, 1]
                )
            )
    assert len(gaps) > 20
    assert np.median(gaps) < 1.0 and max(gaps) < 3.0, gaps  # measured: 0.11 and 0.7 px

    # The video: one frame per stereo pair of the record.
    film = tmp_path / "run.mp4"
    printed = cli("video", str(record), "-o", str(film), "--both")
    pairs = min(
        Recording(record).channel_counts()[keys.camera(ROBOT, e)][1] for e in ("left", "right")
    )
    capture = cv2.VideoCapture(str(film))
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    capture.release()
    assert pairs - 2 <= count <= pairs and f"{count} frames" in printed

    # Foxglove: every typed message kept, each decoded by Foxglove's own definitions.
    exported = tmp_path / "run.foxglove.mcap"
    cli("export", str(record), "--foxglove", "-o", str(exported))
    topics, problems = read_export(exported)
    assert problems == []
    counts = {topic: len(messages) for topic, (_, _, messages) in topics.items()}
    for key, (schema, count) in Recording(record).channel_counts().items():
        if schema and schema != "Liveliness":
            assert counts[key] == count, key
    assert counts["tf"] >= 0.9 * len(run.joints["torso"].t)
    assert {"markers/truth", "markers/vision", "markers/controllers/live"} <= set(counts)
