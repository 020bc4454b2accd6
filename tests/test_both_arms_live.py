"""``aicub up`` of the shipped both-arms deployment in lockstep: each arm reaches its own 3-D
target at the same time, judged by the simulator's ground truth, and the torso is commanded by
the right arm's controller alone while the left arm reaches with it moving under it.

The robot starts paused, so that both controllers are up before either arm moves."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from deploy.deployment import shipped
from deploy.harness import Deployed
from protocols import keys
from protocols.lockstep import clock_call
from protocols.messages import JointState, Observation, WorldTruth
from support.handover import part_info

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

pytestmark = pytest.mark.slow

ROBOT = "icubSim"
#: A hand marker this close to its target (m, true centres) has reached it.
REACHED = 0.01
#: Sim seconds both hands are given to be at their targets together.
WITHIN_S = 15.0


def in_lockstep(folder: Path) -> Path:
    """The shipped deployment with its robot in lockstep, as fast as every process allows,
    paused until resumed."""
    doc = tomllib.loads(shipped("both-arms").read_text())
    sim = next(c for c in doc["component"] if c["command"] == "sim")
    sim["clock"] = "lockstep"
    sim["args"][sim["args"].index("--rtf") + 1] = "max"
    sim["args"].append("--paused")
    path = folder / "both-arms.toml"
    path.write_text(tomli_w.dumps(doc))
    return path


def targets(path: Path) -> dict[str, np.ndarray]:
    """Each arm's target (m) from its controller's ``--target`` in the deployment file."""
    out = {}
    for c in tomllib.loads(path.read_text())["component"]:
        if c["command"] == "arm":
            args = c["args"]
            i = args.index("--target")
            out[args[args.index("--arm") + 1]] = np.array([float(x) for x in args[i + 1 : i + 4]])
    return out


#: Where vision reports each hand's marker.
HAND_KEYS = {"right": keys.VISION_HAND, "left": keys.VISION_HAND_LEFT}


class Truth:
    """Every ground-truth message, the torso's states and each hand's observation, in arrival
    order."""

    def __init__(self, d: Deployed) -> None:
        self.messages: list[WorldTruth] = []
        self.torso: list[JointState] = []
        self.seen: dict[str, list[Observation]] = {arm: [] for arm in HAND_KEYS}
        bus = d.bus()
        bus.subscribe(keys.world_truth(ROBOT), WorldTruth, lambda _k, m: self.messages.append(m))
        bus.subscribe(keys.state(ROBOT, "torso"), JointState, lambda _k, m: self.torso.append(m))
        for arm, key in HAND_KEYS.items():
            bus.subscribe(key, Observation, lambda _k, m, arm=arm: self.seen[arm].append(m))

    def wait_sim(self, d: Deployed, until: float, wall_timeout: float) -> None:
        deadline = time.monotonic() + wall_timeout
        while not self.messages or self.messages[-1].t < until:
            assert time.monotonic() < deadline, "sim time stuck"
            assert d.proc.poll() is None, d.log()[-4000:]
            time.sleep(0.2)


def test_both_arms_reach_their_own_targets_at_once_and_only_the_right_arm_drives_the_torso(
    tmp_path,
):
    path = in_lockstep(tmp_path)
    goal = targets(path)
    d = Deployed(path, tmp_path / "runs", "both-arms", tmp_path / "both-arms.out")
    try:
        status = d.wait_up(180)
        assert status["in_charge"] == {
            "head": "head",
            "torso": "arm_right",
            "right_arm": "arm_right",
            "left_arm": "arm_left",
        }
        truth = Truth(d)
        clock_call(d.bus(), "resume")
        truth.wait_sim(d, 0.0, 60.0)
        start = truth.messages[0]
        truth.wait_sim(d, start.t + WITHIN_S, 300.0)
        # One snapshot: the truths keep coming while the errors are computed.
        messages = list(truth.messages)
        t = np.array([m.t for m in messages]) - start.t
        error = {
            arm: np.linalg.norm(
                [m.hand_right if arm == "right" else m.hand_left for m in messages] - goal[arm],
                axis=1,
            )
            for arm in ("right", "left")
        }
        for arm in ("right", "left"):
            first = np.flatnonzero(error[arm] <= REACHED)
            reached = f"{t[first[0]]:.1f} s" if len(first) else "never"
            print(
                f"{arm}: {100 * error[arm][0]:.1f} cm off at the start, reached {reached}, "
                f"{100 * error[arm][-1]:.2f} cm at {t[-1]:.0f} s"
            )
            assert error[arm][0] > 0.05  # each arm had somewhere to go
            # Vision sees each hand in stereo, at its target (vision/hand, vision/hand_left).
            last = truth.seen[arm][-1]
            assert last.xyz is not None, f"vision lost the {arm} hand"
            seen_error = np.linalg.norm(np.subtract(last.xyz, goal[arm]))
            print(f"{arm}: seen {100 * seen_error:.2f} cm from the target at the end")
            assert seen_error <= REACHED
        both = np.flatnonzero((error["right"] <= REACHED) & (error["left"] <= REACHED))
        assert len(both), "the two hands were never at their targets together"
        print(f"both within {100 * REACHED:.0f} cm from {t[both[0]]:.1f} s")
        assert error["right"][-1] <= REACHED and error["left"][-1] <= REACHED  # and stay there

        yaw = truth.torso[0].names.index("torso_yaw")
        turned = np.degrees(truth.torso[-1].position[yaw] - truth.torso[0].position[yaw])
        print(f"torso_yaw turned {turned:.1f} deg")
        assert abs(turned) > 2.0  # the left arm reached with the torso moving under it
        torso = part_info(d, "torso")
        assert set(torso["obeyed"]) == {"arm_right"}
        assert "arm_left" not in torso["ignored"]  # it never commanded the torso at all
    finally:
        d.close()
