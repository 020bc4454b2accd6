"""The descent's clock: ticks of sim time become Euler step sizes."""

from __future__ import annotations

import numpy as np
import pytest

from components.active_inference.descent import Descent
from components.active_inference.free_energy import StepLimits, Variances


def descent() -> Descent:
    limits = StepLimits(np.full(2, -1.0), np.full(2, 1.0), 1.0, 1.0)
    return Descent(0.02, Variances(1.0, 1.0, 1.0), 0.1, np.ones(2), limits)


def test_a_tick_steps_by_the_sim_time_since_the_last_one_or_a_period_after_a_gap():
    d = descent()
    d.reset(10.0, np.array([0.5, 2.0]))
    assert d.state.mu.tolist() == [0.5, 1.0]  # clipped into the belief limits
    assert d.tick(10.03) == pytest.approx(0.03)
    assert d.tick(10.03) == 0.02  # the same time again: a period, not zero
    assert d.tick(10.1) == pytest.approx(0.07)  # 3.5 periods: taken as it is, up to 5
    assert d.tick(10.21) == 0.02  # 5.5 periods: a pause, one period
    assert d.tick(3.0) == 0.02  # back in time: a robot restart


def test_a_step_before_reset_is_refused():
    with pytest.raises(RuntimeError, match="before reset"):
        descent().step(None, None, 0.02)
