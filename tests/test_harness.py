"""The test harness's own promise: whatever fails while a stack closes, its processes end."""

from __future__ import annotations

import pytest

from deploy.harness import RouterStack

pytestmark = pytest.mark.slow


def test_a_stack_whose_session_cannot_close_still_ends_its_processes(tmp_path):
    stack = RouterStack(tmp_path)
    router = stack.procs["router"]
    bus = stack.bus()
    closes = bus.close

    def cannot_close() -> None:
        raise RuntimeError("this session cannot close")

    bus.close = cannot_close
    try:
        with pytest.raises(RuntimeError, match="cannot close"):
            stack.close()
        assert router.poll() is not None  # the router was stopped all the same
    finally:
        closes()
        if router.poll() is None:
            router.kill()
