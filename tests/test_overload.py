"""Overload: the bus flooded with 1 MiB messages while the robot reaches.

Half of the flood travels as images do (bulk priority, dropped under congestion), half with
blocking congestion control; the test's own session subscribes to it, so that one link
carries both the flood and the robot's states (as the recorder's does). No state may be
lost; the robot's obeyed commands and the controllers' cycles must keep their rate (50 a
second of sim time) and period, judged against the same deployment just before the flood
(the machine is shared, so absolute timings belong to benchmarks/faults_bench.py).
"""

from __future__ import annotations

import pytest

from support.campaign import Reach, overload_episode

pytestmark = pytest.mark.slow

#: The controllers' period T (s of sim time): 50 commands and beliefs a second.
PERIOD = 0.020


@pytest.fixture(scope="module")
def reach(tmp_path_factory):
    r = Reach(tmp_path_factory.mktemp("overload"))
    try:
        yield r
    finally:
        r.close()


def test_states_commands_and_control_cycles_keep_their_period_under_a_flood(reach):
    outcome = overload_episode(reach, mb_per_s=100.0, seconds=6.0)
    for key, value in sorted(outcome.figures.items()):
        print(f"{key:36s} {value:10.3f}")
    assert outcome.ok, outcome.problems
    f = outcome.figures
    assert f["flood_sent_mb_s"] > 20.0, "the flood was not a flood"
    # The machine is shared (2 cores): the judge is the same deployment without the flood.
    for name in ("command", "arm_ai_cycle", "head_cycle"):
        assert f[f"flood_{name}_hz"] > 0.8 * min(f[f"quiet_{name}_hz"], 1 / PERIOD), name
    for name in ("arm_ai_cycle", "head_cycle"):
        assert f[f"flood_{name}_p50_ms"] == pytest.approx(PERIOD * 1e3, abs=1.0), name
