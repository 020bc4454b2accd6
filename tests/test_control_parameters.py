"""Runtime parameters (components/control/parameters.py) on the real controllers, without a bus:
what they declare, what a request may change, and at which tick a change applies."""

from __future__ import annotations

import pytest

from components.active_inference import params
from components.arm.controller import ActiveInferenceArm
from components.control.parameters import ParameterServer
from components.head.controller import ActiveInferenceHead
from components.ik.controller import InverseKinematicsArm
from components.ik.solver import IkSolver
from kinematics import nominal_model
from protocols.codec import ProtocolError
from protocols.rpc import Request
from protocols.services import PARAMS, Parameter, service_for


def arm_server() -> tuple[ActiveInferenceArm, ParameterServer]:
    arm = ActiveInferenceArm("arm", "right", params.load("arm"))
    return arm, ParameterServer(arm, "arm")


def ask(server: ParameterServer, op: str, **args):
    return PARAMS.parse_reply(op, server.handle(Request(op, args)))


def test_the_arm_declares_its_variances_gains_and_attractor_gain_with_values():
    _, server = arm_server()
    declared = {p.name: p for p in ask(server, "list").parameters}
    assert declared["sigma_p"].value == 1.0 and declared["sigma_p"].unit == "rad²"
    assert declared["sigma_v_3d"].value == 0.005 and "sigma_v_2d" not in declared  # 3-D arm
    assert declared["attractor_gain"].range_text() == "> 0"
    assert declared["action_gain.elbow"].range_text() == "≥ 0"
    head = ActiveInferenceHead("head", params.load("head"))
    head_names = set(ParameterServer(head, "head").declared())
    assert {"object_depth", "attractor_gain", "action_gain.neck_yaw"} <= head_names
    assert not any(name.startswith("sigma_v") for name in head_names)


def test_a_change_waits_for_the_next_tick_and_reaches_the_descent_and_the_model():
    arm, server = arm_server()
    reply = ask(server, "set", name="sigma_p", value=0.25)
    assert (reply.previous, reply.value, reply.after) == (1.0, 0.25, None)
    assert arm.descent.variances.proprio == 1.0  # not before a tick
    ask(server, "set", name="attractor_gain", value=3.0)
    ask(server, "set", name="action_gain.elbow", value=7.0)
    changes = server.apply_due(1.0)
    assert [(c.name, c.previous, c.value, c.t, c.seq) for c in changes] == [
        ("sigma_p", 1.0, 0.25, 1.0, 1),
        ("attractor_gain", 1.0, 3.0, 1.0, 2),
        ("action_gain.elbow", 50.0, 7.0, 1.0, 3),
    ]
    assert arm.descent.variances.proprio == 0.25 and arm.model.attractor_gain == 3.0
    assert list(arm.descent.action_gain) == [50.0, 50.0, 50.0, 7.0]
    assert ask(server, "get", name="sigma_p").parameter.value == 0.25
    assert server.apply_due(1.02) == []


def test_a_change_at_a_sim_time_applies_at_the_first_tick_at_or_after_it():
    arm, server = arm_server()
    server.apply_due(0.98)
    ask(server, "set", name="sigma_mu", value=0.5, at=1.0)
    assert ask(server, "get", name="sigma_mu").pending == [0.5]
    assert server.apply_due(0.99) == []
    (change,) = server.apply_due(1.0)
    assert change.t == 1.0 and arm.descent.variances.dynamics == 0.5
    with pytest.raises(ProtocolError, match=r"at: 0.5 s has passed \(arm's last tick was at 1 s"):
        server.handle(Request("set", {"name": "sigma_mu", "value": 1.0, "at": 0.5}))


@pytest.mark.parametrize(
    ("args", "problem"),
    [
        ({"name": "sigma_q", "value": 1.0}, "arm has no parameter 'sigma_q' (it has: sigma_p,"),
        ({"name": "sigma_p", "value": 0.0}, "sigma_p must be > 0 (rad²), got 0"),
        ({"name": "action_gain.elbow", "value": -1}, "action_gain.elbow must be ≥ 0"),
        ({"name": "action_gain.wrist_yaw", "value": 1}, "no parameter 'action_gain.wrist_yaw'"),
        ({"name": "sigma_p", "value": "big"}, "set.value: expected a number, got str"),
        ({"name": "period", "value": 0.01}, "no parameter 'period'"),
    ],
)
def test_a_bad_change_is_refused_and_changes_nothing(args, problem):
    _, server = arm_server()
    before = server.declared()
    with pytest.raises(ProtocolError) as refused:
        server.handle(Request("set", args))
    assert problem in str(refused.value)
    assert server.apply_due(1.0) == [] and server.declared() == before


def test_a_controller_without_parameters_has_none_and_refuses_any():
    body = params.load("arm")
    limits = body.step_limits(params.model_joint_limits(nominal_model()))
    solver = IkSolver("right", body.joint_ids("right"), limits.mu_min, limits.mu_max)
    server = ParameterServer(InverseKinematicsArm("ik", "right", solver, 6.0), "ik")
    assert ask(server, "list").parameters == []
    with pytest.raises(ProtocolError, match=r"ik has no parameter 'sigma_p' \(it has: none\)"):
        server.handle(Request("set", {"name": "sigma_p", "value": 1.0}))
    assert server.apply_due(0.0) == []


def test_each_rpc_key_names_its_service():
    names = {
        "icubSim/right_arm/rpc": "part rpc",
        "replay/world/rpc": "world rpc",  # a replay's remapped robot
        "icubSim/world/rpc": "world rpc",
        "icubSim/clock/rpc": "clock rpc",
        "vision/rpc": "vision/rpc",
        "supervisor/reach/rpc": "supervisor",
        "recorder/recorder/status": "recorder/<name>/status",
        "replay/replay/control": "replay/<name>/control",
        "controllers/right_arm_ai/params": "controllers/<name>/params",
        "icubSim/nose/rpc": None,
        "controllers/right_arm_ai/belief": None,
    }
    for key, service in names.items():
        found = service_for(key)
        assert (found.service if found else None) == service, key


class Refusing:
    """A controller whose own check refuses what its declared range allowed."""

    def __init__(self) -> None:
        self.gain = 1.0

    def parameters(self) -> list[Parameter]:
        return [Parameter("gain", self.gain, "1", "a gain", minimum=0.0)]

    def set_parameter(self, name: str, value: float) -> None:
        if value > 10:
            raise ValueError("too big for me")
        self.gain = value


def test_a_change_the_controller_refuses_at_its_tick_is_logged_and_skipped(caplog):
    controller = Refusing()
    server = ParameterServer(controller, "c")
    server.handle(Request("set", {"name": "gain", "value": 20.0}))
    server.handle(Request("set", {"name": "gain", "value": 2.0}))
    changes = server.apply_due(0.5)
    assert [(c.value, c.previous) for c in changes] == [(2.0, 1.0)] and controller.gain == 2.0
    assert "parameter gain: the controller refused 20" in caplog.text
