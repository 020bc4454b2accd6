"""Re-running a component on a record: a fresh vision service fed the recorded images and
head/torso states reproduces the observations that were recorded live."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from components.records.reader import Recording
from protocols import keys
from protocols.messages import Observation


@pytest.mark.slow
def test_vision_rerun_on_a_record_matches_the_recorded_observations(stack, tmp_path):
    record = tmp_path / "live.mcap"
    stack.start("sim", ["sim"])
    stack.wait_alive("sim")
    stack.start("vision", ["vision"])
    stack.wait_alive("vision")
    stack.start("recorder", ["record", "-o", str(record)])
    stack.wait_alive("recorder")
    bus = stack.bus()
    seen = threading.Event()
    bus.subscribe(keys.VISION_HAND, Observation, lambda _k, m: seen.set())
    assert seen.wait(30), "no live observation"
    time.sleep(3.0)
    for name in ("recorder", "vision", "sim"):
        stack.stop(name)

    recorded = {
        round(m.t, 6): m
        for _k, _lt, _pt, m in Recording(record).messages([keys.VISION_HAND])
        if m.xyz is not None
    }
    assert len(recorded) > 30

    rerun: dict[float, Observation] = {}
    bus.subscribe(keys.VISION_HAND, Observation, lambda _k, m: rerun.setdefault(round(m.t, 6), m))
    stack.start("vision2", ["vision"])
    stack.wait_alive("vision")
    replay = stack.start(
        "replay",
        [
            "replay",
            str(record),
            "--reliable",
            "--rate",
            "0.5",
            "--keys",
            "icubSim/cam/*",
            "icubSim/head/state",
            "icubSim/torso/state",
        ],
    )
    assert replay.wait(120) == 0, stack.log("replay")
    time.sleep(1.0)

    common = sorted(set(recorded) & set(rerun))
    # The live service may drop a pair when it falls behind; the slower replay drops fewer.
    assert len(common) >= 0.8 * len(recorded)
    errors = [
        np.linalg.norm(np.subtract(recorded[t].xyz, rerun[t].xyz))
        for t in common
        if rerun[t].xyz is not None
    ]
    assert len(errors) >= 0.95 * len(common)
    pixel = [abs(recorded[t].left.u - rerun[t].left.u) for t in common]
    # Same images and same encoders: the same detections, up to the encoder sample the
    # live service had when each pair arrived (it extrapolates a late state by velocity).
    assert np.median(errors) < 1e-6 and max(errors) < 5e-4
    assert max(pixel) < 1e-6
