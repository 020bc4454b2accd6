"""A user's controllers under the supervisor: a controller class (``controller =
"MODULE:CLASS"``) swapped in for the active inference arm at runtime, and a program given as
its argv (``command = [...]``) started in order on its liveliness and restarted when killed.
In lockstep, judged from the robot's log of the commands it obeyed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from dataclasses import replace

import pytest

from deploy.harness import ROOT, ComponentSpec, start_deployment, write_deployment
from protocols.lockstep import clock_call
from support.handover import part_info

pytestmark = pytest.mark.slow

ARM = ["torso", "right_arm"]
GAZE = ["{python}", "-m", "deploy.cli", "control", "examples.gaze:CentreObject"]
COMPONENTS = [
    ComponentSpec("sim", "sim", ["--rtf", "max"], settings={"clock": "lockstep"}),
    ComponentSpec("vision", "vision"),
    # A program: it takes the bus arguments the supervisor appends, and says --name itself.
    ComponentSpec("gaze", [*GAZE, "--name", "{name}", "--clock", "lockstep"], controls=["head"]),
    ComponentSpec("arm_ai", "arm", ["--controller", "active-inference"], controls=ARM),
    ComponentSpec(
        "reach",
        "control",
        controls=ARM,
        controller="examples.reach:ResolvedRateReach",
        autostart=False,
    ),
]


def test_a_users_class_is_swapped_in_and_a_program_is_supervised(tmp_path):
    d = start_deployment(tmp_path, "user", COMPONENTS, defaults={"start_timeout_s": 90})
    try:
        d.wait_up(180)
        assert d.unit("gaze")["state"] == "running"
        bus = d.bus()
        clock_call(bus, "pause")
        at = clock_call(bus, "status")["t"]
        swapped = d.cli("swap", "right_arm", "examples.reach:ResolvedRateReach")
        assert swapped.returncode == 0, swapped.stdout + swapped.stderr
        clock_call(bus, "step", seconds=0.2, wait=True, timeout=60.0)
        for part in ARM:
            sources = [s for t, s in part_info(d, part)["obeyed_log"] if t > at - 0.5]
            first = sources.index("reach")
            assert set(sources[:first]) == {"arm_ai"} and set(sources[first:]) == {"reach"}
        assert {s for _, s in part_info(d, "head")["obeyed_log"][-10:]} == {"gaze"}
        assert d.unit("arm_ai")["state"] == "stopped"

        # The program, killed, is started again and takes the head back.
        clock_call(bus, "resume")
        os.kill(d.unit("gaze")["pid"], signal.SIGKILL)
        d.wait_for(
            "gaze to restart",
            lambda s: (
                next(u for u in s["units"] if u["name"] == "gaze")["restarts"] == 1
                and "gaze" in bus.alive_components(timeout=0.5)
            ),
        )
        assert "gaze" in (d.run_dir / "logs" / "gaze.log").read_text()
    finally:
        d.close()


def test_a_class_that_cannot_run_stops_the_deployment_before_anything_starts(tmp_path):
    components = [ComponentSpec("sim", "sim"), replace(COMPONENTS[-1], controller="mybot:Pose")]
    path = write_deployment(tmp_path / "bad.toml", "bad", components)
    argv = [sys.executable, "-m", "deploy.cli", "up", str(path), "--runs-dir", str(tmp_path / "r")]
    up = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert up.returncode == 2
    assert (
        up.stderr.strip()
        .splitlines()[-1]
        .endswith(
            f"{path} [component 'reach']: field 'controller': cannot import 'mybot': "
            "ModuleNotFoundError: No module named 'mybot'"
        )
    )
    assert not (tmp_path / "r").exists()  # no run, no router, no process started
