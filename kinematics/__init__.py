"""The iCub's nominal body model: DH chains, forward kinematics, Jacobians and cameras.

Pure (numpy, and Python floats for the per-tick frames), no I/O. The simulator builds its
MuJoCo model from these tables (perturbed when a discrepancy is configured); the vision
service and the controllers compute with the nominal tables. Joints are named
``"<part>/<joint>"`` (e.g. ``"right_arm/elbow"``), parts and joint order as the iCub motor
boards (see :mod:`protocols.joints`).
"""

from kinematics.camera import PinholeCamera, project, projection_jacobian
from kinematics.chain import Chain, ChainPose
from kinematics.dh import H0, DHLink, dh_transform
from kinematics.icub import (
    LEFT_MARKER_OFFSET,
    RIGHT_MARKER_OFFSET,
    ICubModel,
    nominal_model,
)

__all__ = [
    "H0",
    "LEFT_MARKER_OFFSET",
    "RIGHT_MARKER_OFFSET",
    "Chain",
    "ChainPose",
    "DHLink",
    "ICubModel",
    "PinholeCamera",
    "dh_transform",
    "nominal_model",
    "project",
    "projection_jacobian",
]
