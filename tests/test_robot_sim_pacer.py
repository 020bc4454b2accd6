"""The robot server's pacer on a fake wall clock: sim time = rtf × wall time, no catch-up
bursts after a stall."""

from __future__ import annotations

import pytest

from robot_sim.server import Pacer

STEP = 0.001  # s of sim time per physics step, as the server


class FakeClock:
    """Wall time that moves only when slept on, or when a step ``costs`` time."""

    def __init__(self) -> None:
        self.now = 100.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        assert seconds > 0
        self.sleeps.append(seconds)
        self.now += seconds


def run(pacer: Pacer, clock: FakeClock, sim_seconds: float, cost: float = 0.0, t0: float = 0.0):
    """Step sim time by 1 ms up to ``t0 + sim_seconds``, each step costing ``cost`` s of wall."""
    steps = round(sim_seconds / STEP)
    for i in range(1, steps + 1):
        clock.now += cost
        pacer.wait(t0 + i * STEP)
    return t0 + steps * STEP


@pytest.mark.parametrize("rtf", [1.0, 2.0, 0.5])
def test_sim_time_runs_at_rtf_times_wall_time(rtf):
    clock = FakeClock()
    pacer = Pacer(rtf, clock=clock, sleep=clock.sleep)
    start = clock.now
    pacer.wait(0.0)
    run(pacer, clock, 10.0, cost=0.0002)
    # 10 s of sim time take 10 / rtf s of wall time, to within the last step's due time.
    assert clock.now - start == pytest.approx(10.0 / rtf, abs=2e-3)
    assert pacer.achieved == pytest.approx(rtf, rel=1e-2)
    assert pacer.resets == 0


def test_rtf_2_gives_2_sim_seconds_per_wall_second():
    clock = FakeClock()
    pacer = Pacer(2.0, clock=clock, sleep=clock.sleep)
    pacer.wait(0.0)
    start = clock.now
    t = run(pacer, clock, 6.0)
    assert t / (clock.now - start) == pytest.approx(2.0, rel=1e-3)


def test_rtf_none_never_sleeps_and_measures_what_it_achieves():
    clock = FakeClock()
    pacer = Pacer(None, clock=clock, sleep=clock.sleep)
    run(pacer, clock, 30.0, cost=0.0001)  # a step costs 0.1 ms: 10× real time, 3 s of wall
    assert clock.sleeps == []
    assert pacer.achieved == pytest.approx(10.0, rel=1e-2)


def test_a_lag_over_max_lag_restarts_the_schedule_instead_of_bursting():
    clock = FakeClock()
    pacer = Pacer(1.0, max_lag=0.1, clock=clock, sleep=clock.sleep)
    pacer.wait(0.0)
    t = run(pacer, clock, 1.0)
    clock.now += 0.5  # the physics thread stalls for half a second
    sleeps_before = len(clock.sleeps)
    pacer.wait(t + STEP)
    assert pacer.resets == 1
    # From the stall on, steps are paced again at once: a step of 1 ms waits its 1 ms.
    resumed = clock.now
    run(pacer, clock, 1.0, t0=t + STEP)
    assert len(clock.sleeps) > sleeps_before
    assert clock.now - resumed == pytest.approx(1.0, abs=2e-3)


def test_a_lag_within_max_lag_is_caught_up():
    clock = FakeClock()
    pacer = Pacer(1.0, max_lag=0.1, clock=clock, sleep=clock.sleep)
    start = clock.now
    pacer.wait(0.0)
    t = run(pacer, clock, 1.0)
    clock.now += 0.05  # a short stall: the next 50 steps run without sleeping
    t = run(pacer, clock, 1.0, t0=t)
    assert pacer.resets == 0
    assert clock.now - start == pytest.approx(t, abs=2e-3)  # back on the original schedule
