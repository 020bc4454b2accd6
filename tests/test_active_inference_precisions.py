"""Learned variances and fault flags: the extended free energy's gradients against central
differences, the learning and the flags against exact oracles on synthetic error sequences,
and both controllers on the numpy plant with a sensor they corrupt themselves."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from components.active_inference import params
from components.active_inference.free_energy import (
    Errors,
    Variances,
    errors,
    free_energy,
    free_energy_with_variances,
    variance_gradients,
)
from components.active_inference.params import ParamsError, model_joint_limits, retuned
from components.active_inference.precisions import (
    ChannelPrecisions,
    FaultRule,
    LearningRates,
    Presence,
)
from components.arm.controller import ActiveInferenceArm
from components.head.controller import ActiveInferenceHead
from kinematics import nominal_model
from protocols.messages import Belief, EyeDetection, Target
from robot_sim.poses import SEED_START_POSE_DEG, radians
from support.plant import KinematicPlant, run_closed_loop
from tests.test_active_inference_model import (
    ARM_JOINTS,
    SEED_POSE,
    assert_gradients_are_central_differences,
    numeric_gradient,
    random_arm_case,
    seed_mu,
)

NOMINAL = nominal_model()
START = radians(SEED_START_POSE_DEG)
TARGET = NOMINAL.marker_position("right", START) + np.array([-0.03, 0.03, -0.03])
DT = 0.02
RATES = LearningRates(rate=5.0, filter_s=DT)  # τ = dt: the filter passes each sample as is
RULE = FaultRule(ratio=10.0, hold=0.1, baseline_s=5.0)


def random_errors(rng: np.random.Generator, n: int = 4, visual: int = 3) -> Errors:
    return Errors(
        rng.normal(0, 0.1, n),
        rng.normal(0, 0.02, visual),
        rng.normal(0, 0.1, n),
        rng.normal(0, 0.1, n),
    )


def test_variance_gradients_are_central_differences_of_the_extended_free_energy():
    rng = np.random.default_rng(3)
    e = random_errors(rng)
    sigma_p = np.array([0.1, 0.5, 1.0, 2.0])
    sigma_v, sigma_mu, sigma_pd = 0.005, 0.1, 2.0
    grads = variance_gradients(e, Variances(sigma_p, sigma_v, sigma_mu, sigma_pd))

    def energy(sp=sigma_p, sv=sigma_v, smu=sigma_mu, spd=sigma_pd):
        return free_energy_with_variances(e, Variances(sp, sv, smu, spd))

    def scalar(fn, x):
        return float(numeric_gradient(lambda v: fn(v[0]), np.array([x]), h=1e-7 * x)[0])

    np.testing.assert_allclose(
        grads.proprio, numeric_gradient(lambda sp: energy(sp=sp), sigma_p, h=1e-7), rtol=1e-5
    )
    assert grads.visual == pytest.approx(scalar(lambda v: energy(sv=v), sigma_v), rel=1e-5)
    assert grads.dynamics == pytest.approx(scalar(lambda v: energy(smu=v), sigma_mu), rel=1e-5)
    assert grads.velocity == pytest.approx(scalar(lambda v: energy(spd=v), sigma_pd), rel=1e-5)
    # The optimum of each term: Σ = |e|²/n, where its gradient vanishes.
    at_optimum = Variances(e.proprio**2, float(e.visual @ e.visual) / 3, 0.1, 2.0)
    np.testing.assert_allclose(variance_gradients(e, at_optimum).proprio, 0.0, atol=1e-9)
    assert variance_gradients(e, at_optimum).visual == pytest.approx(0.0, abs=1e-6)
    absent = variance_gradients(dataclasses.replace(e, visual=None, proprio=None), at_optimum)
    assert absent.visual is None and absent.proprio is None


def test_per_joint_encoder_variances_keep_the_gradients_of_free_energy():
    """∂F/∂μ, ∂F/∂μ′, ∂F/∂a with one Σ_p per joint are central differences of F (and of F_Σ,
    whose log terms do not depend on them); a scalar Σ_p repeated per joint gives the same F."""
    rng = np.random.default_rng(11)
    arm = ActiveInferenceArm("arm", "right", params.load("arm"))
    sigma_p = np.array([0.3, 1.0, 2.0, 0.5])
    variances = Variances(sigma_p, 0.005, 0.1, 2.0)
    for _ in range(3):
        mu = seed_mu() + rng.uniform(-0.1, 0.1, 4)
        state, sensation, rho, jac = random_arm_case(rng, arm.model, mu, "3d")
        assert_gradients_are_central_differences(
            lambda m, exact, rho=rho: arm.model.predict(m, SEED_POSE, rho, exact),
            state,
            sensation,
            variances,
            jac,
        )
    e = errors(state, sensation, arm.model.predict(mu, SEED_POSE, rho, False))
    same = Variances(np.full(4, 0.7), 0.005, 0.1, 2.0)
    assert free_energy(e, same) == pytest.approx(free_energy(e, Variances(0.7, 0.005, 0.1, 2.0)))
    assert len(ARM_JOINTS) == 4


def channel(start=1.0, low=1.0, high=1000.0, floor=1e-4, components=1) -> ChannelPrecisions:
    return ChannelPrecisions(["c"], components, np.array([start]), low, high, floor)


def test_one_step_of_the_log_variance_descent_is_exact():
    c = channel(start=1.0, low=0.01, high=100.0, components=2)
    c.update(np.array([6.0]), [Presence.PRESENT], DT, RATES, RULE)  # mean square 3 per component
    assert c.log_variance[0] == pytest.approx(RATES.rate * DT * (3.0 / 1.0 - 1.0))
    # With a slower filter the mean square moves a fraction dt/τ towards the sample.
    slow = channel(start=1.0, low=0.01, high=100.0)
    slow.update(np.array([4.0]), [Presence.PRESENT], DT, LearningRates(5.0, 0.1), RULE)
    assert slow.mean_square[0] == pytest.approx(0.2 * 4.0)
    assert slow.log_variance[0] == pytest.approx(5.0 * DT * (0.8 - 1.0))


def test_the_variance_settles_at_the_mean_square_within_its_bounds():
    c = channel(start=1.0, low=1e-3, high=10.0, floor=0.01)  # 0.04: below 10 × the floor
    for _ in range(2000):
        c.update(np.array([0.04]), [Presence.PRESENT], DT, RATES, RULE)
    assert c.variance[0] == pytest.approx(0.04, rel=1e-6)
    floored = channel(start=1.0, low=0.5, high=10.0, floor=0.01)
    for _ in range(500):
        floored.update(np.array([0.04]), [Presence.PRESENT], DT, RATES, RULE)
    assert floored.variance[0] == pytest.approx(0.5)


def test_missing_keeps_the_variance_and_missing_while_expected_lowers_the_precision():
    held = channel()
    for _ in range(50):
        held.update(np.zeros(1), [Presence.MISSING], DT, RATES, RULE)
    assert held.variance[0] == 1.0 and held.flagged == []
    lost = channel()
    ticks = 0
    while lost.variance[0] < 10.0:
        lost.update(np.zeros(1), [Presence.EXPECTED], DT, RATES, RULE)
        ticks += 1
    # Σ grows as e^(κ t): tenfold after ln 10/κ = 0.46 s, i.e. 24 ticks of 20 ms.
    assert ticks == int(np.ceil(np.log(10.0) / (RATES.rate * DT) - 1e-9))
    assert lost.flagged == ["c"]
    for _ in range(2000):
        lost.update(np.zeros(1), [Presence.EXPECTED], DT, RATES, RULE)
    assert lost.variance[0] == pytest.approx(1000.0)


def test_a_residual_beyond_its_baseline_is_flagged_after_the_hold_and_cleared_as_long_after():
    c = channel(floor=1e-4)
    clean = 0.5 * 1e-4 * RULE.ratio  # half the bound: never evidence
    flags, variances = [], []
    for k in range(300):
        squared = clean if k < 100 or k >= 200 else 1.0
        c.update(np.array([squared]), [Presence.PRESENT], DT, RATES, RULE)
        flags.append(bool(c.flagged))
        variances.append(float(c.variance[0]))
    hold_ticks = round(RULE.hold / DT)
    assert not any(flags[:100])
    # Evidence from tick 100: the counter reaches the hold after 5 ticks (tick 104).
    assert flags.index(True) == 100 + hold_ticks - 1
    # Calm again from tick 200: the counter is back at 0 after as many ticks.
    assert flags[200 + hold_ticks - 2] and not flags[200 + hold_ticks - 1]
    # While flagged the precision fell (Σ rose) at the learning rate, no information; calm,
    # Σ descends on F back to its floor.
    rise = np.log(variances[150] / variances[149])
    assert rise == pytest.approx(RATES.rate * DT)
    assert variances[199] > 100.0 and variances[-1] == 1.0


def test_the_baseline_follows_a_sound_sensor_so_its_own_level_is_no_fault():
    c = channel(floor=1e-4)
    for _ in range(1500):  # 30 s at 5 × the floor (under the bound, 10 × the floor)
        c.update(np.array([5e-4]), [Presence.PRESENT], DT, RATES, RULE)
    assert c.baseline[0] == pytest.approx(5e-4 * (1 - np.exp(-30.0 / RULE.baseline_s)), rel=1e-3)
    for _ in range(500):  # then 40 × the floor: 8 × the baseline, still no evidence
        c.update(np.array([4e-3]), [Presence.PRESENT], DT, RATES, RULE)
    assert c.flagged == []


def test_bounds_that_do_not_hold_the_start_are_refused():
    with pytest.raises(ValueError, match="must be positive and hold the start"):
        channel(start=1.0, low=2.0)


# --- on the controllers -----------------------------------------------------------------------


def plant() -> KinematicPlant:
    return KinematicPlant(NOMINAL, dict(START), model_joint_limits(NOMINAL))


class Corrupted:
    """A controller whose inputs are corrupted from ``onset`` s of plant time on: the encoder
    of ``joint`` biased by ``bias`` rad, or the left eye (``eye_black``) or both eyes
    (``hidden``) not seeing the hand."""

    def __init__(self, inner, onset: float, joint=None, bias=0.0, eye_black=False, hidden=False):
        self.inner, self.onset = inner, onset
        self.joint, self.bias, self.eye_black, self.hidden = joint, bias, eye_black, hidden
        self.parts, self.period = inner.parts, inner.period

    def reset(self, t, encoders):
        self.inner.reset(t, encoders)

    def update(self, inputs):
        if inputs.t >= self.onset:
            encoders = dict(inputs.encoders)
            if self.joint is not None:
                encoders[self.joint] += self.bias
            hand = inputs.hand
            if hand is not None and (self.eye_black or self.hidden):
                right = EyeDetection(False) if self.hidden else hand.right
                hand = dataclasses.replace(hand, left=EyeDetection(False), right=right, xyz=None)
            inputs = dataclasses.replace(inputs, encoders=encoders, hand=hand)
        return self.inner.update(inputs)


def learning_arm() -> ActiveInferenceArm:
    return ActiveInferenceArm(
        "arm", "right", params.load("arm", overrides=["learn_precisions=true"])
    )


def reach(controller, duration=8.0):
    robot = plant()
    goal = Target(t=0.0, seq=1, space="3d", position=TARGET.tolist())
    trace = run_closed_loop(controller, robot, duration, target=goal, vision_delay=0.06)
    return robot, np.array(trace.t), [o.belief for o in trace.outputs]


def first_flag(times, beliefs, name) -> float | None:
    return next((t for t, b in zip(times, beliefs, strict=True) if name in b.faults), None)


def test_fixed_variances_publish_no_learned_fields_and_encode_as_before():
    _, _, beliefs = reach(ActiveInferenceArm("arm", "right", params.load("arm")), 1.0)
    assert all(b.sigma_proprio is None and b.faults is None for b in beliefs)
    assert {"sigma_proprio", "sigma_visual", "faults"}.isdisjoint(beliefs[-1].to_dict())


def test_a_clean_reach_with_learning_reaches_and_raises_no_flag():
    robot, _, beliefs = reach(learning_arm())
    assert np.linalg.norm(robot.hand("right") - TARGET) < 1e-3
    assert all(b.faults == [] for b in beliefs)
    # Clean: every variance stays at its floor, the configured one.
    np.testing.assert_allclose(beliefs[-1].sigma_proprio, 1.0)
    assert beliefs[-1].sigma_visual == pytest.approx([0.005])
    for b in beliefs[::50]:
        assert Belief.decode(b.encode()) == b


@pytest.mark.parametrize(
    ("corruption", "channel_name"),
    [
        ({"joint": "right_arm/elbow", "bias": np.radians(10.0)}, "encoder:right_arm/elbow"),
        ({"eye_black": True}, "eye:left"),
        ({"hidden": True}, "vision"),
    ],
)
def test_a_corrupted_channel_is_flagged_within_half_a_second_and_its_precision_falls(
    corruption, channel_name
):
    onset = 1.0
    robot, times, beliefs = reach(Corrupted(learning_arm(), onset, **corruption), 6.0)
    flagged = first_flag(times, beliefs, channel_name)
    assert flagged is not None and flagged - onset <= 0.5
    before = beliefs[int(np.searchsorted(times, onset)) - 1]
    after = beliefs[int(np.searchsorted(times, onset + 1.0))]
    if channel_name.startswith("encoder:"):
        k = before.joints.index("right_arm/elbow")
        assert after.sigma_proprio[k] >= 10.0 * before.sigma_proprio[k]
        # The arm goes on on vision: the true hand reaches all the same.
        assert np.linalg.norm(robot.hand("right") - TARGET) < 5e-3
    else:
        assert after.sigma_visual[0] >= 10.0 * before.sigma_visual[0]
    unrelated = {f for b in beliefs for f in b.faults} - {channel_name, "vision"}
    assert unrelated == set()


def test_the_head_learns_its_encoder_variances_and_still_centres_the_object():
    head = ActiveInferenceHead("head", params.load("head", overrides=["learn_precisions=true"]))
    robot = KinematicPlant(NOMINAL, dict(START), model_joint_limits(NOMINAL))
    point = (-0.35, 0.0, 0.15)
    trace = run_closed_loop(head, robot, 4.0, object_point=point, vision_delay=0.06)
    last = trace.outputs[-1].belief
    pixel = NOMINAL.pixel("left", head.model.camera, robot.q, point)
    assert np.linalg.norm(pixel - head.model.camera.centre) < 2.0
    assert len(last.sigma_proprio) == 3 and last.sigma_visual is None and last.faults == []


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("sigma_min_ratio=2", r"sigma_min_ratio: must be in \(0, 1\]"),
        ("sigma_min_ratio=0", r"sigma_min_ratio: must be in \(0, 1\]"),
        ("sigma_max_ratio=0.5", "sigma_max_ratio: must be ≥ 1"),
        ("sigma_max_ratio=inf", "sigma_max_ratio: not finite"),
        ("precision_rate=0", "precision_rate: must be positive"),
        ("fault_hold_s=-1", "fault_hold_s: must be positive"),
        ("learn_precisions=1", "learn_precisions"),
    ],
)
def test_precision_parameters_out_of_range_are_refused_at_start_up(override, message):
    with pytest.raises(ParamsError, match=message):
        params.load("arm", overrides=[override])


def test_precision_parameters_out_of_range_are_refused_at_runtime_and_a_change_applies():
    arm = learning_arm()
    declared = {p.name: p for p in arm.parameters()}
    assert declared["sigma_min_ratio"].maximum == 1.0 and declared["sigma_max_ratio"].minimum == 1
    with pytest.raises(ParamsError, match="sigma_min_ratio"):
        retuned(arm.params, "sigma_min_ratio", 3.0)
    arm.reset(0.0, START)
    arm.set_parameter("sigma_p", 0.2)
    np.testing.assert_allclose(arm.descent.learned.encoders.variance, 0.2)
    arm.set_parameter("precision_rate", 2.0)
    assert arm.descent.learned.params.precision_rate == 2.0
