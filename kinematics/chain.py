"""Serial kinematic chains: forward kinematics and analytic positional Jacobians.

A chain is T = Hbase · H_0(q) · … · H_{N-1}(q) · Hend. Frame k (k = 0…N) is the frame after
the first k links, in the root frame; joint i rotates about the z axis of frame i. For a point
p rigidly attached to frame k, the positional Jacobian column of motor joint j is

    ∂p/∂q_j = Σ_{i<k} c_ij · z_i × (p − o_i)

with z_i, o_i the axis and origin of frame i and c_ij the coupling of link i to joint j.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from kinematics.dh import H0, DHLink, rot_z


@dataclass(frozen=True)
class Chain:
    """A serial chain of DH links between a fixed base and a fixed end transform."""

    links: tuple[DHLink, ...]
    base: np.ndarray = field(default_factory=H0.copy)
    end: np.ndarray = field(default_factory=lambda: np.eye(4))

    @property
    def joints(self) -> tuple[str, ...]:
        """Motor joint ids that drive this chain, in link order, without repeats."""
        seen: dict[str, None] = {}
        for link in self.links:
            for j in link.coupling:
                seen.setdefault(j)
        return tuple(seen)

    def pose(self, q: Mapping[str, float]) -> ChainPose:
        """Every frame of the chain at motor joint angles ``q`` (rad; missing joints are 0)."""
        frames = np.empty((len(self.links) + 1, 4, 4))
        current = self.base.copy()
        frames[0] = current
        for i, link in enumerate(self.links):
            current = current @ rot_z(link.angle(q)) @ link.fixed_transform()
            frames[i + 1] = current
        return ChainPose(self, frames)


@dataclass(frozen=True)
class ChainPose:
    """A chain evaluated at one joint configuration."""

    chain: Chain
    frames: np.ndarray  # (N + 1, 4, 4) root-frame poses of DH frames 0…N

    @property
    def end(self) -> np.ndarray:
        """Root-frame pose (4×4) of the chain's end frame (frame N · Hend)."""
        return self.frames[-1] @ self.chain.end

    def point(self, local: Sequence[float], frame: int | None = None) -> np.ndarray:
        """Root-frame position (m) of a point given in frame ``frame`` (default: the end frame)."""
        pose = self.end if frame is None else self.frames[frame]
        return pose[:3, :3] @ np.asarray(local, dtype=float) + pose[:3, 3]

    def point_jacobian(
        self, point: Sequence[float], joints: Sequence[str], frame: int | None = None
    ) -> np.ndarray:
        """∂p/∂q (3 × len(joints), m/rad) of a root-frame point p rigidly attached to ``frame``.

        Joints that do not drive a link before ``frame`` get a zero column.
        """
        p = np.asarray(point, dtype=float)
        n_links = len(self.chain.links) if frame is None else frame
        column = {j: k for k, j in enumerate(joints)}
        jac = np.zeros((3, len(joints)))
        for i in range(n_links):
            z = self.frames[i, :3, 2]
            lever = np.cross(z, p - self.frames[i, :3, 3])
            for j, c in self.chain.links[i].coupling.items():
                k = column.get(j)
                if k is not None:
                    jac[:, k] += c * lever
        return jac
