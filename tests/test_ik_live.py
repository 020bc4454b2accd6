"""The IK baseline on the simulated robot (router + aicub sim + aicub arm --controller ik).

On the nominal robot it reaches within 2 mm after the set duration; on a robot that differs
from its model (the real-robot discrepancy) it arrives where the model says, with the model's
error: open loop, nothing corrects it. Times are sim seconds, distances from ground truth.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from protocols import keys
from protocols.messages import Belief, Target, WorldTruth

pytestmark = pytest.mark.slow

ROBOT = "icubSim"
VERTEX = np.array([-0.325, 0.0, 0.20])  # a vertex of the paper's prism
DURATION = 4.0


class Latest:
    def __init__(self, bus) -> None:
        self.lock = threading.Lock()
        self.truth: list[WorldTruth] = []
        self.beliefs: list[Belief] = []
        bus.subscribe(keys.world_truth(ROBOT), WorldTruth, lambda _k, m: self._add(self.truth, m))
        bus.subscribe(keys.belief("ik"), Belief, lambda _k, m: self._add(self.beliefs, m))

    def _add(self, into: list, message) -> None:
        with self.lock:
            into.append(message)

    def after(self, into: list, t: float) -> list:
        with self.lock:
            return [m for m in into if m.t >= t]


def move(bus, latest: Latest, t0_wall_timeout: float = 90.0) -> tuple[float, list[WorldTruth]]:
    """Send the vertex until the controller has it; wait DURATION + 2 s of sim time."""
    deadline = time.monotonic() + t0_wall_timeout
    target = Target(t=0.0, seq=1, space="3d", position=VERTEX.tolist())
    while True:
        bus.publish(keys.target("ik"), target)
        time.sleep(0.2)
        planned = [b for b in latest.after(latest.beliefs, 0.0) if b.attractor is not None]
        if planned:
            break
        assert time.monotonic() < deadline, "the IK controller never took the target"
    start = planned[0].t
    while not latest.after(latest.truth, start + DURATION + 2.0):
        assert time.monotonic() < deadline, "sim time stuck"
        time.sleep(0.1)
    return start, latest.after(latest.truth, start)


def test_ik_reaches_on_the_nominal_robot_and_keeps_the_model_error_on_a_discrepant_one(stack):
    stack.start("sim", ["sim"])
    stack.wait_alive("sim")
    stack.start("ik", ["arm", "--controller", "ik", "--name", "ik", "--duration", str(DURATION)])
    stack.wait_alive("ik")
    bus = stack.bus()
    latest = Latest(bus)

    start, truth = move(bus, latest)
    errors = np.array([np.linalg.norm(np.array(m.hand_right) - VERTEX) for m in truth])
    times = np.array([m.t for m in truth]) - start
    assert errors[-1] < 0.002
    arrived = times[np.argmax(errors < 0.003)]
    assert DURATION - 1.0 < arrived < DURATION + 1.0
    print(
        f"\nnominal robot: within 3 mm after {arrived:.2f} s (duration {DURATION} s); "
        f"final error {1000 * errors[-1]:.2f} mm; solve residual "
        f"{latest.beliefs[-1].free_energy * 1000:.3f} mm"
    )

    # The same target on a robot that is not its model (sim time starts again at 0: the
    # controller resets, keeps the target and solves it again from the new encoders).
    stack.stop("sim")
    latest.truth.clear()
    latest.beliefs.clear()
    stack.start("sim", ["sim", "--discrepancy", "real-robot", "--seed", "1"])
    start, truth = move(bus, latest)
    final = truth[-1]
    open_loop_error = np.linalg.norm(np.array(final.hand_right) - VERTEX)
    belief = latest.beliefs[-1]
    assert np.linalg.norm(np.array(belief.hand_predicted) - VERTEX) < 0.003  # the model: there
    assert open_loop_error > 0.005  # the robot: not there
    print(
        f"real-robot discrepancy (seed 1): the model's hand within "
        f"{1000 * np.linalg.norm(np.array(belief.hand_predicted) - VERTEX):.1f} mm, the real "
        f"hand {1000 * open_loop_error:.1f} mm from the target"
    )
