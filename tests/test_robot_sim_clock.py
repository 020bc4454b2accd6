"""The robot's clock bookkeeping: the lockstep barrier, the command schedule, pause and step.

Pure: a fake wall clock, hand-made dones, exact oracles.
"""

from __future__ import annotations

from collections import deque

import pytest

from deploy.clock import format_status
from protocols.codec import ProtocolError
from protocols.lockstep import ClockError, Ledger, visible
from protocols.messages import ClockDone
from robot_sim.clock import Barrier, CommandSchedule, StepBudget


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def done(name: str, t: float, **counts: int) -> ClockDone:
    keys = sorted(counts)
    return ClockDone(t=t, seq=0, name=name, keys=keys, counts=[counts[k] for k in keys])


def barrier_with(*members: tuple[str, float], timeout: float = 2.0) -> tuple[Barrier, FakeClock]:
    clock = FakeClock()
    barrier = Barrier(timeout, clock)
    for name, lookahead in members:
        barrier.join(name, f"session-{name}", lookahead, 0.0)
    return barrier, clock


def test_a_member_without_lookahead_holds_physics_at_each_instant():
    barrier, _ = barrier_with(("driver", 0.0))
    assert barrier.blocking(0.001) == []  # nothing issued since it joined
    barrier.issued(0.010)
    assert barrier.blocking(0.011) == ["driver"]  # stepping past the instant is not
    barrier.done(done("driver", 0.010))
    assert barrier.blocking(0.011) == []


def test_lookahead_lets_physics_run_that_far_ahead():
    barrier, _ = barrier_with(("arm", 0.013))
    for t in (0.010, 0.020, 0.030):
        barrier.issued(t)
    # The command of tick 0.010 applies at 0.023: needed for the step that ends at 0.024.
    assert barrier.blocking(0.023) == []
    assert barrier.blocking(0.024) == ["arm"]
    barrier.done(done("arm", 0.010))
    assert barrier.blocking(0.033) == []
    assert barrier.blocking(0.034) == ["arm"]  # tick 0.020's command applies at 0.033
    assert barrier.horizon() == pytest.approx(0.033)


def test_instants_before_joining_are_not_a_members_to_finish():
    barrier, _ = barrier_with()
    barrier.issued(0.010)
    barrier.join("late", "s", 0.0, 0.010)
    assert barrier.blocking(0.011) == []
    barrier.issued(0.020)
    assert barrier.blocking(0.021) == ["late"]


def test_dones_report_the_watermark_per_member_and_key():
    barrier, _ = barrier_with(("arm", 0.0), ("vision", 0.0))
    barrier.issued(0.010)
    barrier.done(done("arm", 0.010, **{"icubSim/torso/command/arm": 3}))
    barrier.done(done("vision", 0.010, **{"vision/hand": 2, "vision/object": 2}))
    assert barrier.watermark == {
        ("arm", "icubSim/torso/command/arm"): 3,
        ("vision", "vision/hand"): 2,
        ("vision", "vision/object"): 2,
    }


@pytest.mark.parametrize(
    ("message", "problem"),
    [
        (done("stranger", 0.010), "not a member"),
        (done("arm", 0.0), "a time already past"),
        (done("arm", 0.020), "not issued yet"),
    ],
)
def test_bad_dones_are_refused_and_change_nothing(message, problem):
    barrier, _ = barrier_with(("arm", 0.0))
    barrier.issued(0.010)
    with pytest.raises(ProtocolError, match=problem):
        barrier.done(message)
    assert barrier.members["arm"].done_t == 0.0
    assert barrier.watermark == {}
    assert barrier.blocking(0.011) == ["arm"]


def test_a_done_for_an_instant_already_finished_is_refused():
    barrier, _ = barrier_with(("arm", 0.0))
    barrier.issued(0.010)
    barrier.done(done("arm", 0.010))
    with pytest.raises(ProtocolError, match="already past"):
        barrier.done(done("arm", 0.010))


@pytest.mark.parametrize(
    ("name", "session", "lookahead", "problem"),
    [
        ("arm", "session-arm", 0.0, "already joined"),
        ("arm", "another", 0.0, "taken by another session"),
        ("new", "s", -0.001, "lookahead"),
        ("new", "s", float("nan"), "lookahead"),
        ("a/b", "s", 0.0, "not a participant name"),
        ("", "s", 0.0, "not a participant name"),
    ],
)
def test_bad_joins_are_refused_and_change_nothing(name, session, lookahead, problem):
    barrier, _ = barrier_with(("arm", 0.0))
    with pytest.raises(ClockError, match=problem):
        barrier.join(name, session, lookahead, 0.5)
    assert list(barrier.members) == ["arm"]
    assert barrier.members["arm"].joined_t == 0.0


def test_a_member_that_holds_the_world_past_the_timeout_is_dropped_and_counted():
    barrier, clock = barrier_with(("hung", 0.0), ("ok", 0.0), timeout=2.0)
    barrier.issued(0.010)
    barrier.done(done("ok", 0.010))
    assert barrier.expire(0.011) == []  # starts the hung member's wait
    clock.now += 2.0
    assert barrier.expire(0.011) == []  # exactly the timeout: still waited for
    clock.now += 0.001
    assert barrier.expire(0.011) == ["hung"]
    assert barrier.timeouts == {"hung": 1}
    assert barrier.blocking(0.011) == []
    barrier.join("hung", "session-hung-2", 0.0, 0.010)  # back: it joins again
    assert "hung" in barrier.members


def test_a_done_restarts_the_timeout():
    barrier, clock = barrier_with(("slow", 0.0), timeout=2.0)
    barrier.issued(0.010)
    barrier.expire(0.011)
    clock.now += 1.5
    barrier.done(done("slow", 0.010))
    barrier.issued(0.020)
    barrier.expire(0.021)
    clock.now += 1.5
    assert barrier.expire(0.021) == []  # 1.5 s since it last finished an instant


def test_a_member_declares_how_long_it_may_hold_the_world_and_a_pause_does_not_count():
    barrier, clock = barrier_with(("vision", 0.0), timeout=2.0)
    # The experiment driver holds the world while it starts components: it declares 60 s.
    barrier.join("driver", "session-driver", 0.0, 0.0, hang_timeout=60.0)
    barrier.issued(0.010)
    barrier.done(done("vision", 0.010))
    barrier.expire(0.011)
    clock.now += 59.0
    assert barrier.expire(0.011) == []  # past the robot's 2 s, within its own 60 s
    # The clock paused for a minute: nobody was holding the world back meanwhile.
    barrier.hold_timers()
    clock.now += 60.0
    assert barrier.expire(0.011) == []  # the wait starts again from here
    clock.now += 60.001
    assert barrier.expire(0.011) == ["driver"]
    assert barrier.timeouts == {"driver": 1}


def test_a_lost_member_is_counted_and_leaving_twice_is_harmless():
    barrier, _ = barrier_with(("arm", 0.0))
    assert barrier.lose("arm")
    assert not barrier.lose("arm")
    assert barrier.lost == {"arm": 1}
    assert not barrier.leave("arm")


def test_leave_only_for_the_members_own_session():
    barrier, _ = barrier_with(("arm", 0.0))
    assert not barrier.leave("arm", "someone-else")
    assert barrier.leave("arm", "session-arm")


def test_command_schedule_runs_jobs_in_time_then_source_then_arrival_order():
    schedule = CommandSchedule()
    ran: list[str] = []
    schedule.add(0.033, lambda: ran.append("old 1"), source="arm_old")
    schedule.add(0.023, lambda: ran.append("first"), source="zz")
    schedule.add(0.033, lambda: ran.append("ik"), source="arm_ik")
    schedule.add(0.010 + 0.023, lambda: ran.append("old 2"), source="arm_old")  # 0.033 rounded
    assert schedule.run_due(0.022) == 0
    assert schedule.run_due(0.023) == 1
    assert schedule.run_due(0.040) == 3
    assert ran == ["first", "ik", "old 1", "old 2"]
    assert len(schedule) == 0
    schedule.add(0.053, lambda: ran.append("old"), source="arm_ai")
    schedule.add(0.053, lambda: ran.append("handing over"), source="arm_ik", first=True)
    schedule.run_due(0.053)
    assert ran[-2:] == ["handing over", "old"]


def test_step_budget_pauses_after_the_steps_asked():
    budget = StepBudget(paused=True)
    assert budget.paused and not budget.allows()
    budget.step(2)
    assert budget.allows()
    budget.took_step()
    budget.step(1)  # adds to what is left
    assert budget.steps_left == 2
    budget.took_step()
    budget.took_step()
    assert budget.paused
    budget.resume()
    budget.took_step()
    assert budget.allows() and budget.steps_left is None


def test_visibility_hides_the_current_instant_and_what_is_younger_than_its_latency():
    assert not visible(0.040, 0.040)  # published for the instant being handled
    assert visible(0.030, 0.040)
    assert not visible(0.034, 0.040, latency=0.010)
    assert not visible(0.030, 0.040, latency=0.010)  # exactly its latency old
    assert visible(0.030, 0.041, latency=0.010)


def test_ledger_waits_only_for_listened_keys_above_its_baseline():
    ledger = Ledger("arm")
    ledger.listen("vision/**")
    ledger.set_baseline({("vision", "vision/hand"): 4})
    watermark = {
        ("vision", "vision/hand"): 5,
        ("vision", "vision/object"): 1,
        ("sim", "icubSim/cam/left"): 9,  # not listened to
        ("arm", "vision/hand"): 7,  # its own
    }
    assert ledger.missing(watermark) == {
        ("vision", "vision/hand"): 5,
        ("vision", "vision/object"): 1,
    }
    ledger.received("vision/hand", b"\x92\xa6vision\x05")  # msgpack ["vision", 5]
    ledger.received("vision/object", None)  # from outside the clock: not counted
    assert ledger.missing(watermark) == {("vision", "vision/object"): 1}
    assert ledger.wait(watermark, timeout=0.01) == {("vision", "vision/object"): 1}


def test_ledger_numbers_messages_per_key():
    ledger = Ledger("vision")
    with ledger.send_lock:
        first = ledger.stamp("vision/hand")
        ledger.stamp("vision/hand")
        ledger.stamp("vision/object")
    assert first == b"\x92\xa6vision\x01"
    assert ledger.sent() == {"vision/hand": 2, "vision/object": 1}


STATES = ("icubSim/torso/state", "icubSim/right_arm/state")
IMAGES = ("icubSim/cam/left", "icubSim/cam/right")


def test_a_member_takes_part_only_in_the_instants_it_declared():
    barrier, _ = barrier_with()
    barrier.join("arm", "s1", 0.0, 0.0, period=0.02, keys=("icubSim/*/state",))
    barrier.join("vision", "s2", 0.0, 0.0, keys=("icubSim/cam/*",))
    barrier.join("recorder", "s3", 0.2, 0.0, period=0.1)
    assert barrier.issued(0.001, IMAGES) == ["vision"]
    barrier.done(done("vision", 0.001))
    assert barrier.issued(0.010, STATES) == []  # nobody's: physics goes on
    assert barrier.blocking(0.011) == []
    assert barrier.issued(0.020, STATES) == ["arm"]
    assert barrier.blocking(0.021) == ["arm"]
    with pytest.raises(ProtocolError, match="not an instant of vision's"):
        barrier.done(done("vision", 0.020))
    barrier.done(done("arm", 0.020))
    assert barrier.issued(0.034, IMAGES) == ["vision"]
    barrier.done(done("vision", 0.034))
    assert barrier.issued(0.100, STATES + IMAGES) == ["arm", "vision", "recorder"]


def test_a_done_until_a_horizon_lets_physics_run_there_without_ticking_the_member():
    barrier, _ = barrier_with(("driver", 0.0))
    barrier.issued(0.010, STATES)
    message = ClockDone(t=0.010, seq=0, name="driver", keys=[], counts=[], until=0.050)
    barrier.done(message)
    assert barrier.issued(0.020, STATES) == []
    assert barrier.issued(0.040, STATES) == []
    assert barrier.blocking(0.050) == []
    assert barrier.issued(0.050, STATES) == ["driver"]  # its horizon: held there
    assert barrier.blocking(0.051) == ["driver"]


def test_a_done_until_a_time_not_after_its_own_is_refused():
    with pytest.raises(ProtocolError, match=r"until: 0\.01 s is not after"):
        ClockDone.from_dict(
            {"t": 0.01, "seq": 0, "name": "d", "keys": [], "counts": [], "until": 0.01}
        )


def reading_barrier(timeout: float = 2.0) -> tuple[Barrier, FakeClock]:
    """Vision (its observations used 10 ms after their images, lagging up to 50 ms) and an
    arm controller that reads it (ticks every 20 ms, commands applied 13 ms later)."""
    barrier, clock = barrier_with(timeout=timeout)
    barrier.join("vision", "s1", 0.050, 0.0, keys=("icubSim/cam/*",), output_latency=0.010)
    barrier.join("arm", "s2", 0.013, 0.0, period=0.02, keys=("icubSim/*/state",), reads=("vision",))
    return barrier, clock


def test_a_tick_waits_until_the_members_it_reads_finished_what_it_may_use():
    barrier, _ = reading_barrier()
    barrier.issued(0.034, IMAGES)
    assert barrier.release() == [(0.034, ["vision"])]
    # The pair of 0.034 is used from the first tick after 0.044: not at 0.040.
    barrier.issued(0.040, STATES)
    assert barrier.release() == [(0.040, ["arm"])]
    barrier.done(done("arm", 0.040))
    barrier.issued(0.060, STATES)
    assert barrier.waits_for(0.060, [barrier.members["arm"]]) == ["vision"]
    assert barrier.release() == []  # held: vision has not finished 0.034
    barrier.issued(0.067, IMAGES)
    assert barrier.release() == []  # behind the held tick: ticks go out in order
    # Physics steps on meanwhile, up to where the arm's held tick needs its command
    # (0.060 + 13 ms); then the world waits for whom that tick waits for.
    assert barrier.blocking(0.073) == []
    assert barrier.blocking(0.074) == ["vision"]
    barrier.done(done("vision", 0.034, **{"vision/hand": 1}))
    assert barrier.release() == [(0.060, ["arm"]), (0.067, ["vision"])]
    assert barrier.blocking(0.074) == ["arm"]  # its tick is out: now it is the arm's turn
    assert barrier.held == deque()
    assert not barrier.finished()  # both ticks are out, neither is done
    barrier.done(done("arm", 0.060))
    barrier.done(done("vision", 0.067))
    assert barrier.finished()


def test_a_held_tick_goes_out_without_a_member_let_go_and_blames_the_one_it_waits_for():
    barrier, clock = reading_barrier(timeout=2.0)
    barrier.issued(0.034, IMAGES)
    barrier.release()
    barrier.issued(0.060, STATES)
    assert barrier.release() == []
    barrier.expire(0.074)
    clock.now += 2.001
    # The arm holds the world, but only because its tick waits for vision: vision is let go.
    assert barrier.expire(0.074) == ["vision"]
    assert barrier.timeouts == {"vision": 1}
    assert barrier.release() == [(0.060, ["arm"])]


def test_a_held_tick_lists_only_the_members_still_there():
    barrier, _ = reading_barrier()
    barrier.join("recorder", "s3", 0.2, 0.0, period=0.02)
    barrier.issued(0.034, IMAGES)
    barrier.release()
    assert barrier.issued(0.060, STATES) == ["arm", "recorder"]
    assert barrier.lose("arm")
    # Back under its name before the tick went out: the instant was not the new one's.
    barrier.join("arm", "s4", 0.013, 0.065, period=0.02, reads=("vision",))
    # The recorder reads nobody: nothing holds the tick once the arm is gone.
    assert barrier.release() == [(0.060, ["recorder"])]
    assert not barrier.finished()  # the recorder has not finished 0.060


@pytest.mark.parametrize(
    ("kwargs", "problem"),
    [
        ({"reads": ("new",)}, "cannot read its own outputs"),
        ({"output_latency": -0.01}, "output_latency"),
        ({"output_latency": float("inf")}, "output_latency"),
    ],
)
def test_bad_reads_and_output_latencies_are_refused(kwargs, problem):
    barrier, _ = barrier_with(("arm", 0.0))
    with pytest.raises(ClockError, match=problem):
        barrier.join("new", "s", 0.0, 0.0, **kwargs)
    assert list(barrier.members) == ["arm"]


def test_the_clock_status_shows_what_members_read_and_the_ticks_held():
    barrier, _ = reading_barrier()
    barrier.issued(0.034, IMAGES)
    barrier.release()
    barrier.issued(0.060, STATES)
    status = {
        "mode": "lockstep",
        "paused": False,
        "t": 0.074,
        "rtf": None,
        "rtf_achieved": 1.9,
        "command_latency": 0.013,
        "observation_latency": 0.010,
        **barrier.status(0.074),
    }
    assert status["unfinished"] == ["vision", "arm"]
    text = format_status(status)
    assert "vision           done 0.000 s, lookahead 50 ms  (waited on)" in text
    assert "arm              done 0.000 s, lookahead 13 ms, reads vision" in text
    assert "held:     1 ticks wait for what they read" in text


def test_a_members_answer_time_runs_from_its_tick_going_out_to_its_done():
    barrier, clock = reading_barrier()
    for k, wait in enumerate((0.004, 0.001, 0.010, 0.002, 0.003)):
        t = 0.020 * (k + 1)
        barrier.issued(t, STATES)
        assert barrier.release() == [(t, ["arm"])]
        clock.now += wait
        barrier.done(done("arm", t))
    # Median and 90th percentile by nearest rank of 1, 2, 3, 4 and 10 ms.
    answers = {m["name"]: m["answer_ms"] for m in barrier.status(0.2)["members"]}
    assert answers == {"vision": None, "arm": pytest.approx({"median": 3.0, "p90": 10.0})}
    # A tick held counts from when it went out, not from its instant's issue.
    barrier.issued(0.110, IMAGES)
    barrier.issued(0.120, STATES)  # the pair of 0.110 is used only after 0.120
    assert [t for t, _ in barrier.release()] == [0.110, 0.120]
    barrier.issued(0.140, STATES)
    assert barrier.release() == []  # the arm's tick of 0.140 waits for vision's 0.110
    clock.now += 0.050
    barrier.done(done("vision", 0.110))
    assert barrier.release() == [(0.140, ["arm"])]
    clock.now += 0.008
    # One done for a later instant finishes the earlier ones (0.120's), and only its own
    # tick is timed: to its arrival (2 ms before the robot handled it), 6 ms after the tick
    # went out, not 56 after its instant was issued.
    barrier.done(done("arm", 0.140), arrived=clock.now - 0.002)
    arm = barrier.members["arm"]
    assert list(arm.answers) == pytest.approx([0.004, 0.001, 0.010, 0.002, 0.003, 0.006])
    assert not arm.awaiting
    status = {
        "mode": "lockstep",
        "paused": False,
        "t": 0.15,
        "rtf": None,
        "rtf_achieved": 1.9,
        "command_latency": 0.013,
        "observation_latency": 0.010,
        **barrier.status(0.15),
    }
    # 1, 2, 3, 4, 6 and 10 ms: the median and p90 by nearest rank.
    assert "lookahead 13 ms, reads vision, answers in 3.0 ms (10.0 at p90)" in format_status(status)
