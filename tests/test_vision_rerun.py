"""Re-running a component on a record: a fresh vision service fed the recorded images and
head/torso states reproduces the observations that were recorded live. The live record itself
is complete: every robot stream without a seq gap."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from components.records.reader import Recording
from deploy.harness import wait_until
from protocols import keys
from protocols.joints import PARTS
from protocols.messages import Observation

#: Live 3-D observations to record: about 3 s at the cameras' 30 Hz (longer on a loaded
#: machine, where vision drops pairs), so that every stream has more than 2 s recorded.
LIVE_OBSERVATIONS = 90
#: The robot server's streams (key → rate, Hz of sim time).
ROBOT_STREAMS = {
    **{keys.state(keys.DEFAULT_ROBOT, part): 100.0 for part in PARTS},
    keys.world_truth(keys.DEFAULT_ROBOT): 100.0,
    keys.skin(keys.DEFAULT_ROBOT, "right_hand"): 100.0,
    keys.skin(keys.DEFAULT_ROBOT, "left_hand"): 100.0,
    keys.camera(keys.DEFAULT_ROBOT, "left"): 30.0,
    keys.camera(keys.DEFAULT_ROBOT, "right"): 30.0,
}


def assert_complete(record) -> None:
    """Every robot stream recorded without a gap: consecutive ``seq`` from the first recorded
    message to the last, at its nominal rate in sim time."""
    seqs: dict[str, list[int]] = {key: [] for key in ROBOT_STREAMS}
    times: dict[str, list[float]] = {key: [] for key in ROBOT_STREAMS}
    for key, _lt, _pt, message in Recording(record).messages(list(ROBOT_STREAMS)):
        seqs[key].append(message.seq)
        times[key].append(message.t)
    for key, rate in ROBOT_STREAMS.items():
        got = seqs[key]
        assert len(got) > 2 * rate, f"{key}: {len(got)} messages"
        missing = sorted(set(range(got[0], got[-1] + 1)) - set(got))
        assert got == list(range(got[0], got[-1] + 1)), f"{key}: seq gaps, missing {missing[:20]}"
        span = times[key][-1] - times[key][0]
        assert (len(got) - 1) / span == pytest.approx(rate, rel=0.01), key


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
    # Enough live 3-D observations for the comparison (about 3 s of them).
    live: list[Observation] = []
    bus.subscribe(
        keys.VISION_HAND, Observation, lambda _k, m: live.append(m) if m.xyz is not None else None
    )
    wait_until("live observations", lambda: len(live) >= LIVE_OBSERVATIONS, 60.0)
    for name in ("recorder", "vision", "sim"):
        stack.stop(name)
    assert_complete(record)

    recorded = {
        round(m.t, 6): m
        for _k, _lt, _pt, m in Recording(record).messages([keys.VISION_HAND])
        if m.xyz is not None
    }
    assert len(recorded) > 30

    rerun: dict[float, Observation] = {}
    last_live = max(recorded)
    caught_up = threading.Event()

    def on_rerun(_key: str, observation: Observation) -> None:
        t = round(observation.t, 6)
        rerun.setdefault(t, observation)
        if t >= last_live:
            caught_up.set()

    bus.subscribe(keys.VISION_HAND, Observation, on_rerun)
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
    # The last replayed pairs may still be in the rerun vision's hands; it may also drop the
    # very last one, so this waits at most a few seconds.
    caught_up.wait(5.0)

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
