"""The public controller API: a user's class loaded by MODULE:CLASS, a Command alone answered
with the shell's own Belief, a failing controller that sends nothing and does not stop the
loop (components/control/controller.py, loop.py, node.py).

The loop is driven as ``run`` drives it (``_due_inputs``, then ``_step``) on states fed as the
bus callbacks would; what it publishes is kept by a bus that only records.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from components.control.controller import Command, controller_problem
from components.control.loop import ControlLoop
from components.control.node import SpecError, default_name, load_controller
from components.rerun.plan import PlanError
from deploy.rerun import entry_command
from examples.gaze import CentreObject
from examples.reach import ResolvedRateReach
from protocols.codec import ProtocolError
from protocols.joints import PARTS
from protocols.messages import Belief, JointCommand, JointState
from protocols.rpc import Request

ROOT = Path(__file__).resolve().parent.parent


class Published:
    """The bus a loop publishes on: (key, message) in order."""

    robot = "icubSim"

    def __init__(self) -> None:
        self.messages: list[tuple[str, object]] = []

    def publish(self, key: str, message: object) -> None:
        self.messages.append((key, message))


class Elbow:
    """Velocity on the elbow that fails on the ticks asked for."""

    parts = ("torso", "right_arm")
    period = 0.02

    def __init__(self, failing_at: tuple[int, ...] = ()) -> None:
        self.failing_at = failing_at
        self.updates = 0

    def reset(self, t: float, encoders: dict[str, float]) -> None:
        pass

    def update(self, inputs) -> Command:
        self.updates += 1
        if self.updates in self.failing_at:
            raise ZeroDivisionError("a user's bug")
        return Command("velocity", ("right_arm/elbow",), np.array([0.1]))


def run_ticks(controller, n: int) -> tuple[ControlLoop, Published]:
    bus = Published()
    loop = ControlLoop(bus, controller, "mine")
    for k in range(2 * n):  # states at 100 Hz, ticks at 50
        t = round(0.01 * k, 6)
        for part in controller.parts:
            names = list(PARTS[part])
            position = [0.5 if n == "elbow" else 0.0 for n in names]
            loop._on_state(part, JointState(t, 0, names, position, [0.0] * len(names)))
        inputs = loop._due_inputs()
        if inputs is not None:
            loop._step(inputs)
    return loop, bus


def test_a_command_alone_goes_out_with_a_belief_of_the_commanded_joints_at_the_encoders():
    _, bus = run_ticks(Elbow(), 3)
    assert [key for key, _ in bus.messages] == [
        "icubSim/right_arm/command/mine",
        "controllers/mine/belief",
    ] * 3
    command, belief = bus.messages[0][1], bus.messages[1][1]
    assert isinstance(command, JointCommand) and isinstance(belief, Belief)
    assert (command.source, command.names, command.values) == ("mine", ["elbow"], [0.1])
    assert (belief.space, belief.joints, belief.encoders, belief.mu) == (
        "joint",
        ["right_arm/elbow"],
        [0.5],
        [0.5],
    )
    assert belief.action == [0.1] and belief.seq == command.seq == 1
    assert [m.seq for _, m in bus.messages[1::2]] == [1, 2, 3]


def test_a_controller_that_raises_sends_nothing_that_tick_and_the_loop_goes_on(caplog):
    loop, bus = run_ticks(Elbow(failing_at=(2, 3)), 5)
    beliefs = [m for key, m in bus.messages if key.endswith("/belief")]
    assert len(beliefs) == 3 and [b.seq for b in beliefs] == [1, 2, 3]
    assert (loop.ticks, loop.failures) == (3, 2)
    # The traceback is logged once (the second failure within the second is counted).
    logged = [r for r in caplog.records if "controller update failed" in r.getMessage()]
    assert len(logged) == 1 and "ZeroDivisionError: a user's bug" in caplog.text


def test_a_controller_that_returns_no_command_is_a_failure_not_a_crash():
    controller = Elbow()
    controller.update = lambda inputs: [0.1]
    loop, bus = run_ticks(controller, 2)
    assert bus.messages == [] and loop.failures == 2


def test_a_command_to_joints_outside_the_parts_is_a_failure_and_nothing_goes_out(caplog):
    controller = Elbow()
    controller.update = lambda inputs: Command("velocity", ("head/neck_yaw",), np.array([0.1]))
    loop, bus = run_ticks(controller, 2)
    assert bus.messages == [] and loop.failures == 2
    assert "joints outside the controller's parts: ['head/neck_yaw']" in caplog.text


def test_the_reach_examples_gain_is_a_runtime_parameter_it_uses_from_the_next_tick():
    reach = ResolvedRateReach()
    loop = ControlLoop(Published(), reach, "reach")
    reply = loop.parameters.handle(Request("set", {"name": "gain", "value": 4.0}))
    assert (reply["previous"], reply["value"]) == (2.0, 4.0) and reach.gain == 2.0
    assert [c.value for c in loop.parameters.apply_due(0.02)] == [4.0] and reach.gain == 4.0
    with pytest.raises(ProtocolError, match=r"gain must be > 0 and ≤ 10"):
        loop.parameters.handle(Request("set", {"name": "gain", "value": 0.0}))


def test_the_examples_are_controllers():
    for example in (ResolvedRateReach(), CentreObject()):
        assert controller_problem(example) is None


@pytest.mark.parametrize(
    ("spec", "problem"),
    [
        ("examples.reach", "is not MODULE:CLASS"),
        ("no_such_module:X", "cannot import 'no_such_module': ModuleNotFoundError"),
        ("examples.reach:Missing", "examples.reach has nothing named 'Missing'"),
        ("examples.reach:JOINTS", "has a tuple named 'JOINTS', not a class"),
        ("tests.test_control_api:Published", "is not a controller: its `parts` must be"),
    ],
)
def test_a_spec_that_names_no_controller_is_refused_naming_why(spec, problem):
    with pytest.raises(SpecError, match=problem.replace("(", r"\(").replace(")", r"\)")):
        load_controller(spec)


def test_parts_given_build_the_class_with_them_and_a_class_without_them_is_told():
    class WithParts(Elbow):
        def __init__(self, parts: tuple[str, ...]) -> None:
            super().__init__()
            self.parts = parts

    sys.modules[__name__].WithParts = WithParts
    try:
        assert load_controller(f"{__name__}:WithParts", ["torso", "left_arm"]).parts == (
            "torso",
            "left_arm",
        )
    finally:
        del sys.modules[__name__].WithParts
    with pytest.raises(SpecError, match="takes no `parts` argument"):
        load_controller("examples.reach:ResolvedRateReach", ["torso"])
    assert default_name("examples.reach:ResolvedRateReach") == "resolved_rate_reach"


def test_aicub_control_refuses_a_bad_spec_in_one_line_before_it_opens_the_bus(tmp_path):
    (tmp_path / "broken.py").write_text("import nothing_by_this_name\n")
    (tmp_path / "notone.py").write_text(
        textwrap.dedent(
            """
            class Thing:
                parts = ("torso",)
                period = -1.0
            """
        )
    )
    for spec, problem in (
        ("broken:C", "cannot import 'broken': ModuleNotFoundError"),
        (
            "notone:Thing",
            "notone:Thing is not a controller: its `period` must be a positive number",
        ),
    ):
        done = subprocess.run(
            [sys.executable, "-m", "deploy.cli", "control", spec, "--connect", "tcp/127.0.0.1:9"],
            cwd=tmp_path,  # a module next to where the command runs is found
            capture_output=True,
            text=True,
            timeout=60,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
        assert done.returncode == 2
        assert done.stdout == "" and done.stderr.count("\n") == 1, done.stderr
        assert done.stderr.startswith("aicub control: ") and problem in done.stderr


def test_a_rerun_takes_a_controller_class_from_its_deployment_entry():
    reach = {"name": "reach", "controller": "examples.reach:ResolvedRateReach", "args": ["-v"]}
    assert entry_command(reach) == ["control", "examples.reach:ResolvedRateReach", "-v"]
    head = {"name": "head", "command": "head", "args": ["--name", "{name}"]}
    assert entry_command(head) == ["head", "--name", "head"]
    with pytest.raises(PlanError, match="tool is a program of its own: give its command after"):
        entry_command({"name": "tool", "command": ["tool"]})
