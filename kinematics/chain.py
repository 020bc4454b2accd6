"""Serial kinematic chains: forward kinematics and analytic positional Jacobians.

A chain is T = Hbase · H_0(q) · … · H_{N-1}(q) · Hend. Frame k (k = 0…N) is the frame after
the first k links, in the root frame; joint i rotates about the z axis of frame i. Link i's
angle is θ_i = Σ_j c_ij q_j over the motor joints q (rad), C = (c_ij) the coupling matrix,
and H_i = Rz(θ_i) · F_i with F_i the link's fixed part (:meth:`DHLink.fixed_transform`).
For a point p rigidly attached to frame k, the positional Jacobian column of motor joint j is

    ∂p/∂q_j = Σ_{i<k} c_ij · z_i × (p − o_i)

with z_i, o_i the axis and origin of frame i.

Everything that does not depend on q (C, the fixed parts) is set up once per chain, so that a
pose costs one batched construction of the N link transforms and N 4×4 products, and a
Jacobian one contraction over the links: the controllers evaluate these every tick.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from kinematics.dh import H0, DHLink

#: Phases φ for which cos(c θ + φ) is (cos θ, sin θ, 1) with c = (1, 1, 0): cos(θ − π/2) is
#: sin θ and cos(0) is 1, so one np.cos gives what every link transform is linear in.
_TRIG_PHASE = np.array([0.0, -np.pi / 2, 0.0])

#: The Levi-Civita symbol ε_ijk: (a × b)_i = ε_ijk a_j b_k, for cross products of many levers.
_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0


def _read_only(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class Chain:
    """A serial chain of DH links between a fixed base and a fixed end transform."""

    links: tuple[DHLink, ...]
    base: np.ndarray = field(default_factory=H0.copy)
    end: np.ndarray = field(default_factory=lambda: np.eye(4))
    #: Motor joint ids that drive this chain, in link order, without repeats.
    joints: tuple[str, ...] = field(init=False, compare=False)
    #: C (N × len(joints)): link i's angle is Σ_j C[i, j] · q[joints[j]].
    coupling_matrix: np.ndarray = field(init=False, repr=False, compare=False)
    #: H_i = Rz(θ_i) F_i = cos θ_i · A_i + sin θ_i · B_i + C_i, with A_i, B_i, C_i the rows
    #: of F_i that Rz's cos and sin terms pick and the ones it leaves alone (N × 3 × 16).
    _link_basis: np.ndarray = field(init=False, repr=False, compare=False)
    #: The coefficients and phases that make cos(· q + ·) each link's (cos θ, sin θ, 1): C's
    #: rows in triples (3N × len(joints)) and :data:`_TRIG_PHASE` tiled.
    _trig_coupling: np.ndarray = field(init=False, repr=False, compare=False)
    _trig_phase: np.ndarray = field(init=False, repr=False, compare=False)
    #: Columns of C for the joint tuples Jacobians were asked for (zero for a joint that
    #: drives no link): built on first use, a handful per chain.
    _columns: dict[tuple[str, ...], np.ndarray] = field(
        init=False, repr=False, compare=False, default_factory=dict
    )

    def __post_init__(self) -> None:
        joints = tuple(dict.fromkeys(j for link in self.links for j in link.coupling))
        index = {j: k for k, j in enumerate(joints)}
        coupling = np.zeros((len(self.links), len(joints)))
        for i, link in enumerate(self.links):
            for j, c in link.coupling.items():
                coupling[i, index[j]] = c
        fixed = np.array([link.fixed_transform() for link in self.links]).reshape(-1, 4, 4)
        # Rz(θ) F = [c F₀ − s F₁; s F₀ + c F₁; F₂; F₃] with F_r the rows of F.
        basis = np.zeros((len(self.links), 3, 4, 4))
        basis[:, 0, :2] = fixed[:, :2]
        basis[:, 1, 0], basis[:, 1, 1] = -fixed[:, 1], fixed[:, 0]
        basis[:, 2, 2:] = fixed[:, 2:]
        trig = np.zeros((len(self.links), 3, len(joints)))
        trig[:, :2] = coupling[:, None, :]
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "coupling_matrix", _read_only(coupling))
        object.__setattr__(self, "_link_basis", _read_only(basis.reshape(-1, 3, 16)))
        object.__setattr__(self, "_trig_coupling", _read_only(trig.reshape(-1, len(joints))))
        object.__setattr__(self, "_trig_phase", _read_only(np.tile(_TRIG_PHASE, len(self.links))))

    def motor_angles(self, q: Mapping[str, float]) -> np.ndarray:
        """The angles (rad) of :attr:`joints` in ``q``, in that order; missing joints are 0."""
        return np.array([q.get(j, 0.0) for j in self.joints], dtype=float)

    def pose(self, q: Mapping[str, float]) -> ChainPose:
        """Every frame of the chain at motor joint angles ``q`` (rad; missing joints are 0)."""
        return self.pose_at(self.motor_angles(q))

    def pose_at(self, motors: np.ndarray) -> ChainPose:
        """Every frame of the chain at the angles ``motors`` (rad) of :attr:`joints`."""
        trig = np.cos(self._trig_coupling.dot(motors) + self._trig_phase).reshape(-1, 1, 3)
        links = (trig @ self._link_basis).reshape(-1, 4, 4)  # all N link transforms at once
        frames = np.empty((len(self.links) + 1, 4, 4))
        frames[0] = self.base
        for i in range(len(self.links)):
            # ndarray.dot with out=: half the call overhead of matmul for one 4×4 product.
            frames[i].dot(links[i], out=frames[i + 1])
        return ChainPose(self, frames)

    def columns(self, joints: Sequence[str]) -> np.ndarray:
        """C restricted to the motor joints ``joints`` (N × len(joints), read-only): ∂θ/∂q of
        those joints; a joint that drives no link of the chain has a zero column."""
        key = tuple(joints)
        found = self._columns.get(key)
        if found is None:
            index = {j: k for k, j in enumerate(self.joints)}
            found = np.zeros((len(self.links), len(key)))
            for column, j in enumerate(key):
                if j in index:
                    found[:, column] = self.coupling_matrix[:, index[j]]
            found = self._columns.setdefault(key, _read_only(found))
        return found


@dataclass(frozen=True)
class ChainPose:
    """A chain evaluated at one joint configuration."""

    chain: Chain
    frames: np.ndarray  # (N + 1, 4, 4) root-frame poses of DH frames 0…N

    @property
    def end(self) -> np.ndarray:
        """Root-frame pose (4×4) of the chain's end frame (frame N · Hend)."""
        return self.frames[-1].dot(self.chain.end)

    def point(self, local: Sequence[float], frame: int | None = None) -> np.ndarray:
        """Root-frame position (m) of a point given in frame ``frame`` (default: the end frame)."""
        homogeneous = np.array((*local, 1.0))
        if frame is None:
            homogeneous, frame = self.chain.end.dot(homogeneous), len(self.chain.links)
        return self.frames[frame].dot(homogeneous)[:3]

    def point_jacobian(
        self, point: Sequence[float], joints: Sequence[str], frame: int | None = None
    ) -> np.ndarray:
        """∂p/∂q (3 × len(joints), m/rad) of a root-frame point p rigidly attached to ``frame``.

        Joints that do not drive a link before ``frame`` get a zero column.
        """
        n_links = len(self.chain.links) if frame is None else frame
        axes = self.frames[:n_links, :3, 2]
        levers = np.asarray(point, dtype=float) - self.frames[:n_links, :3, 3]
        # z_i × (p − o_i) for every link in one call (3 × n), then Σ_i c_ij over the links.
        moments = np.einsum("ajk,ij,ik->ai", _LEVI_CIVITA, axes, levers)
        return moments.dot(self.chain.columns(joints)[:n_links])
