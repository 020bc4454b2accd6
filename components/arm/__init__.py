"""Arm controllers (active inference, inverse kinematics) and the process shell that runs them."""
