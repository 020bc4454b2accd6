"""Test and benchmark support, not part of the product: a numpy robot, synthetic bus traffic,
ground-truth renderers and probes for vision, the fault campaign's tools, and the handover
figures of a controller swap.

Tests and benchmarks import it from the repository root (``pytest``, ``python -m
benchmarks.<name>``); it is not installed.
"""
