"""The fault schedule without a bus: onsets, ends and what each kind does to a reading, with
exact oracles (the readings fed in, the generator's own draws, the frames fed in)."""

from __future__ import annotations

import math
from typing import get_args

import numpy as np
import pytest

from deploy.shell import main_fault
from protocols.codec import ProtocolError
from protocols.messages import FAULT_KINDS, FaultKind
from protocols.rpc import Request
from protocols.services import WORLD_RPC, InjectFault
from robot_sim.faults import FaultSchedule

MOTORS = ("right_arm/shoulder_pitch", "right_arm/elbow", "torso/torso_yaw")
DT = 0.001


def fault(**fields) -> InjectFault:
    return InjectFault.from_dict(fields)


def steps(schedule: FaultSchedule, t0: float, n: int, positions=None):
    """``n`` advances of 1 ms of accumulated float time from ``t0``: (t, events) each."""
    out, t = [], t0
    for _ in range(n):
        t += DT
        out.append((t, schedule.advance(t, positions or (lambda: np.zeros(len(MOTORS))))))
    return out


def test_nothing_requested_is_idle_and_changes_nothing():
    schedule = FaultSchedule(MOTORS)
    position, velocity = np.array([0.1, 0.2, 0.3]), np.array([1.0, 2.0, 3.0])
    assert not schedule.due(0.001) and schedule.advance(0.001, lambda: position) == []
    assert schedule.encoders(position, velocity) == (position, velocity)
    frame = b"\x01" * 12
    assert schedule.image("left", frame) is frame
    assert schedule.hidden_arms == frozenset()


def test_a_stuck_encoder_holds_its_position_at_onset_from_the_next_step():
    schedule = FaultSchedule(MOTORS)
    fid = schedule.inject(fault(kind="encoder_stuck", joints=["right_arm/elbow"]))
    now = np.array([0.1, 0.2, 0.3])
    # Requested, not yet in effect: the readings are the simulator's until the next step.
    assert schedule.encoders(now, np.ones(3))[0] is now
    (event,) = schedule.advance(0.011, lambda: np.array([0.1, 0.25, 0.3]))
    assert (event.t, event.id, event.kind, event.phase) == (0.011, fid, "encoder_stuck", "onset")
    assert event.joints == ["right_arm/elbow"]
    later, speed = np.array([0.5, 0.9, -0.2]), np.array([1.0, 2.0, 3.0])
    position, velocity = schedule.encoders(later, speed)
    assert position.tolist() == [0.5, 0.25, -0.2]
    assert velocity.tolist() == [1.0, 0.0, 3.0]
    assert later.tolist() == [0.5, 0.9, -0.2]  # the caller's arrays are left as they were


def test_a_bias_is_added_exactly_and_a_duration_ends_it_at_its_step():
    schedule = FaultSchedule(MOTORS)
    bias = math.radians(5.0)
    fid = schedule.inject(
        fault(kind="encoder_bias", joints=["torso/torso_yaw"], bias=bias, duration=0.005)
    )
    timeline = steps(schedule, 1.0, 8)
    onset_t = timeline[0][0]
    assert [e.phase for e in timeline[0][1]] == ["onset"]
    ended = [(t, e) for t, es in timeline for e in es if e.phase == "end"]
    ((end_t, end),) = ended
    assert end.id == fid and end.cause == "expired" and end.duration == 0.005
    assert end_t == timeline[5][0]  # 5 steps of 1 ms after the onset, not 4 nor 6
    assert end_t - onset_t == pytest.approx(0.005, abs=1e-9)
    assert schedule.encoders(np.zeros(3), np.zeros(3))[0].tolist() == [0.0, 0.0, 0.0]
    schedule2 = FaultSchedule(MOTORS)
    schedule2.inject(fault(kind="encoder_bias", joints=["torso/torso_yaw"], bias=bias))
    steps(schedule2, 0.0, 1)
    position = schedule2.encoders(np.array([0.1, 0.2, 0.3]), np.zeros(3))[0]
    assert position.tolist() == [0.1, 0.2, 0.3 + bias]


def test_a_noise_burst_draws_from_its_own_seeded_generator():
    def readings(seed: int) -> list[list[float]]:
        schedule = FaultSchedule(MOTORS, seed=seed)
        schedule.inject(fault(kind="encoder_bias", joints=["torso/torso_yaw"], bias=0.0))
        fid = schedule.inject(
            fault(
                kind="encoder_noise",
                joints=["right_arm/shoulder_pitch", "right_arm/elbow"],
                sigma=0.2,
            )
        )
        assert fid == 2
        steps(schedule, 0.0, 1)
        return [schedule.encoders(np.zeros(3), np.zeros(3))[0].tolist() for _ in range(3)]

    oracle = np.random.default_rng([7, 2])
    expected = [[*oracle.normal(0.0, 0.2, 2), 0.0] for _ in range(3)]
    assert readings(7) == expected
    assert readings(7) == readings(7) != readings(8)


def test_clear_ends_one_fault_or_all_at_the_next_step_and_an_unknown_id_changes_nothing():
    schedule = FaultSchedule(MOTORS)
    a = schedule.inject(fault(kind="encoder_stuck", joints=["right_arm/elbow"]))
    b = schedule.inject(fault(kind="eye_black", eyes=["left"]))
    steps(schedule, 0.0, 1)
    with pytest.raises(ProtocolError, match=r"id: no fault 9 is active \(active: 1, 2\)"):
        schedule.clear(9)
    assert [f["id"] for f in schedule.describe()] == [a, b]
    assert schedule.clear(b) == [b]
    assert [f["id"] for f in schedule.describe()] == [a, b]  # still on until the next step
    ((_, events),) = steps(schedule, 0.001, 1)
    assert [(e.id, e.phase, e.cause) for e in events] == [(b, "end", "cleared")]
    assert schedule.clear() == [a]
    ((_, events),) = steps(schedule, 0.002, 1)
    assert [(e.id, e.cause) for e in events] == [(a, "cleared")]
    assert not schedule.due(1e9) and schedule.describe() == []


def test_a_fault_cleared_before_its_onset_starts_and_ends_at_the_same_step():
    schedule = FaultSchedule(MOTORS)
    fid = schedule.inject(fault(kind="marker_hidden"))
    schedule.clear(cause="reset")
    ((_, events),) = steps(schedule, 0.0, 1)
    assert [(e.id, e.phase, e.cause) for e in events] == [(fid, "onset", ""), (fid, "end", "reset")]


def test_eyes_black_and_frozen_and_the_newest_fault_decides():
    schedule = FaultSchedule(MOTORS)
    before = {eye: bytes([i + 1]) * 6 for i, eye in enumerate(("left", "right"))}
    for eye, frame in before.items():
        schedule.image(eye, frame)
    frozen = schedule.inject(fault(kind="eye_frozen", eyes=["left", "right"]))
    steps(schedule, 0.0, 1)
    new = b"\x09" * 6
    assert schedule.image("left", new) is before["left"]
    assert schedule.image("right", new) is before["right"]
    black = schedule.inject(fault(kind="eye_black", eyes=["right"]))
    steps(schedule, 0.001, 1)
    assert schedule.image("right", new) == bytes(6)
    assert schedule.image("left", new) is before["left"]
    schedule.clear(frozen)
    schedule.clear(black)
    steps(schedule, 0.002, 1)
    assert schedule.image("left", new) is new and schedule.image("right", new) is new


def test_a_frozen_eye_without_an_earlier_frame_holds_its_first_one():
    schedule = FaultSchedule(MOTORS)
    schedule.inject(fault(kind="eye_frozen", eyes=["left"]))
    steps(schedule, 0.0, 1)
    first = b"\x05" * 6
    assert schedule.image("left", first) is first
    assert schedule.image("left", b"\x06" * 6) is first


def test_marker_hidden_names_the_right_arm_unless_told():
    schedule = FaultSchedule(MOTORS)
    schedule.inject(fault(kind="marker_hidden"))
    schedule.inject(fault(kind="marker_hidden", arms=["left"], duration=0.001))
    steps(schedule, 0.0, 1)
    assert schedule.hidden_arms == {"right", "left"}
    steps(schedule, 0.001, 1)
    assert schedule.hidden_arms == {"right"}


@pytest.mark.parametrize(
    ("request_fields", "message"),
    [
        (
            {"kind": "encoder_melted", "joints": ["right_arm/elbow"]},
            "kind: 'encoder_melted' is not one of 'encoder_stuck'",
        ),
        ({"kind": "encoder_stuck", "joints": ["right_arm/knee"]}, "unknown joint 'right_arm/knee'"),
        ({"kind": "encoder_stuck", "joints": []}, "joints: empty"),
        ({"kind": "encoder_stuck"}, "joints: missing"),
        ({"kind": "eye_black", "eyes": ["middle"]}, "unknown eye 'middle'"),
        ({"kind": "eye_black", "eyes": ["left", "left"]}, "named twice"),
        ({"kind": "marker_hidden", "arms": ["tail"]}, "unknown arm 'tail'"),
        ({"kind": "eye_black", "eyes": ["left"], "duration": -1.0}, "duration: -1.0 must be > 0"),
        ({"kind": "eye_black", "eyes": ["left"], "duration": math.inf}, "not finite"),
        (
            {"kind": "encoder_bias", "joints": ["right_arm/elbow"], "bias": math.nan},
            "bias: not finite",
        ),
        ({"kind": "encoder_bias", "joints": ["right_arm/elbow"]}, "bias: missing"),
        (
            {"kind": "encoder_noise", "joints": ["right_arm/elbow"], "sigma": 0.0},
            "sigma: 0.0 must be > 0",
        ),
        (
            {"kind": "encoder_stuck", "joints": ["right_arm/elbow"], "bias": 0.1},
            "bias: encoder_stuck takes no bias",
        ),
        ({"kind": "eye_frozen", "joints": ["right_arm/elbow"]}, "joints: eye_frozen takes no"),
    ],
)
def test_bad_requests_are_refused_naming_what_was_wrong(request_fields, message):
    with pytest.raises(ProtocolError, match=message) as refused:
        WORLD_RPC.parse(Request("inject_fault", request_fields))
    assert str(refused.value).startswith("inject_fault")


def test_the_wire_names_every_kind_once():
    assert get_args(FaultKind) == FAULT_KINDS


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["encoder_stuck", "--joints", "knee"], "unknown joint 'right_arm/knee'"),
        (
            ["encoder_bias", "--joints", "elbow", "--bias-deg", "nan"],
            "--bias-deg nan: not a finite",
        ),
        (["eye_black", "--eyes", "left", "--duration", "-2"], "duration: -2.0 must be > 0"),
        (["encoder_noise", "--joints", "elbow"], "sigma: missing"),
    ],
)
def test_the_cli_refuses_bad_faults_before_it_connects(argv, message, capsys):
    assert main_fault([*argv, "--connect", "tcp/127.0.0.1:1"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("aicub fault: ") and message in err and err.count("\n") == 1
