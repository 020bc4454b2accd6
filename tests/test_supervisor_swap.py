"""Swapping the arm's controller at runtime, mid-reach, judged from the robot's side: the
robot server's log of which source it obeyed, at which sim time, on every part the
controllers command, and the simulator's ground truth of where the hand went."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from deploy import control
from deploy.harness import ComponentSpec, Deployed, start_deployment
from protocols import keys
from protocols.messages import Target, WorldTruth
from support.handover import handover, obeys, part_info

pytestmark = pytest.mark.slow

PERIOD = 0.020  # s of sim time: the controllers' period T
PARTS_COMMANDED = ("torso", "right_arm")
#: Outer cap (s of sim time) on the handover gap, whatever the controllers' jitter.
HANDOVER_BOUND = 0.25
#: Reachable targets (vertices of the paper's prism), each about 20 cm from where the hand is
#: when it is set: the start pose's hand is at about (-0.33, 0.10, 0.05).
FIRST_TARGET = [-0.40, 0.0, 0.20]
SECOND_TARGET = [-0.325, 0.10, 0.05]
#: The IK arm's move to the second target is slow, so that it is still on its way when the
#: active inference controller it hands over to has started (seconds of wall time).
SLOW_IK_MOVE_S = 30.0
#: Hand (ground truth) to target at the end: active inference corrects with vision; the IK
#: baseline is open loop (on this nominal robot it still lands within a few millimetres).
AI_REACHED, IK_REACHED = 0.010, 0.020

ARM_PARTS = ["torso", "right_arm"]


def arm(name: str, controller: str, kind: str, **fields: object) -> ComponentSpec:
    """The right arm under ``--controller controller``, a controller of ``kind`` for swaps."""
    args = ["--arm", "right", "--controller", controller, "--name", "{name}"]
    return ComponentSpec(name, "arm", args, controls=ARM_PARTS, controller=kind, **fields)


ARMS = [
    ComponentSpec("sim", "sim"),
    ComponentSpec("vision", "vision"),
    arm("arm_ai", "active-inference", "active-inference"),
    arm("arm_ik", "ik", "ik", autostart=False),
    arm(
        "arm_broken", "no-such-controller", "broken", autostart=False, settings={"restart": "never"}
    ),
]


@pytest.fixture
def arms(tmp_path):
    d = start_deployment(tmp_path, "swap", ARMS, defaults={"backoff_s": 0.2, "start_timeout_s": 90})
    try:
        d.wait_up(180)
        yield d
    finally:
        d.close()


class Truth:
    """The simulator's ground truth of the right hand (sim t, position), as it arrives."""

    def __init__(self, d: Deployed) -> None:
        self.lock = threading.Lock()
        self.samples: list[tuple[float, np.ndarray]] = []
        d.bus().subscribe(keys.world_truth("icubSim"), WorldTruth, self._on)

    def _on(self, _key: str, message: WorldTruth) -> None:
        with self.lock:
            self.samples.append((message.t, np.array(message.hand_right)))

    def latest(self) -> tuple[float, np.ndarray]:
        deadline = time.monotonic() + 30.0
        while not self.samples:
            assert time.monotonic() < deadline, "no world truth"
            time.sleep(0.05)
        with self.lock:
            return self.samples[-1]

    def at(self, t: float) -> np.ndarray:
        """The hand at sim time ``t`` (the last sample at or before it)."""
        with self.lock:
            before = [hand for ts, hand in self.samples if ts <= t]
        assert before, f"no ground truth before t = {t:.3f}"
        return before[-1]

    def wait_distance(
        self,
        what: str,
        point: list[float] | np.ndarray,
        above: float | None = None,
        below: float | None = None,
        timeout: float = 120.0,
    ) -> tuple[float, np.ndarray]:
        """Wait until the hand is farther than ``above`` or nearer than ``below`` (m) from
        ``point``; returns the sim time and the hand then."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            t, hand = self.latest()
            distance = np.linalg.norm(hand - point)
            if (above is not None and distance > above) or (below is not None and distance < below):
                return t, hand
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {what}: hand at {hand}")

    def wait_still(self, timeout: float = 120.0) -> tuple[float, np.ndarray]:
        """Wait until the hand has moved less than 1 mm in 0.5 s of sim time."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            t, hand = self.latest()
            if np.linalg.norm(hand - self.at(t - 0.5)) < 0.001:
                return t, hand
            time.sleep(0.1)
        raise AssertionError(f"the hand never came to rest: at {hand}")


class Aim:
    """Keeps publishing the current target to the controllers' target keys (a controller
    started later gets it too)."""

    def __init__(self, d: Deployed, controllers: tuple[str, ...]) -> None:
        self.bus = d.bus()
        self.controllers = controllers
        self.target: Target | None = None
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def set(self, position: list[float], duration: float | None = None) -> None:
        seq = self.target.seq + 1 if self.target else 1
        self.target = Target(t=0.0, seq=seq, space="3d", position=position, duration=duration)

    def _run(self) -> None:
        while not self.stop.wait(0.1):
            target = self.target
            for name in self.controllers if target else ():
                self.bus.publish(keys.target(name), target)

    def close(self) -> None:
        self.stop.set()
        self.thread.join()


def test_swap_mid_reach_both_ways_hands_over_without_two_writers(arms):
    d = arms
    for part in PARTS_COMMANDED:
        assert obeys(d, part, "arm_ai")["active_source"] == "arm_ai"  # claimed at start-up
    truth = Truth(d)
    aim = Aim(d, ("arm_ai", "arm_ik"))
    # Active inference reaches 20 cm in a few seconds: the IK standby is started first (and
    # the swap asked on the test's own session) so that the switch comes while the arm moves.
    # The second swap starts active inference itself, while the IK arm makes a slow move.
    started = d.cli("start", "arm_ik", timeout=180)
    assert started.returncode == 0, started.stderr + d.log()[-4000:]
    swaps = (
        ("arm_ai", "arm_ik", "ik", FIRST_TARGET, None, IK_REACHED),
        ("arm_ik", "arm_ai", "active-inference", SECOND_TARGET, SLOW_IK_MOVE_S, AI_REACHED),
    )
    try:
        for old, new, kind, target, duration, reached in swaps:
            _, start = truth.latest()
            before = {part: part_info(d, part) for part in PARTS_COMMANDED}
            aim.set(target, duration)
            truth.wait_distance(f"{old} to move the hand", start, above=0.01)
            if new == "arm_ik":
                answer = control.request(
                    d.bus(), "swap", "swap", 180.0, part="right_arm", controller=kind
                )[0]
                assert answer["ok"], answer.get("error", "") + d.log()[-4000:]
                assert (answer["from"], answer["to"]) == (old, new)
            else:
                swap = d.cli("swap", "right_arm", kind, timeout=180)
                assert swap.returncode == 0, swap.stderr + d.log()[-4000:]
                assert f"{old} → {new}" in swap.stdout
            states = d.states(d.status())
            assert states[new] == "running" and states[old] == "stopped"
            handovers = {}
            for part in PARTS_COMMANDED:
                after = obeys(d, part, new)
                assert after["active_source"] == new
                h = handovers[part] = handover(before[part], after, old, new)
                print(
                    f"{part} {old} → {new}: {1000 * h.gap:.0f} ms ({h.gap / PERIOD:.2f} periods) "
                    f"between obeyed commands; {old}'s own intervals before it: median "
                    f"{1000 * np.median(h.intervals):.0f} ms, max {1000 * max(h.intervals):.0f} ms"
                )
                assert h.late_old == 0, f"{part} obeyed {old} after {new}"
                # The robot obeys the old controller until the new one's first command: the
                # gap is within the old one's own command interval (its jitter under load).
                assert h.gap <= h.bound(PERIOD), f"{part}: {1000 * h.gap:.0f} ms without a command"
                assert h.gap < HANDOVER_BOUND, f"{part}: {1000 * h.gap:.0f} ms without a command"

            # Mid-reach: at the switch the hand was still far from the target, and moving.
            switch = handovers["right_arm"].switch
            at_switch = truth.at(switch)
            far = np.linalg.norm(at_switch - target)
            assert far > 0.02, f"{old} had already arrived"
            assert np.linalg.norm(at_switch - truth.at(switch - 1.0)) > 0.002, "not moving"
            # The new controller takes the hand the rest of the way.
            truth.wait_distance(f"{new} to reach {target}", target, below=reached)
            t, hand = truth.wait_still()
            off = np.linalg.norm(hand - target)
            print(
                f"{new} brought the hand to rest {1000 * off:.1f} mm from {target}, "
                f"{t - switch:.2f} s (sim) after the switch ({1000 * far:.0f} mm away then)"
            )
            assert off < reached, f"{new} left the hand {1000 * off:.1f} mm from the target"
    finally:
        aim.close()


def test_a_swap_to_a_controller_that_cannot_come_up_leaves_the_old_one_in_charge(arms):
    d = arms
    obeys(d, "right_arm", "arm_ai")
    swap = d.cli("swap", "right_arm", "broken", timeout=180)
    assert swap.returncode == 1
    assert "swap aborted, arm_ai stays in charge: arm_broken did not come up" in swap.stderr
    states = d.states(d.status())
    assert states["arm_ai"] == "running" and states["arm_broken"] == "failed"
    for part in ("torso", "right_arm"):
        info = obeys(d, part, "arm_ai")
        assert info["active_source"] == "arm_ai"
        assert "arm_broken" not in info["obeyed"]

    unknown = d.cli("swap", "right_arm", "telepathy")
    assert unknown.returncode == 1 and "no controller 'telepathy' for right_arm" in unknown.stderr
    same = d.cli("swap", "right_arm", "active-inference")
    assert same.returncode == 1 and "arm_ai is already in charge of right_arm" in same.stderr
