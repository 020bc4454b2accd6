"""Test and benchmark support, not part of the product: a numpy robot, synthetic bus traffic,
ground-truth renderers and probes for vision, and the fault campaign's tools.

Tests and benchmarks import it from the repository root (``pytest``, ``python -m
benchmarks.<name>``); it is not installed.
"""
