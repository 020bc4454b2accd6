"""The wire contract: key expressions, message types with strict validation, rpc, the bus."""

from protocols.codec import Message, ProtocolError
from protocols.messages import (
    MESSAGE_TYPES,
    Belief,
    ExperimentEvent,
    EyeDetection,
    Image,
    JointCommand,
    JointState,
    Observation,
    ParameterChange,
    Target,
    Touch,
    WorldTruth,
)

__all__ = [
    "MESSAGE_TYPES",
    "Belief",
    "ExperimentEvent",
    "EyeDetection",
    "Image",
    "JointCommand",
    "JointState",
    "Message",
    "Observation",
    "ParameterChange",
    "ProtocolError",
    "Target",
    "Touch",
    "WorldTruth",
]
