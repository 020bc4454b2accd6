"""Swapping the arm's controller at runtime, judged from the robot's side: the robot server's
log of which source it obeyed, at which sim time, on every part the controllers command."""

from __future__ import annotations

import pytest

from tests.deployed import Deployed, handover, obeys, part_info

pytestmark = pytest.mark.slow

PERIOD = 0.020  # s of sim time: the controllers' period T
PARTS_COMMANDED = ("torso", "right_arm")
#: Loose bound (s of sim time) on the handover gap that a loaded machine still meets.
HANDOVER_BOUND = 0.25

ARMS = """
name = "swap"
[defaults]
backoff_s = 0.2
start_timeout_s = 90
[[component]]
name = "sim"
command = "sim"
[[component]]
name = "vision"
command = "vision"
[[component]]
name = "arm_ai"
command = "arm"
args = ["--arm", "right", "--controller", "active-inference", "--name", "{name}"]
controls = ["torso", "right_arm"]
controller = "active-inference"
[[component]]
name = "arm_ik"
command = "arm"
args = ["--arm", "right", "--controller", "ik", "--name", "{name}"]
controls = ["torso", "right_arm"]
controller = "ik"
autostart = false
[[component]]
name = "arm_broken"
command = "arm"
args = ["--arm", "right", "--controller", "no-such-controller", "--name", "{name}"]
controls = ["torso", "right_arm"]
controller = "broken"
autostart = false
restart = "never"
"""


@pytest.fixture
def arms(tmp_path):
    d = Deployed(tmp_path, ARMS, "swap")
    try:
        d.wait_up(180)
        yield d
    finally:
        d.close()


def test_swap_both_ways_hands_over_without_two_writers(arms):
    d = arms
    for part in ("torso", "right_arm"):
        assert obeys(d, part, "arm_ai")["active_source"] == "arm_ai"  # claimed at start-up

    for old, new, kind in (("arm_ai", "arm_ik", "ik"), ("arm_ik", "arm_ai", "active-inference")):
        before = {part: part_info(d, part) for part in PARTS_COMMANDED}
        swap = d.cli("swap", "right_arm", kind, timeout=180)
        assert swap.returncode == 0, swap.stderr + d.log()[-4000:]
        assert f"{old} → {new}" in swap.stdout
        states = d.states(d.status())
        assert states[new] == "running" and states[old] == "stopped"
        for part in PARTS_COMMANDED:
            after = obeys(d, part, new)
            assert after["active_source"] == new
            gap, jitter, late_old = handover(before[part], after, old, new)
            print(
                f"{part} {old} → {new}: {1000 * gap:.0f} ms ({gap / PERIOD:.2f} periods) "
                f"between obeyed commands; before it, up to {1000 * jitter:.0f} ms"
            )
            assert late_old == 0, f"{part} obeyed {old} after {new}"
            # The robot kept being commanded through the handover. How close the gap is to one
            # period is a timing figure (benchmarks/supervisor_bench.py): on a loaded 2-core
            # machine even one controller's commands arrive up to several periods apart.
            assert gap < HANDOVER_BOUND, f"{part}: {1000 * gap:.0f} ms without a command"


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
