"""Motor joints ↔ MuJoCo hinges: where each iCub motor joint lives in qpos, qvel and ctrl.

Motor joints are the iCub boards' joints (:data:`protocols.joints.ALL_JOINT_IDS`, board
order); hinges are the MuJoCo model's joints. They match one to one except in the eyes, where
the two pan hinges are driven by version and vergence. With m the motor vector and h the hinge
vector, h = A·m where A is the identity but for the pan rows

    left_pan  = eyes_version + eyes_vergence / 2
    right_pan = eyes_version − eyes_vergence / 2

(the couplings of the eye chains' pan links), so m = A⁻¹·h, and the same holds for velocities.
"""

from __future__ import annotations

from collections.abc import Mapping

import mujoco
import numpy as np

from kinematics import ICubModel
from protocols.joints import ALL_JOINT_IDS, PARTS, joint_id
from robot_sim.mjcf import EYE_PANS

#: Motor limits (rad) of the two eye joints that drive coupled hinges (iCub simulator values,
#: deg: version −50…52, vergence 0…90); the pan hinges themselves stop at their link limits.
COUPLED_LIMITS = {
    "head/eyes_version": (np.radians(-50.0), np.radians(52.0)),
    "head/eyes_vergence": (0.0, np.radians(90.0)),
}


class JointLayout:
    """Index maps and the motor ↔ hinge coupling of one compiled robot model."""

    def __init__(self, mjmodel: mujoco.MjModel, model: ICubModel) -> None:
        self.motor_ids: tuple[str, ...] = ALL_JOINT_IDS
        motor_index = {jid: k for k, jid in enumerate(self.motor_ids)}
        hinge_names = [mjmodel.joint(j).name for j in range(mjmodel.njnt)]
        self.hinge_names = tuple(hinge_names)
        self.coupling = np.zeros((len(hinge_names), len(self.motor_ids)))
        pan_links = {EYE_PANS[eye]: model.eyes[eye].links[-1] for eye in EYE_PANS}
        for h, name in enumerate(hinge_names):
            couplings = pan_links[name].coupling if name in pan_links else {name: 1.0}
            for jid, c in couplings.items():
                self.coupling[h, motor_index[jid]] = c
        self.decoupling = np.linalg.inv(self.coupling)
        self.qpos_index = np.array([mjmodel.jnt_qposadr[j] for j in range(mjmodel.njnt)])
        self.dof_index = np.array([mjmodel.jnt_dofadr[j] for j in range(mjmodel.njnt)])
        hinge_of_actuator = mjmodel.actuator_trnid[:, 0]
        self.actuator_of_hinge = np.argsort(hinge_of_actuator)
        self.hinge_lower = mjmodel.jnt_range[:, 0].copy()
        self.hinge_upper = mjmodel.jnt_range[:, 1].copy()
        self.motor_lower, self.motor_upper = self._motor_limits(hinge_names)
        #: part → slice of the motor vector (parts are contiguous in board order).
        self.part_slices: dict[str, slice] = {}
        for part, names in PARTS.items():
            first = motor_index[joint_id(part, names[0])]
            self.part_slices[part] = slice(first, first + len(names))

    def _motor_limits(self, hinge_names: list[str]) -> tuple[np.ndarray, np.ndarray]:
        lower, upper = np.empty(len(self.motor_ids)), np.empty(len(self.motor_ids))
        for k, jid in enumerate(self.motor_ids):
            if jid in COUPLED_LIMITS:
                lower[k], upper[k] = COUPLED_LIMITS[jid]
            else:
                h = hinge_names.index(jid)
                lower[k], upper[k] = self.hinge_lower[h], self.hinge_upper[h]
        return lower, upper

    def motor_vector(self, q: Mapping[str, float], default: np.ndarray | None = None) -> np.ndarray:
        """A motor vector from a joint-id map (missing joints from ``default``, else 0)."""
        out = np.zeros(len(self.motor_ids)) if default is None else np.array(default, dtype=float)
        for k, jid in enumerate(self.motor_ids):
            if jid in q:
                out[k] = q[jid]
        return out

    def positions(self, data: mujoco.MjData) -> np.ndarray:
        """Motor joint angles (rad) from the hinge angles."""
        return self.decoupling @ data.qpos[self.qpos_index]

    def velocities(self, data: mujoco.MjData) -> np.ndarray:
        """Motor joint velocities (rad/s) from the hinge velocities."""
        return self.decoupling @ data.qvel[self.dof_index]

    def hinges(self, motor: np.ndarray) -> np.ndarray:
        """Hinge values of a motor vector (angles or velocities), or of each row of a matrix
        of them."""
        return motor @ self.coupling.T

    def set_positions(self, data: mujoco.MjData, motor: np.ndarray) -> None:
        """Place the robot at motor angles ``motor`` (rad), at rest. Call mj_forward after."""
        data.qpos[self.qpos_index] = np.clip(self.hinges(motor), self.hinge_lower, self.hinge_upper)
        data.qvel[self.dof_index] = 0.0

    def set_pose(
        self, mjmodel: mujoco.MjModel, data: mujoco.MjData, q: Mapping[str, float]
    ) -> None:
        """Place the robot at a joint-id → rad map (missing joints 0) and update kinematics."""
        self.set_positions(data, self.motor_vector(q))
        mujoco.mj_forward(mjmodel, data)

    def as_mapping(self, motor: np.ndarray) -> dict[str, float]:
        """Joint id → value of a motor vector (the :mod:`kinematics` q)."""
        return {jid: float(x) for jid, x in zip(self.motor_ids, motor, strict=True)}
