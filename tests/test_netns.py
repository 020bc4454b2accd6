"""Network faults: the robot server on another "machine" (a network namespace linked by veth),
the router, vision and the controllers on this one; the cable is pulled for 2 s.

While it is out, the controllers get no state and send no command, so the robot's watchdog
stops the arm within 0.1 s; the robot server's zenoh session expires (1 s lease) and it
reconnects by itself when the cable is back; then states flow and the controllers command
the arm again, all without restarting any process (:func:`support.netns.pulled_cable_episode`).
Skipped where network namespaces are not allowed.
"""

from __future__ import annotations

import pytest

from support.netns import SplitStack, pulled_cable_episode, unavailable

pytestmark = pytest.mark.slow


@pytest.fixture
def split(tmp_path):
    why = unavailable()
    if why:
        pytest.skip(why)
    stack = SplitStack(tmp_path)
    try:
        yield stack
    finally:
        stack.close()


def test_a_pulled_cable_stops_the_robot_by_watchdog_and_everything_resumes(split):
    outcome = pulled_cable_episode(split, cut=2.0)
    figures = ", ".join(f"{k} {v:.3g}" for k, v in outcome.figures.items())
    print(f"\n{outcome.fault}: states back {outcome.recovery_s:.2f} s after; {figures}")
    assert outcome.ok, outcome.problems
