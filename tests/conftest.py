from __future__ import annotations

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture
def stack(tmp_path):
    from tests.processes import Stack

    s = Stack(tmp_path)
    try:
        yield s
    finally:
        s.close()
