"""Crashes and hangs during a reach: every process of the deployment killed (SIGKILL) or hung
(SIGSTOP) in turn, once each, on one running deployment (start-up costs ~10 s, so the faults
share it, in this order; the supervisor's death ends it). The episodes and what they check
are in :mod:`support.campaign`; ``benchmarks/faults_bench.py`` repeats them for the figures."""

from __future__ import annotations

import signal

import pytest

from support import campaign
from support.campaign import Outcome, Reach

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def reach(tmp_path_factory):
    r = Reach(tmp_path_factory.mktemp("faults"))
    try:
        yield r
    finally:
        r.close()


def judged(outcome: Outcome) -> None:
    figures = ", ".join(f"{k} {v:.3g}" for k, v in outcome.figures.items())
    print(f"\n{outcome.fault}: recovered in {outcome.recovery_s or float('nan'):.2f} s; {figures}")
    assert outcome.ok, outcome.problems


def test_a_killed_arm_controller_stops_the_arm_by_watchdog_and_is_restarted(reach):
    judged(campaign.kill_controller_episode(reach, "arm_ai", signal.SIGKILL))


def test_a_killed_head_controller_stops_the_head_by_watchdog_and_is_restarted(reach):
    judged(campaign.kill_controller_episode(reach, "head", signal.SIGKILL))


def test_a_killed_vision_is_restarted_and_the_arm_goes_on(reach):
    judged(campaign.kill_vision_episode(reach))


def test_a_killed_robot_server_is_restarted_and_the_controllers_resynchronise(reach):
    judged(campaign.kill_robot_episode(reach, signal.SIGKILL))


def test_a_killed_recorder_loses_under_a_second_and_its_file_is_kept(reach):
    judged(campaign.kill_recorder_episode(reach))


def test_a_killed_router_is_restarted_everything_reconnects_and_the_loop_went_on(reach):
    judged(campaign.kill_router_episode(reach))


def test_a_hung_arm_controller_is_not_obeyed_and_is_replaced_after_its_lease(reach):
    judged(campaign.kill_controller_episode(reach, "arm_ai", signal.SIGSTOP))


def test_a_hung_robot_server_is_replaced_after_its_lease(reach):
    judged(campaign.kill_robot_episode(reach, signal.SIGSTOP))


def test_a_killed_supervisor_leaves_no_process_and_a_readable_record(reach):
    judged(campaign.kill_supervisor_episode(reach))


def test_a_killed_router_of_routed_links_is_restarted_and_the_watchdog_stopped_the_arm(
    tmp_path_factory,
):
    """Routed (as with [security]), every message crossed the router: its death cut the
    commands off the robot until it was back. (Last: the deployment above has ended.)"""
    routed = Reach(tmp_path_factory.mktemp("routed"), links="routed")
    try:
        judged(campaign.kill_router_episode(routed))
    finally:
        routed.close()
