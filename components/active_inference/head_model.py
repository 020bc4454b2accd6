"""The head's generative model: an attractor that brings the object to the left image's centre.

Belief μ_e over neck_pitch, neck_yaw, eyes_tilt (rad); the other head joints (neck_roll,
eyes_version, eyes_vergence) and the torso enter from their encoders and are held. The only
sensor is the encoders, so F has no visual sensory term; vision sets the causal variable: the
object's root-frame position x (m), fixed in the world. Its predicted left-eye pixel at the
belief is y(μ_e) = π(μ_e, x) with the nominal body model, and

    A_e = ρ₄ (c − y(μ_e))         f_e = J_v⁺(μ_e) (A_e − J_c q̇_c)      (rad/s)

with c the principal point (the image centre in the simulator), J_v = ∂y/∂μ_e the 2×3
pixel Jacobian of a world-fixed point (px/rad), and q̇_c the measured velocity of the joints
that carry the head without being in the belief (the torso, moved by the arm controller),
J_c = ∂y/∂q_c. The paper has A_e alone; the carried term makes ẏ = J_v f_e + J_c q̇_c equal
A_e, so the object stays centred while the torso turns (without it the lag is about
|q̇_c| / ρ₄: 2.5° at the torso's 5°/s and ρ₄ = 2, some 11 px). Evaluated at the encoders
of the image's time, y is the observed pixel itself (the paper's ρ₅, ρ₆); evaluated at the
belief it moves with the head as the paper's "dynamically updates with head motion", without
the camera latency.
Each joint's action comes from its own errors only (the authors' eyes_tilt row summed all
three joints' errors: not reproduced).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from components.active_inference.free_energy import Prediction
from components.active_inference.numerics import (
    central_difference,
    resolved_pull,
    scale_to_limit,
)
from kinematics import ICubModel, PinholeCamera, nominal_model
from kinematics.camera import ICUB_SIM_CAMERA

EYE = "left"


@dataclass(frozen=True)
class HeadPrediction(Prediction):
    """The head's :class:`Prediction` and the object's predicted pixel y(μ_e) (px; None
    without an object), which F does not use (no visual term) but the Belief reports."""

    pixel: np.ndarray | None = None


@dataclass(frozen=True)
class HeadModel:
    """y(μ_e) and f_e for the head; ``joints`` are the belief's joint ids, in belief order."""

    joints: tuple[str, ...]
    attractor_gain: float = 1.0
    pinv_cutoff: float = 1e-4
    #: Belief limits (rad, per joint) the attractor respects; None: no limits.
    limits: tuple[np.ndarray, np.ndarray] | None = None
    #: Largest joint speed f may ask for (rad/s), direction kept; None: unbounded.
    speed_limit: float | None = None
    body: ICubModel = field(default_factory=nominal_model)
    camera: PinholeCamera = ICUB_SIM_CAMERA
    #: Joints that move the eyes without being in the belief (their velocity is fed forward).
    carriers: tuple[str, ...] = ("torso/torso_yaw", "torso/torso_roll", "torso/torso_pitch")

    def configuration(self, mu: np.ndarray, encoders: Mapping[str, float]) -> dict[str, float]:
        """Encoders (rad) with the belief's joints replaced by μ_e."""
        q = dict(encoders)
        q.update(zip(self.joints, mu.tolist(), strict=True))
        return q

    def object_pixel(
        self, mu: np.ndarray, encoders: Mapping[str, float], point: Sequence[float]
    ) -> tuple[np.ndarray, np.ndarray]:
        """(y, ∂y/∂μ_e): the left-eye pixel of a world-fixed root-frame point and its Jacobian."""
        y, jac, _ = self._pixel(mu, encoders, point)
        return y, jac

    def _pixel(
        self, mu: np.ndarray, encoders: Mapping[str, float], point: Sequence[float]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(y, ∂y/∂μ_e, ∂y/∂q_c)."""
        q = self.configuration(mu, encoders)
        joints = (*self.joints, *self.carriers)
        y, jac = self.body.pixel_jacobian(EYE, self.camera, q, point, joints)
        n = len(self.joints)
        return y, jac[:, :n], jac[:, n:]

    def attractor(
        self,
        mu: np.ndarray,
        encoders: Mapping[str, float],
        point: Sequence[float],
        velocities: Mapping[str, float] | None = None,
    ) -> np.ndarray:
        """f_e = J_v⁺ (ρ₄ (c − y(μ_e)) − J_c q̇_c) (rad/s); q̇_c from ``velocities`` (rad/s)."""
        mu = np.asarray(mu, dtype=float)
        y, jac, carried = self._pixel(mu, encoders, point)
        return self._attractor(mu, y, jac, carried, velocities)

    def _attractor(
        self,
        mu: np.ndarray,
        y: np.ndarray,
        jac: np.ndarray,
        carried: np.ndarray,
        velocities: Mapping[str, float] | None,
    ) -> np.ndarray:
        pull = self.attractor_gain * (self.camera.centre - y)
        if velocities is not None:
            pull = pull - carried @ np.array([velocities.get(j, 0.0) for j in self.carriers])
        velocity = resolved_pull(jac, pull, mu, self.limits, self.pinv_cutoff)
        return scale_to_limit(velocity, self.speed_limit)

    def predict(
        self,
        mu: np.ndarray,
        encoders: Mapping[str, float],
        point: Sequence[float] | None,
        exact_attractor_gradient: bool,
        velocities: Mapping[str, float] | None = None,
    ) -> HeadPrediction:
        """f_e (and ∂f_e/∂μ_e if exact) and y at μ_e; without an object (None) there is no
        pull and no pixel."""
        mu = np.asarray(mu, dtype=float)
        n = mu.size
        if point is None:
            return HeadPrediction(
                np.zeros(n), df_dmu=np.zeros((n, n)) if exact_attractor_gradient else None
            )
        y, jac, carried = self._pixel(mu, encoders, point)
        f = self._attractor(mu, y, jac, carried, velocities)
        df = None
        if exact_attractor_gradient:
            df = central_difference(lambda m: self.attractor(m, encoders, point, velocities), mu)
        return HeadPrediction(f, df_dmu=df, pixel=y)

    def locate(
        self, pixel: Sequence[float], encoders: Mapping[str, float], depth: float
    ) -> np.ndarray:
        """The root-frame point (m) seen at a left-eye ``pixel``, ``depth`` (m) in front of the eye
        (camera-frame z)."""
        u, v = pixel
        cam = self.body.camera_pose(EYE, encoders)
        ray = np.array(
            [(u - self.camera.cx) / self.camera.fx, (v - self.camera.cy) / self.camera.fy, 1.0]
        )
        return cam[:3, :3] @ (depth * ray) + cam[:3, 3]
