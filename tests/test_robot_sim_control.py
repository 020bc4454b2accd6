"""Motor boards, the world and the stepped simulation, without the bus."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from kinematics import nominal_model
from protocols.codec import ProtocolError
from protocols.messages import JointCommand, JointState, Touch, WorldTruth
from robot_sim.joint_control import Boards, PartController, PartLimits
from robot_sim.simulation import SimConfig, Simulation
from robot_sim.world import ObjectPath, World

DT = 0.001
DEG = math.pi / 180.0


def board(**kw) -> PartController:
    limits = PartLimits(
        lower=np.array([-1.0, -0.5]),
        upper=np.array([1.0, 0.5]),
        velocity=10 * DEG,
        ref_speed=100 * DEG,
        default_ref_speed=10 * DEG,
    )
    return PartController("p", ["a", "b"], limits, np.zeros(2), **kw)


def cmd(mode="velocity", names=("a",), values=(0.1,), source="c", ref_speed=None):
    return JointCommand(
        t=0.0,
        seq=0,
        source=source,
        mode=mode,
        names=list(names),
        values=list(values),
        ref_speed=None if ref_speed is None else list(ref_speed),
    )


def run(b: PartController, t0: float, seconds: float, every: float | None = None, **kw) -> float:
    """Step ``b`` for ``seconds`` from ``t0``, re-sending a command every ``every`` s."""
    t = t0
    for k in range(round(seconds / DT)):
        if every is not None and k % round(every / DT) == 0:
            b.command(t, cmd(**kw))
        b.step(t, DT)
        t += DT
    return t


def two_parts() -> tuple[dict[str, PartController], Boards]:
    """Two parts of two joints each: their boards stepped alone, and the same in one Boards."""
    limits = board().limits
    together = Boards(
        {"p": (slice(0, 2), ["a", "b"]), "q": (slice(2, 4), ["a", "b"])},
        {"p": limits, "q": limits},
        np.zeros(4),
    )
    return {"p": board(), "q": board()}, together


def test_all_boards_in_one_step_equal_each_board_alone():
    """The motor-wide step gives, bit for bit, what stepping each part's board alone does (the
    moving ones only), watchdog stops included."""
    alone, together = two_parts()
    t = 0.0
    for k in range(3000):
        for boards in (alone, together.parts):
            if k % 20 == 0 and k < 600:  # p in velocity mode, then its watchdog stops it
                boards["p"].command(t, cmd(values=(7 * DEG,)))
            if k == 900:  # q to a position, p still at rest
                boards["q"].command(t, cmd("position", names=("b",), values=(0.3,)))
        for b in alone.values():
            b.step(t, DT)
        if together.active:
            together.step(t, DT)
        reference = np.concatenate([alone["p"].reference, alone["q"].reference])
        assert np.array_equal(together.joints.reference, reference)
        t += DT
    assert together.parts["q"].reference[1] == 0.3
    assert [b.watchdog_stops for b in together.parts.values()] == [1, 0]
    assert alone["p"].watchdog_stops == 1
    assert not together.active


def test_planned_steps_are_bit_for_bit_the_step_by_step_ones():
    """Boards take their steps from plans made ahead; a board stepped alone applies the
    rules one step at a time. Over random commands of both modes, speeds, limits hit,
    watchdog stops, landings, holds mid-plan and steps taken twice at one sim time,
    references and rates agree to the bit, and a plan lasts
    until the next command when nothing lands."""
    rng = np.random.default_rng(3)
    alone, together = two_parts()
    plans, last = 0, None
    t = 0.0
    for k in range(20000):
        if k % 37 == 0 and rng.random() < 0.8:
            part, names = str(rng.choice(["p", "q"])), rng.permutation(["a", "b"])[:2]
            if rng.random() < 0.5:
                command = cmd(values=rng.normal(0.0, 12 * DEG, 2), names=names)
            else:
                speed = None if rng.random() < 0.3 else list(rng.uniform(0.0, 200 * DEG, 2))
                command = cmd("position", names, rng.uniform(-1.2, 1.2, 2), ref_speed=speed)
            for boards in (alone, together.parts):
                boards[part].command(t, command)
        if k % 53 == 0 and rng.random() < 0.3:  # held where it is, mid-plan (a reset)
            part = str(rng.choice(["p", "q"]))
            held = rng.uniform(-1.0, 1.0, 2)
            for boards in (alone, together.parts):
                boards[part].hold(held)
        # Now and then a second step at the same sim time, as a reset's forced one is.
        for _ in range(2 if k % 101 == 0 else 1):
            for b in alone.values():
                b.step(t, DT)
            if together.active:
                plan, _ = together.step(t, DT)
                plans, last = plans + (plan is not last), plan
        for name in ("reference", "rate"):
            mine = np.concatenate([getattr(b, name) for b in alone.values()])
            assert np.array_equal(
                getattr(together.joints, name).view(np.int64), mine.view(np.int64)
            )
        t += DT
    assert [b.watchdog_stops for b in together.parts.values()] == [
        b.watchdog_stops for b in alone.values()
    ]
    assert plans < 20000 / 10  # not one per step: the plans are used


def test_velocity_mode_integrates_and_clamps_the_command():
    b = board()
    run(b, 0.0, 1.0, every=0.02, values=(5 * DEG,))
    assert b.reference[0] == pytest.approx(5 * DEG, rel=1e-9)
    b2 = board()
    run(b2, 0.0, 1.0, every=0.02, values=(-50 * DEG,))  # 5× the velocity limit
    assert b2.reference[0] == pytest.approx(-10 * DEG, rel=1e-9)
    assert b2.clamped > 0 and b.clamped == 0


def test_velocity_mode_stops_at_the_joint_limit():
    b = board()
    run(b, 0.0, 4.0, every=0.02, names=("b",), values=(10 * DEG,))
    assert b.reference[1] == pytest.approx(0.5)
    assert b.rate[1] == 0.0


def test_watchdog_stops_a_joint_100_ms_after_its_last_command():
    b = board()
    b.command(0.0, cmd(values=(10 * DEG,)))
    t = 0.0
    positions = []
    while t < 0.3:
        b.step(t, DT)
        positions.append((t, b.reference[0]))
        t += DT
    moving_until = max(tt for tt, r in positions if r < positions[-1][1])
    assert moving_until == pytest.approx(0.1, abs=2 * DT)
    assert positions[-1][1] == pytest.approx(10 * DEG * 0.1, abs=10 * DEG * 2 * DT)
    assert b.watchdog_stops == 1


def test_position_mode_moves_at_the_reference_speed_and_lands_on_the_target():
    b = board()
    b.command(0.0, cmd("position", values=(0.3,), ref_speed=(20 * DEG,)))
    t = run(b, 0.0, 0.5)
    assert b.reference[0] == pytest.approx(20 * DEG * 0.5)
    run(b, t, 1.0)
    assert b.reference[0] == 0.3  # exactly, and it holds there
    b.command(t, cmd("position", values=(7.0,), ref_speed=(500 * DEG,)))  # beyond limits
    run(b, t, 2.0)
    assert b.reference[0] == 1.0
    assert b.clamped == 1


def test_active_source_obeys_only_that_source_and_logs_whom_it_obeyed():
    b = board()
    assert b.command(0.0, cmd(source="ik"))  # no active source: anyone
    b.set_active_source("aic")
    assert not b.command(0.01, cmd(source="ik"))
    assert b.command(0.02, cmd(source="aic"))
    b.set_active_source("")
    assert b.command(0.03, cmd(source="ik"))
    info = b.info()
    assert info["obeyed"] == {"ik": 2, "aic": 1}
    assert info["ignored"] == {"ik": 1}
    assert info["obeyed_log"] == [[0.0, "ik"], [0.02, "aic"], [0.03, "ik"]]
    assert info["active_source"] is None
    assert b.info(log_entries=1)["obeyed_log"] == [[0.03, "ik"]]


def test_handover_keeps_the_old_source_until_the_new_one_commands():
    b = board()
    b.set_active_source("aic")
    b.set_active_source("ik", handover=True)
    assert b.info()["pending_source"] == "ik"
    assert b.command(0.00, cmd(source="aic"))  # still in charge: no gap
    assert b.command(0.01, cmd(source="ik"))  # the new one's first command switches
    assert not b.command(0.02, cmd(source="aic"))  # never both
    assert b.command(0.03, cmd(source="ik"))
    info = b.info()
    assert info["active_source"] == "ik" and info["pending_source"] is None
    assert info["obeyed_log"] == [[0.0, "aic"], [0.01, "ik"], [0.03, "ik"]]
    # with nobody in charge there is nothing to hand over: the source is set at once
    fresh = board()
    fresh.set_active_source("ik", handover=True)
    assert fresh.info()["active_source"] == "ik"
    assert not fresh.command(0.0, cmd(source="aic"))
    # a plain set clears a pending handover
    b.set_active_source("aic", handover=True)
    b.set_active_source("ik")
    assert b.info()["pending_source"] is None
    assert not b.command(0.04, cmd(source="aic"))


def test_object_path_interpolates_in_sim_time():
    path = ObjectPath.moving([[0, 0, 0], [1, 0, 0], [1, 2, 0]], [0.0, 1.0, 3.0], start=10.0)
    np.testing.assert_allclose(path.position(9.0), (0, 0, 0))
    np.testing.assert_allclose(path.position(10.25), (0.25, 0, 0))
    np.testing.assert_allclose(path.position(12.0), (1, 1, 0))
    np.testing.assert_allclose(path.position(99.0), (1, 2, 0))


@pytest.mark.parametrize(
    ("waypoints", "times", "message"),
    [
        ([[0, 0]], [0.0], "3-vectors"),
        ([[0, 0, 0], [1, 0, 0]], [0.0], "one per waypoint"),
        ([[0, 0, 0], [1, 0, 0]], [1.0, 1.0], "increasing"),
        ([[0, 0, 0]], [-1.0], "non-negative"),
        ([[0, 0, 300]], [0.0], "farther than"),
        ([[0, 0, float("nan")]], [0.0], "not finite"),
    ],
)
def test_object_path_rejects_bad_paths(waypoints, times, message):
    with pytest.raises(ProtocolError, match=message):
        ObjectPath.moving(waypoints, times, 0.0)


def test_world_resets_object_and_markers():
    world = World(np.array([0.0, 0.0, 0.1]), {"right": (0.0, 0.0, 0.01)})
    world.set_object([1.0, 1.0, 1.0])
    world.set_marker_offset("right", [0.0, 0.05, 0.0])
    with pytest.raises(ProtocolError, match="arm"):
        world.set_marker_offset("middle", [0.0, 0.0, 0.0])
    world.reset()
    np.testing.assert_allclose(world.path.position(5.0), (0.0, 0.0, 0.1))
    assert world.markers == {"right": (0.0, 0.0, 0.01)}


# --- the stepped simulation ------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim():
    s = Simulation(SimConfig())
    yield s
    s.close()


def elbow(sim: Simulation) -> float:
    return float(sim.joint_states(0)["right_arm"].position[3])


def test_the_servos_hold_the_start_pose(sim):
    sim.reset()
    start = sim.layout.positions(sim.data).copy()
    for _ in range(500):
        sim.step()
    assert np.abs(sim.layout.positions(sim.data) - start).max() < 1e-4


def test_gravity_is_compensated_on_every_body(sim):
    """With the servos switched off the robot neither falls nor drifts."""
    sim.reset()
    start = sim.layout.positions(sim.data).copy()
    flags = sim.model.opt.disableflags
    sim.model.opt.disableflags = flags | int(mujoco.mjtDisableBit.mjDSBL_ACTUATION)
    try:
        for _ in range(500):
            sim.step()
    finally:
        sim.model.opt.disableflags = flags
    assert np.abs(sim.layout.positions(sim.data) - start).max() < 1e-9
    sim.reset()


def test_the_joint_follows_a_velocity_command_at_the_commanded_speed(sim):
    sim.reset()
    for _ in range(200):  # let the start settle
        sim.step()
    command = cmd(names=("elbow",), values=(8 * DEG,))
    t0, e0 = sim.t, elbow(sim)
    for k in range(1000):
        if k % 20 == 0:
            sim.command("right_arm", command)
        sim.step()
    speed = (elbow(sim) - e0) / (sim.t - t0)
    assert speed == pytest.approx(8 * DEG, rel=0.01)


def test_world_truth_is_mujoco_and_matches_fk_at_zero_discrepancy(sim):
    sim.reset({"right_arm/elbow": 1.2, "torso/torso_yaw": 0.2})
    truth = WorldTruth.decode(sim.truth(0).encode())
    state = {p: JointState.decode(s.encode()) for p, s in sim.joint_states(0).items()}
    q = {f"{p}/{n}": x for p, s in state.items() for n, x in zip(s.names, s.position, strict=True)}
    model = nominal_model()
    np.testing.assert_allclose(truth.hand_right, model.marker_position("right", q), atol=1e-9)
    np.testing.assert_allclose(truth.hand_left, model.marker_position("left", q), atol=1e-9)
    sim.set_marker_offset("right", [0.0, 0.0, 0.05])
    moved = model.with_marker_offset("right", [0.0, 0.0, 0.05]).marker_position("right", q)
    np.testing.assert_allclose(sim.truth(0).hand_right, moved, atol=1e-9)
    sim.reset()
    assert sim.world.markers["right"] == model.marker_offset["right"]


def test_palm_touch_reports_the_object_pressing_the_hand(sim):
    sim.reset()
    sim.set_object([2.0, 0.0, 0.0])
    for _ in range(20):
        sim.step()
    assert not sim.touch("right", 0).contact
    sim.set_object(sim.truth(0).hand_right)  # the ball swallows the marker: pushes the hand
    for _ in range(20):
        sim.step()
    right, left = (Touch.decode(sim.touch(arm, 0).encode()) for arm in ("right", "left"))
    assert right.contact and right.force > 0.1
    assert not left.contact and left.force == 0.0
    sim.reset()


def test_the_object_follows_its_path_then_stays_at_its_end(sim):
    sim.reset()
    t0 = sim.t
    sim.set_object_path([[-0.3, 0.1, 0.1], [-0.3, 0.2, 0.1]], [0.0, 0.05])
    seen = []
    for _ in range(100):
        sim.step()
        seen.append((sim.t, sim.truth(0).object))
    for t, where in seen:  # the truth (MuJoCo's body) against the path's own formula
        y = 0.1 + 0.1 * min(max((t - t0) / 0.05, 0.0), 1.0)
        np.testing.assert_allclose(where, [-0.3, y, 0.1], atol=1e-9)
    sim.set_object([-0.3, 0.0, 0.2])  # a new static point, after a path that had settled
    sim.step()
    np.testing.assert_allclose(sim.truth(0).object, [-0.3, 0.0, 0.2], atol=1e-12)
    sim.reset()


def test_encoder_noise_goes_only_on_the_chosen_encoders():
    """Noise on one part and one joint of another: every other encoder reads the truth."""
    chosen = ("right_arm", "torso/torso_yaw")
    noisy = Simulation(SimConfig(encoder_noise=math.radians(5.0), encoder_noise_on=chosen))
    clean = Simulation(SimConfig())
    moved = {}
    for part, state in noisy.joint_states(0).items():
        truth = clean.joint_states(0)[part]
        for name, got, want in zip(state.names, state.position, truth.position, strict=True):
            moved[f"{part}/{name}"] = abs(got - want) > 1e-9
    expected = {j: j.startswith("right_arm/") or j == "torso/torso_yaw" for j in moved}
    assert moved == expected
    noisy.close()
    clean.close()


def test_encoder_noise_on_an_unknown_joint_is_refused_by_name():
    with pytest.raises(ValueError, match="'right_arm/knee': not a part"):
        Simulation(SimConfig(encoder_noise=0.1, encoder_noise_on=("right_arm/knee",)))
