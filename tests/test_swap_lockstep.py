"""A swap on a tick: in lockstep the arm changes controller between two ticks, at the same
sim time in every run, judged from the robot's log of the commands it obeyed."""

from __future__ import annotations

import itertools

import pytest

from deploy.harness import ComponentSpec, start_deployment
from protocols.lockstep import clock_call
from support.handover import part_info

pytestmark = pytest.mark.slow

PERIOD = 0.020  # s: the controllers' period
COMMAND_LATENCY = 0.013  # s: the robot server's default
ARM_PARTS = ["torso", "right_arm"]


def arm(name: str, controller: str, **fields: object) -> ComponentSpec:
    args = ["--arm", "right", "--controller", controller, "--name", "{name}"]
    return ComponentSpec(name, "arm", args, controls=ARM_PARTS, controller=controller, **fields)


COMPONENTS = [
    ComponentSpec("sim", "sim", ["--rtf", "max"], settings={"clock": "lockstep"}),
    ComponentSpec("vision", "vision"),
    arm("arm_ai", "active-inference"),
    arm("arm_ik", "ik", autostart=False),
]


def swap_once(folder) -> tuple[dict, float]:
    """Run the deployment, pause at ~1 s of sim time, swap, step on; the arm's log and the
    sim time the swap started at."""
    d = start_deployment(folder, "swap", COMPONENTS, defaults={"start_timeout_s": 90})
    try:
        d.wait_up(180)
        bus = d.bus()
        clock_call(bus, "pause")
        at = clock_call(bus, "status")["t"]
        swapped = d.cli("swap", "right_arm", "ik")
        assert swapped.returncode == 0, swapped.stdout + swapped.stderr
        assert clock_call(bus, "status")["paused"]  # paused it stays, as the swap found it
        ps = d.cli("ps").stdout
        assert "clock lockstep (paused)" in ps and "participants" in ps and "arm_ik" in ps
        clock_call(bus, "step", seconds=0.2, wait=True, timeout=60.0)
        return {p: part_info(d, p) for p in ARM_PARTS}, at
    finally:
        d.close()


def test_the_new_controller_is_obeyed_from_its_first_tick_and_the_old_one_never_after(
    tmp_path,
):
    infos, at = swap_once(tmp_path)
    for part in ARM_PARTS:
        log = [(t, source) for t, source in infos[part]["obeyed_log"] if t > at - 0.5]
        sources = [s for _, s in log]
        first_new = sources.index("arm_ik")
        assert set(sources[:first_new]) == {"arm_ai"}
        assert set(sources[first_new:]) == {"arm_ik"}  # the old one never again
        times = [t for t, _ in log]
        old_last, new_first = times[first_new - 1], times[first_new]
        # No missed tick: the new one's first command comes within one period of the old
        # one's last, and each obeyed command is a tick's, applied the latency after it.
        assert 0 < new_first - old_last <= PERIOD + 1e-9
        for t in times:
            tick = t - COMMAND_LATENCY
            assert abs(tick * 100 - round(tick * 100)) < 1e-6  # on the 10 ms state grid
        assert all(b - a <= PERIOD + 1e-9 for a, b in itertools.pairwise(times))
