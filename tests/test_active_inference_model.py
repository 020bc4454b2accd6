"""The free energy, its gradients and the arm/head generative models (pure numpy, no bus)."""

from __future__ import annotations

import numpy as np
import pytest

from components.active_inference import params
from components.active_inference.arm_model import ArmModel
from components.active_inference.free_energy import (
    Prediction,
    Sensation,
    State,
    Variances,
    errors,
    free_energy,
    gradients,
)
from components.active_inference.head_model import HeadModel
from components.active_inference.numerics import (
    pseudo_inverse,
    pseudo_inverse_times,
    resolved_pull,
    scale_to_limit,
)
from components.arm.controller import ActiveInferenceArm
from kinematics import nominal_model
from kinematics.camera import ICUB_SIM_CAMERA

D = np.radians
ARM_JOINTS = (
    "torso/torso_yaw",
    "right_arm/shoulder_roll",
    "right_arm/shoulder_yaw",
    "right_arm/elbow",
)
HEAD_JOINTS = ("head/neck_pitch", "head/neck_yaw", "head/eyes_tilt")
#: The seed's initial pose (reference table), joint id → rad.
SEED_POSE = {
    "torso/torso_yaw": D(-10.49),
    "right_arm/shoulder_pitch": D(-25.0),
    "right_arm/shoulder_roll": D(22.14),
    "right_arm/shoulder_yaw": D(5.40),
    "right_arm/elbow": D(55.48),
    "right_arm/wrist_prosup": D(45.0),
    "head/neck_pitch": D(-30.0),
    "head/neck_yaw": D(-28.8),
    "head/eyes_tilt": D(-20.0),
}
T = 0.02


def numeric_gradient(fn, x, h=1e-6):
    x = np.asarray(x, dtype=float)
    out = np.zeros_like(x)
    for i in range(x.size):
        step = np.zeros_like(x)
        step[i] = h
        out[i] = (fn(x + step) - fn(x - step)) / (2 * h)
    return out


def seed_mu():
    return np.array([SEED_POSE[j] for j in ARM_JOINTS])


def assert_gradients_are_central_differences(predict, state, sensation, variances, jac=None):
    """∂F/∂μ, ∂F/∂μ′, ∂F/∂a of :func:`gradients` against central differences of F as written.

    ``predict(μ, exact)`` is the model's Prediction at μ; ``jac`` the visual Jacobian ∂g_v/∂μ
    (None without a visual term). F needs f only (exact=False skips ∂f/∂μ); the analytic
    ∂F/∂μ takes the exact ∂f/∂μ.
    """
    mu, mu_dot = state.mu, state.mu_dot

    def energy(state, sensation, prediction):
        return free_energy(errors(state, sensation, prediction), variances)

    def energy_of_mu(m):
        return energy(State(m, mu_dot, state.action), sensation, predict(m, False))

    def energy_of_mu_dot(md):
        return energy(State(mu, md, state.action), sensation, predict(mu, False))

    def energy_of_action(a):
        # The sensory consequences of holding a for one period: s_p + aT, s_v + J a T, and
        # the encoders' velocity is a itself.
        moved = Sensation(
            None if sensation.s_p is None else sensation.s_p + a * T,
            None if sensation.s_v is None else sensation.s_v + jac @ a * T,
            None if sensation.s_p_dot is None else sensation.s_p_dot + a,
        )
        return energy(state, moved, predict(mu, False))

    prediction = predict(mu, True)
    grads = gradients(errors(state, sensation, prediction), prediction, variances, T)
    np.testing.assert_allclose(grads.mu, numeric_gradient(energy_of_mu, mu), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(
        grads.mu_dot, numeric_gradient(energy_of_mu_dot, mu_dot), rtol=1e-6, atol=1e-6
    )
    np.testing.assert_allclose(
        grads.action, numeric_gradient(energy_of_action, np.zeros(mu.size)), rtol=1e-6, atol=1e-8
    )


def random_arm_case(rng, model, mu, space):
    """A state near ``mu``, a sensation and a target ρ near the predicted hand."""
    scale = 1.0 if space == "3d" else 500.0  # px per m, roughly
    n = mu.size
    state = State(mu, rng.normal(0, 0.05, n), rng.normal(0, 0.05, n))
    g, jac = model.hand(mu, SEED_POSE)
    rho = g + rng.normal(0, 0.05, model.visual_size) * scale
    sensation = Sensation(
        mu + rng.normal(0, 0.05, n),
        g + rng.normal(0, 0.01, g.size) * scale,
        s_p_dot=rng.normal(0, 0.05, n),
    )
    return state, sensation, rho, jac


def assert_arm_gradients(rng, model, variances, mu, space) -> np.ndarray:
    """A random arm case about ``mu``: its gradients are central differences of F; returns ρ."""
    state, sensation, rho, jac = random_arm_case(rng, model, mu, space)
    assert_gradients_are_central_differences(
        lambda m, exact: model.predict(m, SEED_POSE, rho, exact), state, sensation, variances, jac
    )
    return rho


@pytest.mark.parametrize("space", ["3d", "2d"])
def test_arm_gradients_equal_central_differences_of_free_energy(space):
    """∂F/∂μ, ∂F/∂μ′, ∂F/∂a as implemented equal the numerical gradients of F as written."""
    rng = np.random.default_rng(7 if space == "3d" else 8)
    model = ArmModel("right", ARM_JOINTS, space, attractor_gain=1.5)
    scale = 1.0 if space == "3d" else 500.0
    variances = Variances(0.1, 0.005 * scale**2, 0.1, velocity=2.0)
    for _ in range(5):
        assert_arm_gradients(rng, model, variances, seed_mu() + rng.uniform(-0.15, 0.15, 4), space)


@pytest.mark.parametrize("space", ["3d", "2d"])
def test_production_arm_model_gradients_equal_central_differences(space):
    """The controller's own model (belief limits, f scaled to the speed limit) and variances:
    the speed scaling is active in most cases, and the gradients still descend F."""
    arm = ActiveInferenceArm("arm", "right", params.load("arm", overrides=[f'space="{space}"']))
    model, variances = arm.model, arm.params.variances()
    assert model.limits is not None and model.speed_limit is not None
    rng = np.random.default_rng(9 if space == "3d" else 10)
    scaled = 0
    for _ in range(8):
        mu = seed_mu() + rng.uniform(-0.15, 0.15, 4)
        mu = np.clip(mu, arm.limits.mu_min + 0.01, arm.limits.mu_max - 0.01)
        rho = assert_arm_gradients(rng, model, variances, mu, space)
        f = model.predict(mu, SEED_POSE, rho, False).f
        scaled += bool(np.max(np.abs(f)) >= model.speed_limit - 1e-12)
    assert scaled >= 4


def test_minus_identity_replaces_the_attractor_jacobian():
    """Without ∂f/∂μ the attractor term of ∂F/∂μ is (μ′ − f)/Σ_μ, the authors' form."""
    variances = Variances(0.1, 0.005, 0.1)
    state = State(np.zeros(4), np.full(4, 0.2), np.zeros(4))
    f = np.array([0.1, -0.1, 0.3, 0.0])
    prediction = Prediction(f)
    grads = gradients(errors(state, Sensation(None), prediction), prediction, variances, T)
    np.testing.assert_allclose(grads.mu, (state.mu_dot - f) / 0.1)
    np.testing.assert_allclose(grads.action, 0.0)


@pytest.mark.parametrize("space", ["3d", "2d"])
def test_attractor_jacobian_at_the_target_is_minus_gain_times_projector(space):
    """Where A = 0 the derivative of J⁺ drops out: ∂f/∂μ = −ρ₄ J⁺J (an independent form)."""
    model = ArmModel("right", ARM_JOINTS, space, attractor_gain=2.0)
    mu = seed_mu() + D(np.array([5.0, -3.0, 4.0, 10.0]))
    g, jac = model.hand(mu, SEED_POSE)
    df = model.predict(mu, SEED_POSE, g, exact_attractor_gradient=True).df_dmu
    np.testing.assert_allclose(df, -2.0 * np.linalg.pinv(jac) @ jac, atol=1e-6)


def test_2d_forward_model_is_the_left_eye_projection_of_the_marker():
    """At the seed's initial pose the marker is at (165.5, 122.2) px left (reference table)."""
    model = ArmModel("right", ARM_JOINTS, "2d")
    pixel, jac = model.hand(seed_mu(), SEED_POSE)
    np.testing.assert_allclose(pixel, [165.5, 122.2], atol=0.1)

    def pixel_of(m):
        q = model.configuration(m, SEED_POSE)
        body = nominal_model()
        return body.pixel("left", ICUB_SIM_CAMERA, q, body.marker_position("right", q))

    numeric = np.column_stack(
        [numeric_gradient(lambda m, k=k: pixel_of(m)[k], seed_mu()) for k in range(2)]
    ).T
    np.testing.assert_allclose(jac, numeric, rtol=1e-5, atol=1e-4)


def test_pseudo_inverse_zeroes_small_singular_values():
    rng = np.random.default_rng(1)
    jac = rng.normal(size=(3, 4))
    np.testing.assert_allclose(pseudo_inverse(jac, 1e-4), np.linalg.pinv(jac), atol=1e-12)
    u, _, vt = np.linalg.svd(jac, full_matrices=False)
    nearly_singular = u @ np.diag([1.0, 0.5, 1e-6]) @ vt
    expected = vt[:2].T @ np.diag([1.0, 2.0]) @ u[:, :2].T
    np.testing.assert_allclose(pseudo_inverse(nearly_singular, 1e-4), expected, atol=1e-12)


@pytest.mark.parametrize("shape", [(2, 3), (2, 4), (3, 4), (3, 3), (4, 3)])
def test_pseudo_inverse_times_is_the_svd_pseudo_inverse_applied(shape):
    """The closed form Jᵀ (J Jᵀ)⁻¹ v where it applies, the SVD elsewhere: J⁺ v either way,
    with the cutoff's semantics (a singular value below it gives no motion)."""
    rng = np.random.default_rng(5)
    rows = shape[0]
    for _ in range(50):
        jac, v = rng.normal(size=shape), rng.normal(size=rows)
        expected = pseudo_inverse(jac, 1e-4) @ v
        np.testing.assert_allclose(pseudo_inverse_times(jac, v, 1e-4), expected, atol=1e-10)
        if rows <= shape[1]:  # wide: the closed form's case, when well conditioned
            closed = jac.T @ np.linalg.solve(jac @ jac.T, v)
            if np.linalg.cond(jac) < 30:
                np.testing.assert_allclose(pseudo_inverse_times(jac, v, 1e-4), closed, atol=1e-13)
        u, s, vt = np.linalg.svd(jac, full_matrices=False)
        for smallest in (1e-6, 2e-4):  # below and just above the cutoff
            near = u @ np.diag([*s[:-1], smallest]) @ vt
            np.testing.assert_allclose(
                pseudo_inverse_times(near, v, 1e-4), pseudo_inverse(near, 1e-4) @ v, atol=1e-8
            )
        blocked = jac * (np.arange(shape[1]) != 1)  # a joint taken out, as resolved_pull does
        np.testing.assert_allclose(
            pseudo_inverse_times(blocked, v, 1e-4), pseudo_inverse(blocked, 1e-4) @ v, atol=1e-10
        )


def test_resolved_pull_hands_a_blocked_joint_share_to_the_others():
    rng = np.random.default_rng(2)
    jac = rng.normal(size=(3, 4))
    pull = np.array([0.1, -0.2, 0.05])
    free_velocity = np.linalg.pinv(jac) @ pull
    blocked = int(np.argmax(np.abs(free_velocity)))
    mu = np.zeros(4)
    lo, hi = np.full(4, -1.0), np.full(4, 1.0)
    (lo if free_velocity[blocked] < 0 else hi)[blocked] = 0.0  # the joint sits at that limit
    velocity = resolved_pull(jac, pull, mu, (lo, hi), 1e-4)
    assert velocity[blocked] == 0.0
    np.testing.assert_allclose(jac @ velocity, pull, atol=1e-12)


# --- head ----------------------------------------------------------------------------------


def head_mu():
    return np.array([SEED_POSE[j] for j in HEAD_JOINTS])


def test_head_gradients_equal_central_differences_of_free_energy():
    rng = np.random.default_rng(3)
    model = HeadModel(HEAD_JOINTS, attractor_gain=2.0)
    variances = Variances(0.1, 1.0, 0.5, velocity=2.0)
    point = nominal_model().marker_position("right", SEED_POSE) + np.array([0.02, -0.03, 0.05])
    for _ in range(5):
        mu = head_mu() + rng.uniform(-0.1, 0.1, 3)
        state = State(mu, rng.normal(0, 0.05, 3), rng.normal(0, 0.05, 3))
        sensation = Sensation(mu + rng.normal(0, 0.05, 3), s_p_dot=rng.normal(0, 0.05, 3))
        assert_gradients_are_central_differences(
            lambda m, exact: model.predict(m, SEED_POSE, point, exact),
            state,
            sensation,
            variances,
        )


def test_head_attractor_vanishes_at_the_image_centre_and_points_there():
    model = HeadModel(HEAD_JOINTS, attractor_gain=2.0)
    centre_point = model.locate(ICUB_SIM_CAMERA.centre, SEED_POSE, depth=0.4)
    np.testing.assert_allclose(model.attractor(head_mu(), SEED_POSE, centre_point), 0.0, atol=1e-9)
    off = model.locate([220.0, 60.0], SEED_POSE, depth=0.4)
    pixel, jac = model.object_pixel(head_mu(), SEED_POSE, off)
    np.testing.assert_allclose(pixel, [220.0, 60.0], atol=1e-9)
    # The pull moves the pixel straight towards the centre (J f = ρ₄ (c − y)).
    f = model.attractor(head_mu(), SEED_POSE, off)
    np.testing.assert_allclose(jac @ f, 2.0 * (ICUB_SIM_CAMERA.centre - pixel), rtol=1e-9)


def test_scale_to_limit_keeps_the_direction_and_spreads_a_nan():
    np.testing.assert_allclose(scale_to_limit(np.array([0.4, -0.2]), 0.1), [0.1, -0.05])
    small = np.array([0.05, -0.02])
    assert scale_to_limit(small, 0.1) is small and scale_to_limit(small, None) is small
    for bad in ([5.0, np.nan], [np.nan, 5.0]):  # wherever it is: all NaN, as numpy's max gave
        assert np.isnan(scale_to_limit(np.array(bad), 1.0)).all()
