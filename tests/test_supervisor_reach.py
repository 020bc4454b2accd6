"""``aicub up`` of the shipped reach deployment: the arm reaches, and the run recovers when the
vision and the arm controller are killed (judged by the simulator's ground truth)."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from deploy.deployment import shipped
from deploy.harness import Deployed, wait_until
from protocols import keys
from protocols.messages import WorldTruth
from protocols.rpc import encode_request
from robot_sim.mjcf import MARKER_RADIUS, OBJECT_RADIUS
from support.handover import obeys

pytestmark = pytest.mark.slow

#: Hand marker and object surfaces within this (m): the arm has reached the object.
REACHED = 0.010
#: Where the object goes once the killed components are back (reachable, in both eyes' view).
SECOND_OBJECT = [-0.35, 0.0, 0.15]


class Truth:
    """The latest ground truth from the simulator."""

    def __init__(self, d: Deployed) -> None:
        self.latest: WorldTruth | None = None
        d.bus().subscribe(keys.world_truth("icubSim"), WorldTruth, self._on)

    def _on(self, _key: str, message: WorldTruth) -> None:
        self.latest = message

    def surface_gap(self) -> float:
        assert self.latest is not None, "no world truth"
        centres = np.linalg.norm(np.subtract(self.latest.hand_right, self.latest.object))
        return float(centres - MARKER_RADIUS - OBJECT_RADIUS)

    def wait_reached(self, d: Deployed, timeout: float = 120.0) -> float:
        """Wait until the hand is at the object; returns the sim time it got there."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.latest is not None and self.surface_gap() <= REACHED:
                return self.latest.t
            assert d.proc.poll() is None, d.log()[-4000:]
            time.sleep(0.1)
        raise AssertionError(f"not reached: surfaces {self.surface_gap():.3f} m apart")


def replace_by_sigkill(d: Deployed, name: str) -> None:
    old = d.unit(name)["pid"]
    os.kill(old, signal.SIGKILL)
    d.wait_for(
        f"{name} to be restarted",
        lambda s: any(
            u["name"] == name and u["alive"] and u["pid"] not in (None, old) for u in s["units"]
        ),
        timeout=120,
    )


def test_reach_deployment_reaches_and_recovers_from_killed_components(tmp_path):
    d = Deployed(shipped("reach"), tmp_path / "runs", "reach", tmp_path / "reach.out")
    try:
        status = d.wait_up(180)
        states = d.states(status)
        assert states.pop("arm_ik") == "stopped"  # the standby for `aicub swap`
        assert set(states.values()) == {"running"}
        assert status["in_charge"] == {"head": "head", "torso": "arm_ai", "right_arm": "arm_ai"}

        truth = Truth(d)
        t_reached = truth.wait_reached(d)
        print(f"reached at sim t = {t_reached:.2f} s")

        replace_by_sigkill(d, "vision")
        replace_by_sigkill(d, "arm_ai")
        # The restarted controller has the same name, so it is still the one the robot obeys.
        obeys(d, "right_arm", "arm_ai")
        obeys(d, "torso", "arm_ai")

        reply = d.bus().call(
            keys.world_rpc("icubSim"), encode_request("set_object", position=SECOND_OBJECT)
        )
        assert reply["ok"]
        t_moved = truth.latest.t
        wait_until("a world truth after the move", lambda: truth.latest.t > reply["t"], 10.0)
        assert truth.surface_gap() > REACHED  # the object moved away from the hand
        t_again = truth.wait_reached(d)
        print(f"reached the moved object {t_again - t_moved:.2f} s (sim) after it moved")

        down = d.cli("down")
        assert down.returncode == 0, down.stderr
        assert d.proc.wait(60) == 0
        record = d.run_dir / "record.mcap"
        assert record.stat().st_size > 0
    finally:
        d.close()
