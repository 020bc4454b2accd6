"""Sensor faults on a real robot server in lockstep, with vision and the recorder: each kind
injected at a held instant while the elbow moves, checked from the MCAP record against the
simulator's own truth (its marker, its other joints, its other eye) and the fault's own
generator; the fault messages in the record at their steps; bad requests refused."""

from __future__ import annotations

import math
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from components.records.digest import channel_digests
from components.records.reader import Recording
from deploy.harness import RouterStack
from kinematics import nominal_model
from protocols import keys
from protocols.lockstep import Hold, Participant, clock_call
from protocols.messages import JointCommand
from protocols.rpc import RpcError, encode_request
from robot_sim.poses import SEED_START_POSE_DEG
from tests.test_lockstep_live import wait_members

pytestmark = pytest.mark.slow

ROBOT = keys.DEFAULT_ROBOT
SEED = 3
#: rad/s: the elbow's move by 40° from 0.3 s on, which keeps the scene changing to the end
ELBOW_SPEED = math.radians(10.0)
#: (request time, request, duration) of each fault, in sim s: the first five run one after
#: another, the hidden marker ends with the world's reset.
FAULTS = [
    (0.5, {"kind": "encoder_stuck", "joints": ["right_arm/elbow"]}, 0.3),
    (1.0, {"kind": "encoder_bias", "joints": ["right_arm/elbow"], "bias": 0.1}, 0.3),
    (1.5, {"kind": "encoder_noise", "joints": ["right_arm/wrist_yaw"], "sigma": 0.05}, 0.2),
    (2.0, {"kind": "eye_black", "eyes": ["left"]}, 0.2),
    (2.4, {"kind": "eye_frozen", "eyes": ["right"]}, 0.3),
    (2.9, {"kind": "marker_hidden"}, None),
]
RESET_AT = 3.3
CLI_AT = 3.35  # `aicub fault encoder_bias --joints elbow --bias-deg 2 --duration 0.1`
END_AT = 3.5


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[Path, dict]:
    """The run, recorded; returns the record and what the driver saw of the rpc."""
    tmp = tmp_path_factory.mktemp("faults")
    record = tmp / "record.mcap"
    stack = RouterStack(tmp)
    seen: dict = {"ids": {}, "refused": {}}
    try:
        stack.start(
            "sim", ["sim", "--clock", "lockstep", "--rtf", "max", "--paused", "--seed", str(SEED)]
        )
        stack.start("vision", ["vision", "--clock", "lockstep"])
        stack.start("recorder", ["record", "--clock", "lockstep", "-o", str(record)])
        bus = stack.bus()
        wait_members(stack, bus, {"vision", "recorder"})
        driver = Participant(bus, "driver", 0.0)
        driver.join()
        clock_call(bus, "resume")
        hold = Hold(driver, lambda: False)

        def world(op: str, **args) -> dict:
            return bus.call(keys.world_rpc(ROBOT), encode_request(op, **args), timeout=10.0)

        t = hold.advance_to(0.3)
        bus.publish(
            keys.command(ROBOT, "right_arm", "test"),
            JointCommand(
                t=t,
                seq=1,
                source="test",
                mode="position",
                names=["elbow"],
                values=[math.radians(SEED_START_POSE_DEG["right_arm/elbow"] + 40.0)],
                ref_speed=[ELBOW_SPEED],
            ),
        )
        for at, request, duration in FAULTS:
            t = hold.advance_to(at)
            extra = {} if duration is None else {"duration": duration}
            seen["ids"][request["kind"]] = (t, world("inject_fault", **request, **extra)["id"])
        seen["info"] = world("info")["faults"]
        for name, bad in {
            "joint": {"kind": "encoder_stuck", "joints": ["right_arm/knee"]},
            "eye": {"kind": "eye_black", "eyes": ["third"]},
            "kind": {"kind": "encoder_melted", "joints": ["right_arm/elbow"]},
            "duration": {"kind": "eye_black", "eyes": ["left"], "duration": -1.0},
            "clear": None,
        }.items():
            try:
                if bad is None:
                    world("clear_fault", id=99)
                else:
                    world("inject_fault", **bad)
            except RpcError as exc:
                seen["refused"][name] = str(exc)
        seen["info_after_refusals"] = world("info")["faults"]
        seen["reset_at"] = hold.advance_to(RESET_AT)
        world("reset")
        seen["cli_at"] = hold.advance_to(CLI_AT)
        seen["cli"] = subprocess.run(
            [
                sys.executable,
                "-m",
                "deploy.cli",
                "fault",
                "encoder_bias",
                "--joints",
                "elbow",
                "--bias-deg",
                "2",
                "--duration",
                "0.1",
                "--connect",
                stack.endpoint,
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        hold.advance_to(END_AT)
        clock_call(bus, "pause")
        hold.release()
    finally:
        stack.close()
    return record, seen


def by_key(record: Path, *wanted: str) -> dict[str, list]:
    out: dict[str, list] = defaultdict(list)
    for m in Recording(record).messages(list(wanted)):
        out[m.key].append(m.message)
    return out


def within(messages: list, start: float, end: float) -> list:
    return [m for m in messages if start - 1e-9 <= m.t < end - 1e-9]


def onsets_and_ends(record: Path) -> dict[str, dict[str, object]]:
    """kind → phase → the first SensorFault of that kind and phase in the record."""
    faults = by_key(record, keys.world_faults(ROBOT))[keys.world_faults(ROBOT)]
    out: dict[str, dict[str, object]] = defaultdict(dict)
    for f in faults:
        out[f.kind].setdefault(f.phase, f)
    return out


def test_every_fault_is_in_the_record_at_the_step_after_its_request(run):
    record, seen = run
    events = onsets_and_ends(record)
    assert set(events) == {request["kind"] for _, request, _ in FAULTS}
    for at, request, duration in FAULTS:
        kind = request["kind"]
        requested_t, fid = seen["ids"][kind]
        assert requested_t == pytest.approx(at, abs=1e-9)
        onset, end = events[kind]["onset"], events[kind]["end"]
        assert onset.id == end.id == fid
        assert onset.t == pytest.approx(requested_t + 0.001, abs=1e-9)  # the next 1 ms step
        if duration is None:
            assert end.cause == "reset" and end.t == pytest.approx(seen["reset_at"] + 0.001)
        else:
            assert end.cause == "expired"
            assert end.t == pytest.approx(onset.t + duration, abs=1e-9)
    digests = {c.key: c for c in channel_digests(Recording(record))}
    faults = digests[keys.world_faults(ROBOT)]
    assert faults.count == 2 * (len(FAULTS) + 1) and faults.deterministic  # and the CLI's


def test_the_cli_injects_a_fault_in_degrees_on_a_joint_of_the_right_arm(run):
    record, seen = run
    assert seen["cli"].returncode == 0, seen["cli"].stderr
    assert seen["cli"].stdout.startswith(f"fault {len(FAULTS) + 1} (encoder_bias) from the step")
    faults = by_key(record, keys.world_faults(ROBOT))[keys.world_faults(ROBOT)]
    onset, end = [f for f in faults if f.id == len(FAULTS) + 1]
    assert onset.joints == ["right_arm/elbow"] and onset.bias == pytest.approx(math.radians(2))
    assert onset.t == pytest.approx(seen["cli_at"] + 0.001, abs=1e-9)
    assert end.t == pytest.approx(onset.t + 0.1, abs=1e-9)


def test_bad_requests_are_refused_by_name_and_inject_nothing(run):
    _, seen = run
    refused = seen["refused"]
    assert "unknown joint 'right_arm/knee'" in refused["joint"]
    assert "unknown eye 'third'" in refused["eye"]
    assert "'encoder_melted' is not one of" in refused["kind"]
    assert "duration: -1.0 must be > 0" in refused["duration"]
    assert "no fault 99 is active" in refused["clear"]
    assert seen["info_after_refusals"] == seen["info"]
    assert [f["kind"] for f in seen["info"]] == ["marker_hidden"]


def arm_states(record: Path):
    """(t, right-arm JointStates, torso JointStates by t, truths by t) of the record."""
    got = by_key(
        record, keys.state(ROBOT, "right_arm"), keys.state(ROBOT, "torso"), keys.world_truth(ROBOT)
    )
    torso = {s.t: s for s in got[keys.state(ROBOT, "torso")]}
    truth = {m.t: m for m in got[keys.world_truth(ROBOT)]}
    return got[keys.state(ROBOT, "right_arm")], torso, truth


def marker_error(arm, torso, truth, elbow_correction: float = 0.0) -> float:
    """|FK(readings) − the simulator's marker| (m), the elbow reading corrected first."""
    q = {f"right_arm/{n}": x for n, x in zip(arm.names, arm.position, strict=True)}
    q |= {f"torso/{n}": x for n, x in zip(torso.names, torso.position, strict=True)}
    q["right_arm/elbow"] += elbow_correction
    return float(np.linalg.norm(nominal_model().marker_position("right", q) - truth.hand_right))


def test_encoders_stuck_biased_and_noisy_against_the_truth(run):
    record, _ = run
    events = onsets_and_ends(record)
    arm, torso, truth = arm_states(record)
    elbow = arm[0].names.index("elbow")
    wrist = arm[0].names.index("wrist_yaw")

    stuck = events["encoder_stuck"]
    during = within(arm, stuck["onset"].t, stuck["end"].t)
    assert len(during) == 30
    held = {s.position[elbow] for s in during}
    assert len(held) == 1 and {s.velocity[elbow] for s in during} == {0.0}
    before = [s for s in arm if s.t < stuck["onset"].t][-1]
    # Held at the position 1 ms after the last reading, the elbow moving at 10°/s.
    assert held.pop() - before.position[elbow] == pytest.approx(0.001 * ELBOW_SPEED, abs=2e-5)
    moved = marker_error(during[-1], torso[during[-1].t], truth[during[-1].t])
    assert moved > 0.005  # the hand went on moving: the stuck reading is 3° behind it

    bias = events["encoder_bias"]
    during = within(arm, bias["onset"].t, bias["end"].t)
    assert len(during) == 30
    for s in during:
        assert (
            marker_error(s, torso[s.t], truth[s.t], -0.1)
            < 1e-3
            < 1e-2
            < marker_error(s, torso[s.t], truth[s.t])
        )
    after = [s for s in arm if s.t >= bias["end"].t][:5]
    assert all(marker_error(s, torso[s.t], truth[s.t]) < 1e-3 for s in after)

    noise = events["encoder_noise"]
    during = within(arm, noise["onset"].t, noise["end"].t)
    still = [s for s in arm if s.t < noise["onset"].t][-1].position[wrist]
    draws = np.random.default_rng([SEED, noise["onset"].id]).normal(0.0, 0.05, len(during))
    readings = np.array([s.position[wrist] for s in during])
    np.testing.assert_allclose(readings - still, draws, atol=1e-4)


def test_eyes_black_and_frozen_and_the_marker_hidden_from_vision(run):
    record, _ = run
    events = onsets_and_ends(record)
    left, right, hand = keys.camera(ROBOT, "left"), keys.camera(ROBOT, "right"), keys.VISION_HAND
    got = by_key(record, left, right, hand)

    black = events["eye_black"]
    dark = within(got[left], black["onset"].t, black["end"].t)
    assert len(dark) >= 5 and all(not any(image.data) for image in dark)
    lit = within(got[right], black["onset"].t, black["end"].t)
    assert all(any(image.data) for image in lit)
    unseen = within(got[hand], black["onset"].t, black["end"].t)
    assert unseen and all(not o.left.visible and o.right.visible for o in unseen)

    frozen = events["eye_frozen"]
    onset_frame = [i for i in got[right] if i.t < frozen["onset"].t][-1]
    held = within(got[right], frozen["onset"].t, frozen["end"].t)
    assert len(held) >= 8 and all(image.data == onset_frame.data for image in held)
    assert len({i.seq for i in held}) == len(held)  # new frames, with the old picture
    moving = within(got[left], frozen["onset"].t, frozen["end"].t)
    assert len({image.data for image in moving}) > 1  # the scene changes meanwhile
    after = next(i for i in got[right] if i.t >= frozen["end"].t)
    assert after.data != onset_frame.data

    hidden = events["marker_hidden"]
    gone = within(got[hand], hidden["onset"].t, hidden["end"].t)
    assert gone and all(not o.left.visible and not o.right.visible and o.xyz is None for o in gone)
    back = [o for o in got[hand] if o.t >= hidden["end"].t]
    assert back and all(o.left.visible and o.right.visible for o in back)
