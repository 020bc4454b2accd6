"""Serial kinematic chains: forward kinematics and analytic positional Jacobians.

A chain is T = Hbase · H_0(q) · … · H_{N-1}(q) · Hend. Frame k (k = 0…N) is the frame after
the first k links, in the root frame; joint i rotates about the z axis of frame i. Link i's
angle is θ_i = θ₀_i + Σ_j c_ij q_j over the motor joints q (rad), c_ij its coupling.
For a point p rigidly attached to frame k, the positional Jacobian column of motor joint j is

    ∂p/∂q_j = Σ_{i<k} c_ij · z_i × (p − o_i)

with z_i, o_i the axis and origin of frame i.

A frame is computed from the one before by the DH step in closed form: with x, y, z, o its
axes and origin, H = Rz(θ) Tz(d) Tx(a) Rx(α) turns x, y about z by θ (x ← c x + s y,
y ← c y − s x), moves o by d z + a x, then turns y, z about the new x by α (y ← cα y + sα z,
z ← cα z − sα y). On Python floats (:mod:`kinematics.frames`) that is a few dozen flops a
link, about half of what the same 4×4 products cost in numpy, whose per-call overhead is
most of the cost at this size; the controllers evaluate a chain two to nine times a tick.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from kinematics.dh import H0, DHLink
from kinematics.frames import Frame, apply, compose, from_matrix, to_matrix


@dataclass(frozen=True)
class Chain:
    """A serial chain of DH links between a fixed base and a fixed end transform."""

    links: tuple[DHLink, ...]
    base: np.ndarray = field(default_factory=H0.copy)
    end: np.ndarray = field(default_factory=lambda: np.eye(4))
    #: Motor joint ids that drive this chain, in link order, without repeats.
    joints: tuple[str, ...] = field(init=False, compare=False)
    # What a pose needs of the links, set up once: the coupling matrix (N × len(joints)),
    # the offsets θ₀ (N), each link's (d, a, cos α, sin α), and base and end as frames.
    _coupling: np.ndarray = field(init=False, repr=False, compare=False)
    _offsets: np.ndarray = field(init=False, repr=False, compare=False)
    _steps: tuple[tuple[float, float, float, float], ...] = field(
        init=False, repr=False, compare=False
    )
    _base: Frame = field(init=False, repr=False, compare=False)
    _end: Frame = field(init=False, repr=False, compare=False)
    #: The (link, column, c_ij) terms of Jacobians for the joint tuples asked for: built on
    #: first use, a handful per chain.
    _terms: dict[tuple[str, ...], tuple[tuple[int, int, float], ...]] = field(
        init=False, repr=False, compare=False, default_factory=dict
    )

    def __post_init__(self) -> None:
        joints = tuple(dict.fromkeys(j for link in self.links for j in link.coupling))
        index = {j: k for k, j in enumerate(joints)}
        coupling = np.zeros((len(self.links), len(joints)))
        for i, link in enumerate(self.links):
            for j, c in link.coupling.items():
                coupling[i, index[j]] = c
        steps = tuple(
            (float(link.d), float(link.a), math.cos(link.alpha), math.sin(link.alpha))
            for link in self.links
        )
        offsets = np.array([link.offset for link in self.links], dtype=float)
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "_coupling", coupling)
        object.__setattr__(self, "_offsets", offsets)
        object.__setattr__(self, "_steps", steps)
        object.__setattr__(self, "_base", from_matrix(self.base))
        object.__setattr__(self, "_end", from_matrix(self.end))

    def pose(self, q: Mapping[str, float]) -> ChainPose:
        """Every frame of the chain at motor joint angles ``q`` (rad; missing joints are 0)."""
        motors = [q.get(j, 0.0) for j in self.joints]
        angles = (self._coupling.dot(motors) + self._offsets).tolist()
        x0, x1, x2, y0, y1, y2, z0, z1, z2, o0, o1, o2 = self._base
        frames = [self._base]
        cos, sin = math.cos, math.sin
        for (d, a, ca, sa), theta in zip(self._steps, angles, strict=True):
            c, s = cos(theta), sin(theta)
            # Rz(θ): x and y turn about z.
            x0, x1, x2, y0, y1, y2 = (
                c * x0 + s * y0,
                c * x1 + s * y1,
                c * x2 + s * y2,
                c * y0 - s * x0,
                c * y1 - s * x1,
                c * y2 - s * x2,
            )
            # Tz(d) Tx(a): the origin moves along z, then along the new x.
            o0, o1, o2 = o0 + d * z0 + a * x0, o1 + d * z1 + a * x1, o2 + d * z2 + a * x2
            # Rx(α): y and z turn about the new x.
            y0, y1, y2, z0, z1, z2 = (
                ca * y0 + sa * z0,
                ca * y1 + sa * z1,
                ca * y2 + sa * z2,
                ca * z0 - sa * y0,
                ca * z1 - sa * y1,
                ca * z2 - sa * y2,
            )
            frames.append((x0, x1, x2, y0, y1, y2, z0, z1, z2, o0, o1, o2))
        return ChainPose(self, tuple(frames))

    def _jacobian_terms(self, joints: Sequence[str]) -> tuple[tuple[int, int, float], ...]:
        """The non-zero couplings (link i, column k, c_ij) of the motor joints ``joints``
        (column k is ``joints[k]``), in link order; a joint that drives no link has none."""
        key = tuple(joints)
        terms = self._terms.get(key)
        if terms is None:
            terms = tuple(
                (i, k, float(c))
                for i, link in enumerate(self.links)
                for k, j in enumerate(key)
                if (c := link.coupling.get(j, 0.0)) != 0.0
            )
            terms = self._terms.setdefault(key, terms)
        return terms


@dataclass(frozen=True)
class ChainPose:
    """A chain evaluated at one joint configuration."""

    chain: Chain
    #: DH frames 0…N in the root frame, as :data:`~kinematics.frames.Frame` floats.
    frame_axes: tuple[Frame, ...]

    @cached_property
    def frames(self) -> np.ndarray:
        """(N + 1, 4, 4) root-frame poses of DH frames 0…N."""
        return np.array([to_matrix(f) for f in self.frame_axes])

    @property
    def end_frame(self) -> Frame:
        """The chain's end frame (frame N · Hend) in the root frame."""
        return compose(self.frame_axes[-1], self.chain._end)

    @property
    def end(self) -> np.ndarray:
        """Root-frame pose (4×4) of the chain's end frame (frame N · Hend)."""
        return to_matrix(self.end_frame)

    def point(self, local: Sequence[float], frame: int | None = None) -> np.ndarray:
        """Root-frame position (m) of a point given in frame ``frame`` (default: the end frame)."""
        l0, l1, l2 = map(float, local)
        if frame is None:
            l0, l1, l2 = apply(self.chain._end, l0, l1, l2)
            frame = len(self.chain.links)
        return np.array(apply(self.frame_axes[frame], l0, l1, l2))

    def point_jacobian(
        self, point: Sequence[float], joints: Sequence[str], frame: int | None = None
    ) -> np.ndarray:
        """∂p/∂q (3 × len(joints), m/rad) of a root-frame point p rigidly attached to ``frame``.

        Joints that do not drive a link before ``frame`` get a zero column.
        """
        p0, p1, p2 = map(float, point)
        n_links = len(self.chain.links) if frame is None else frame
        m = len(joints)
        jac = [0.0] * (3 * m)  # row-major
        for i, k, c in self.chain._jacobian_terms(joints):
            if i >= n_links:
                break
            z0, z1, z2, o0, o1, o2 = self.frame_axes[i][6:]
            r0, r1, r2 = p0 - o0, p1 - o1, p2 - o2
            jac[k] += c * (z1 * r2 - z2 * r1)  # c_ij · z_i × (p − o_i)
            jac[m + k] += c * (z2 * r0 - z0 * r2)
            jac[2 * m + k] += c * (z0 * r1 - z1 * r0)
        return np.array(jac).reshape(3, m)
