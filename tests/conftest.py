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


_reruns: list[tuple[str, str]] = []


def pytest_runtest_logreport(report):
    """Keep why a test was rerun (the summary names it only): a rerun has a cause to find."""
    if report.outcome == "rerun":
        _reruns.append((report.nodeid, report.longreprtext))


def pytest_terminal_summary(terminalreporter):
    for nodeid, why in _reruns:
        terminalreporter.write_sep("-", f"rerun: {nodeid}")
        terminalreporter.write_line(why[-4000:])


@pytest.fixture
def stack(tmp_path):
    from deploy.harness import RouterStack

    s = RouterStack(tmp_path)
    try:
        yield s
    finally:
        s.close()
