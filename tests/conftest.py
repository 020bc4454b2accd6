from __future__ import annotations

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


def pytest_collection_modifyitems(items):
    """Multi-process tests measure rates and delays of real processes, which a machine
    shared with other jobs can starve for seconds: each gets one retry after a pause. A
    broken feature fails twice; the retry is reported by pytest as a rerun."""
    for item in items:
        if item.get_closest_marker("slow") is not None:
            item.add_marker(pytest.mark.flaky(reruns=1, reruns_delay=5))


@pytest.fixture
def stack(tmp_path):
    from deploy.harness import RouterStack

    s = RouterStack(tmp_path)
    try:
        yield s
    finally:
        s.close()
