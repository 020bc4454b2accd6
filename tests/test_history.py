"""The joint history as the controllers read it: one reading per tick, the nearest one back.

(Vision's interpolated reads are tested with the stereo pairing, ``tests/test_vision_sync.py``.)
"""

from __future__ import annotations

from components.history import JointHistory


def ticks() -> JointHistory:
    history = JointHistory(restart_gap=0.0)
    for k in range(5):  # ticks at 0, 125, …, 500 ms (exact in binary: ties are ties)
        history.record(0.125 * k, {"torso/torso_yaw": float(k), "right_arm/elbow": -float(k)})
    return history


def test_nearest_is_the_nearest_tick_and_the_earlier_one_of_a_tie():
    history = ticks()
    assert history.nearest(0.18) == {"torso/torso_yaw": 1.0, "right_arm/elbow": -1.0}
    assert history.nearest(0.19)["torso/torso_yaw"] == 2.0
    assert history.nearest(0.3125)["torso/torso_yaw"] == 2.0  # halfway between 250 and 375 ms
    assert history.nearest(-1.0)["torso/torso_yaw"] == 0.0
    assert history.nearest(9.0)["torso/torso_yaw"] == 4.0
    assert JointHistory(restart_gap=0.0).nearest(0.0) is None


def test_readings_older_than_the_horizon_behind_the_newest_are_dropped():
    history = JointHistory(horizon=0.25, restart_gap=0.0)
    for k in range(5):
        history.record(0.125 * k, {"torso/torso_yaw": float(k)})
    assert history.nearest(0.0)["torso/torso_yaw"] == 2.0  # 250 ms is the oldest kept
    assert history.latest == 0.5


def test_a_tick_going_back_starts_a_new_history():
    history = ticks()
    history.record(0.4, {"torso/torso_yaw": 9.0, "right_arm/elbow": 9.0})
    assert history.nearest(0.0) == {"torso/torso_yaw": 9.0, "right_arm/elbow": 9.0}
    history.clear()
    assert history.nearest(0.4) is None and history.latest is None
