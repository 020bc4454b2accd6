"""The process shell's sim-time clock (components/control/loop.py ControlLoop), without a bus.

States are fed as the bus callbacks would (``_on_state``), and the loop's own step
(``_due_inputs``, then the controller's update, as ``run`` does) is driven by hand: ticks
must come every period T = 20 ms of the states' sim time at 100 Hz states, a late state is
a tick with the real elapsed sim time as its step, time going back is a robot restart that
resets the controller on the new encoders, and there is no tick while a part is missing.
"""

from __future__ import annotations

import numpy as np
import pytest

from components.active_inference import params
from components.control.controller import Inputs, Output
from components.control.loop import ControlLoop
from components.head.controller import ActiveInferenceHead
from protocols.joints import PARTS
from protocols.messages import EyeDetection, JointState, Observation

#: Head encoders (rad) inside the belief limits, and another set after a restart.
HEAD = {"neck_pitch": -0.3, "neck_yaw": -0.2, "eyes_tilt": -0.1}
HEAD_AFTER_RESTART = {"neck_pitch": -0.1, "neck_yaw": 0.2, "eyes_tilt": -0.05}


class RecordingHead(ActiveInferenceHead):
    """The real head controller, noting its resets, ticks and Euler step sizes."""

    def __init__(self) -> None:
        super().__init__("head", params.load("head"))
        self.resets: list[tuple[float, dict[str, float]]] = []
        self.ticks: list[float] = []
        self.steps: list[float] = []
        tick = self.descent.tick
        self.descent.tick = lambda t: self.steps.append(tick(t)) or self.steps[-1]

    def reset(self, t, encoders) -> None:
        self.resets.append((t, dict(encoders)))
        super().reset(t, encoders)

    def update(self, inputs: Inputs) -> Output:
        self.ticks.append(inputs.t)
        return super().update(inputs)


def state(part: str, t: float, position: dict[str, float] | None = None) -> JointState:
    names = list(PARTS[part])
    values = [(position or {}).get(n, 0.0) for n in names]
    return JointState(t=t, seq=0, names=names, position=values, velocity=[0.0] * len(names))


def feed(loop: ControlLoop, t: float, parts=("torso", "head"), head=HEAD) -> Inputs | None:
    """One state per part at sim time ``t`` (s); the loop steps only when a state woke it,
    as ``run`` does (its timed waits aside)."""
    due = None
    for part in parts:
        woken = loop.wakeups
        loop._on_state(part, state(part, t, head if part == "head" else None))
        inputs = loop._due_inputs()
        assert (inputs is not None) == (loop.wakeups > woken)  # woken exactly for a tick
        if inputs is not None:
            loop.controller.update(inputs)
            due = inputs
    return due


class CountingLoop(ControlLoop):
    """The loop, counting how often a state wakes it."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.wakeups = 0
        notify = self._cond.notify

        def counted(n: int = 1) -> None:
            self.wakeups += 1
            notify(n)

        self._cond.notify = counted


def new_loop() -> tuple[ControlLoop, RecordingHead]:
    controller = RecordingHead()
    return CountingLoop(None, controller, "head"), controller


def at_100_hz(start: float, stop: float) -> list[float]:
    return [round(start + 0.01 * k, 6) for k in range(round((stop - start) / 0.01) + 1)]


def test_ticks_every_period_of_sim_time_at_100_hz_states():
    loop, ctl = new_loop()
    for t in at_100_hz(5.0, 6.0):
        feed(loop, t)
    assert ctl.resets[0][0] == 5.0 and len(ctl.resets) == 1
    np.testing.assert_allclose(ctl.ticks, np.arange(5.0, 6.0 + 1e-9, 0.02), atol=1e-9)
    np.testing.assert_allclose(ctl.steps[1:], 0.02, atol=1e-9)  # the first: its own period
    assert loop.restarts == 0
    assert loop.wakeups == len(ctl.ticks)  # one wakeup a tick, not one a state
    # The encoders it keeps for the ticks' observations are those of the ticks' times.
    history = loop._history._series["head"].times
    np.testing.assert_allclose(history, ctl.ticks[-len(history) :], atol=1e-12)


@pytest.mark.parametrize(
    ("late", "ticks_after", "steps_after"),
    [
        (0.13, [0.13, 0.14, 0.16], [0.03, 0.01, 0.02]),  # on the 20 ms grid again
        (0.17, [0.17, 0.19, 0.21], [0.07, 0.02, 0.02]),  # ≥ 2T behind: a new grid
        (0.50, [0.50, 0.52, 0.54], [0.02, 0.02, 0.02]),  # a pause (> 5T): one period
    ],
)
def test_a_late_state_ticks_with_the_sim_time_that_passed(late, ticks_after, steps_after):
    loop, ctl = new_loop()
    for t in at_100_hz(0.0, 0.10):
        feed(loop, t)
    for t in at_100_hz(late, late + 0.04):
        feed(loop, t)
    assert ctl.ticks[-4] == pytest.approx(0.10)
    np.testing.assert_allclose(ctl.ticks[-3:], ticks_after, atol=1e-9)
    np.testing.assert_allclose(ctl.steps[-3:], steps_after, atol=1e-9)


def test_time_going_back_is_a_restart_that_resets_on_the_new_encoders():
    loop, ctl = new_loop()
    for t in at_100_hz(0.0, 1.0):
        feed(loop, t)
    seen = EyeDetection(True, 100.0, 80.0, 5.0)
    loop._add(loop._object, Observation(t=1.0, seq=1, left=seen, right=seen, xyz=[-0.3, 0, 0.1]))
    before = len(ctl.ticks)
    # The torso's clock restarts first: until the head's does too, no tick.
    assert feed(loop, 0.0, parts=("torso",)) is None
    assert len(ctl.ticks) == before and loop.restarts == 0
    first = feed(loop, 0.0, parts=("head",), head=HEAD_AFTER_RESTART)
    assert first is not None and first.t == 0.0
    assert first.object is None  # observations of the previous run are dropped
    assert loop.restarts == 1 and ctl.resets[-1][0] == 0.0
    # One step from the reset at the new encoders, with no error and no object: still there.
    mu = dict(zip(ctl.joints, ctl.state.mu, strict=True))
    assert mu == pytest.approx({f"head/{n}": v for n, v in HEAD_AFTER_RESTART.items()})
    for t in at_100_hz(0.01, 0.1):
        feed(loop, t, head=HEAD_AFTER_RESTART)
    np.testing.assert_allclose(ctl.ticks[before:], np.arange(0.0, 0.1 + 1e-9, 0.02), atol=1e-9)


def test_no_tick_while_a_part_is_missing():
    loop, ctl = new_loop()
    for t in at_100_hz(0.0, 0.5):
        assert feed(loop, t, parts=("torso",)) is None
    assert ctl.resets == [] and ctl.ticks == [] and ctl.state is None
    feed(loop, 0.51)
    assert ctl.ticks == [0.51] and len(ctl.resets) == 1
