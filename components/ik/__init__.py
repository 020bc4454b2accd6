"""The inverse kinematics baseline: a constrained solver on the nominal model and its controller."""
