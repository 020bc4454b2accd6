"""The arbiter (deploy.arbiter) without processes or a router: which component claims which
part, and the swaps it refuses before starting anything."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import msgpack
import pytest

from deploy.arbiter import Arbiter
from deploy.deployment import Component, RestartPolicy
from deploy.units import Unit
from protocols import keys
from protocols.rpc import RpcError


class FakeProcesses:
    """The supervisor's side of the arbiter: units that are running, nothing started."""

    def __init__(self, *components: Component) -> None:
        self.units = {
            c.name: Unit(c.name, RestartPolicy(), 1.0, spec=c, state="running") for c in components
        }
        self.started: list[str] = []

    def start(self, unit: Unit) -> None:
        self.started.append(unit.name)

    def stop(self, unit: Unit) -> None:
        unit.state = "stopped"

    def wait_until(self, done: Callable[[], bool], timeout: float) -> bool:
        return done()

    def call_soon(self, job: Callable[[], None]) -> None:
        job()


class FakeBus:
    """Answers every set_active_source, or refuses them all while the robot is ``down``."""

    def __init__(self) -> None:
        self.down = False
        self.sources: dict[str, str] = {}

    def call(self, key: str, payload: bytes, timeout: float = 2.0) -> dict[str, Any]:
        if self.down:
            raise RpcError(f"{key}: no reply within {timeout} s")
        request = msgpack.unpackb(payload)
        assert request["op"] == "set_active_source"
        self.sources[key] = request["source"]
        return {"ok": True, "active_source": request["source"]}


ARM = Component("arm", "arm", controls=("torso", "right_arm"), controller="active-inference")
IK = Component("ik", "arm", controls=("torso", "right_arm"), controller="ik", autostart=False)
HEAD = Component("head", "head", controls=("head",))


def arbiter(*components: Component) -> tuple[Arbiter, FakeProcesses, FakeBus]:
    processes = FakeProcesses(*components)
    arbiter = Arbiter(processes, "reach", "icubSim")
    bus = FakeBus()
    arbiter.bus = bus  # type: ignore[assignment]
    return arbiter, processes, bus


def test_the_first_component_started_for_a_part_claims_it_on_the_robot():
    a, processes, bus = arbiter(ARM, IK, HEAD)
    a.started(processes.units["arm"])
    a.started(processes.units["ik"])  # a standby started by hand takes nothing already held
    a.started(processes.units["head"])
    assert a.in_charge == {"torso": "arm", "right_arm": "arm", "head": "head"}
    assert bus.sources == {
        keys.part_rpc("icubSim", "torso"): "arm",
        keys.part_rpc("icubSim", "right_arm"): "arm",
        keys.part_rpc("icubSim", "head"): "head",
    }
    assert a.parts_of("arm") == ["torso", "right_arm"] and a.parts_of("ik") == []
    assert not a.pending_claims


def test_a_claim_the_robot_cannot_take_yet_is_retried_until_it_can():
    a, processes, bus = arbiter(ARM)
    bus.down = True
    a.started(processes.units["arm"])
    assert set(a.pending_claims) == {"torso", "right_arm"}
    bus.down = False
    a.retry_claims_due(now=time.monotonic() + 1.0)  # past the half-second pause
    assert not a.pending_claims and set(bus.sources.values()) == {"arm"}


@pytest.mark.parametrize(
    ("part", "kind", "problem"),
    [
        ("right_arm", "mpc", "no controller 'mpc' for right_arm (this deployment has: "),
        ("right_arm", "active-inference", "arm is already in charge of right_arm"),
        ("head", "arm", "no controller 'arm' for head (this deployment has: ['head'])"),
    ],
)
def test_swaps_that_cannot_work_are_refused_before_anything_starts(part, kind, problem):
    a, processes, _bus = arbiter(ARM, IK, HEAD)
    for name in ("arm", "head"):
        a.started(processes.units[name])
    with pytest.raises(RpcError) as refused:
        a.swap(part, kind)
    assert problem in str(refused.value)
    assert processes.started == []


def test_a_swap_that_would_leave_a_part_without_a_controller_is_refused():
    wrist = Component("wrist", "arm", controls=("right_arm",), controller="wrist")
    a, processes, _bus = arbiter(ARM, wrist)
    a.started(processes.units["arm"])
    with pytest.raises(RpcError, match=r"wrist does not command \['torso'\]: arm would leave"):
        a.swap("right_arm", "wrist")
    assert processes.started == [] and a.in_charge["torso"] == "arm"
