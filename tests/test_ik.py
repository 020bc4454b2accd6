"""The IK baseline: the solver on the nominal model, the open-loop controller on a numpy plant."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from components.active_inference import params
from components.active_inference.params import model_joint_limits
from components.arm import node
from components.control.controller import Inputs
from components.ik.controller import InverseKinematicsArm
from components.ik.solver import IkSolver
from kinematics import RIGHT_MARKER_OFFSET, nominal_model
from protocols.messages import EyeDetection, Observation, Target
from support.plant import KinematicPlant, run_closed_loop

D = np.radians
SEED_POSE = {
    "torso/torso_yaw": D(-10.49),
    "right_arm/shoulder_pitch": D(-25.0),
    "right_arm/shoulder_roll": D(22.14),
    "right_arm/shoulder_yaw": D(5.40),
    "right_arm/elbow": D(55.48),
    "right_arm/wrist_prosup": D(45.0),
}
JOINTS = ("torso/torso_yaw", "right_arm/shoulder_roll", "right_arm/shoulder_yaw", "right_arm/elbow")
#: The seed's soft limits of those joints (deg).
LOWER, UPPER = D([-50.0, 10.0, -30.0, 15.0]), D([45.0, 150.0, 70.0, 100.0])
NOMINAL = nominal_model()
#: The eight vertices of the paper's prism (root frame, m).
PRISM = [np.array(v) for v in itertools.product([-0.325, -0.400], [0.0, 0.10], [0.05, 0.20])]


def solver(joints=JOINTS, lower=LOWER, upper=UPPER) -> IkSolver:
    return IkSolver("right", joints, lower, upper)


@pytest.mark.parametrize("vertex", PRISM, ids=lambda v: ",".join(f"{x:g}" for x in v))
def test_solver_reaches_every_prism_vertex_within_limits(vertex):
    solution = solver().solve(vertex, SEED_POSE)
    q = dict(SEED_POSE) | solution.as_dict()
    assert np.linalg.norm(NOMINAL.marker_position("right", q) - vertex) < 1e-4
    assert solution.residual < 1e-4
    assert np.all(solution.q >= LOWER) and np.all(solution.q <= UPPER)


def test_solver_with_more_joints_and_an_unreachable_target():
    joints = (*JOINTS, "right_arm/shoulder_pitch")
    more = solver(joints, np.append(LOWER, D(-95.5)), np.append(UPPER, D(5.0)))
    assert more.solve([-0.42, 0.05, 0.25], SEED_POSE).residual < 1e-4
    # Out of reach: the closest point, at about the distance the arm falls short.
    far = solver().solve([-0.70, 0.10, 0.10], SEED_POSE)
    assert 0.2 < far.residual < 0.45


def ik(duration=4.0) -> InverseKinematicsArm:
    return InverseKinematicsArm("ik", "right", solver(), duration)


def plant(body=NOMINAL) -> KinematicPlant:
    return KinematicPlant(body, dict(SEED_POSE), model_joint_limits(NOMINAL), field_of_view=False)


@pytest.mark.parametrize("vertex", PRISM[::3], ids=lambda v: ",".join(f"{x:g}" for x in v))
def test_controller_reaches_the_target_in_the_set_duration(vertex):
    robot = plant()
    target = Target(t=0.0, seq=1, space="3d", position=list(vertex))
    trace = run_closed_loop(ik(duration=4.0), robot, 6.0, target=target)
    errors = np.array([np.linalg.norm(h - vertex) for h in trace.hand])
    assert errors[-1] < 2e-3
    arrival = trace.t[int(np.argmax(errors < 2e-3))]
    assert 3.5 < arrival < 4.5  # every joint arrives together, after the set duration
    commands = [o.command for o in trace.outputs]
    assert all(c.mode == "position" for c in commands)
    np.testing.assert_allclose(commands[-1].values, trace.outputs[-1].belief.mu)


def test_a_targets_own_duration_sets_the_move_time():
    """The prism experiment matches each IK move to active inference's time to reach."""
    vertex = PRISM[0]
    robot = plant()
    target = Target(t=0.0, seq=1, space="3d", position=list(vertex), duration=2.0)
    trace = run_closed_loop(ik(duration=6.0), robot, 4.0, target=target)
    errors = np.array([np.linalg.norm(h - vertex) for h in trace.hand])
    arrival = trace.t[int(np.argmax(errors < 2e-3))]
    assert 1.6 < arrival < 2.4, arrival


def test_open_loop_keeps_the_model_error():
    """With a moved marker the IK arm arrives where the model says, off by the model error."""
    vertex = PRISM[0]
    moved = NOMINAL.with_marker_offset("right", np.add(RIGHT_MARKER_OFFSET, [0.01, 0.01, -0.01]))
    robot = plant(moved)
    run_closed_loop(
        ik(), robot, 6.0, target=Target(t=0.0, seq=1, space="3d", position=list(vertex))
    )
    believed = NOMINAL.marker_position("right", robot.q)
    assert np.linalg.norm(believed - vertex) < 2e-3
    assert np.linalg.norm(robot.hand("right") - vertex) > 0.015


def test_with_no_target_it_reaches_for_the_seen_object_and_a_target_takes_precedence():
    seen = PRISM[0]
    trace = run_closed_loop(ik(), plant(), 6.0, object_point=list(seen))
    assert np.linalg.norm(trace.hand[-1] - seen) < 2e-3
    np.testing.assert_allclose(trace.outputs[-1].belief.attractor, seen)

    target = Target(t=0.0, seq=1, space="3d", position=list(PRISM[5]))
    trace = run_closed_loop(ik(), plant(), 6.0, object_point=list(seen), target=target)
    assert np.linalg.norm(trace.hand[-1] - PRISM[5]) < 2e-3
    assert all(o.belief.attractor == target.position for o in trace.outputs)


def observed(point) -> Observation:
    eye = EyeDetection(True, 160.0, 120.0, 5.0)
    return Observation(t=0.0, seq=1, left=eye, right=eye, xyz=list(point))


def test_a_jittering_object_is_not_replanned_but_every_new_target_is():
    ctl = ik()
    robot = plant()
    ctl.reset(0.0, robot.q)
    ctl.update(Inputs(t=0.0, encoders=dict(robot.q), object=observed(PRISM[1])))
    solved = ctl.solution
    # The stereo object jitters by a millimetre or so: the same object, not solved again.
    ctl.update(Inputs(t=0.02, encoders=dict(robot.q), object=observed(PRISM[1] + 0.001)))
    assert ctl.solution is solved
    ctl.update(Inputs(t=0.04, encoders=dict(robot.q), object=observed(PRISM[2])))
    assert ctl.solution is not solved

    # Targets are meant exactly: one 3 mm from the last is a new one.
    first = PRISM[1]
    second = first + np.array([0.0, 0.003, 0.0])
    for t, point in ((0.06, first), (0.08, first), (0.10, second)):
        target = Target(t=t, seq=1, space="3d", position=list(point))
        before = ctl.solution
        ctl.update(Inputs(t=t, encoders=dict(robot.q), target=target))
        assert (ctl.solution is before) == (t == 0.08)  # the same target is not solved again
        q = dict(robot.q) | ctl.solution.as_dict()
        assert np.linalg.norm(NOMINAL.marker_position("right", q) - point) < 1e-4


def test_limits_come_from_the_active_inference_parameters():
    arm = params.load("arm")
    limits = arm.step_limits(model_joint_limits(NOMINAL))
    np.testing.assert_allclose(limits.mu_min, LOWER)
    np.testing.assert_allclose(limits.mu_max, UPPER)


def test_ik_joints_on_the_command_line_are_checked_by_name():
    def ik_joints(text: str):
        args = node.build_parser().parse_args(["--controller", "ik", "--ik-joints", text])
        return node.load_params(args)

    with pytest.raises(params.ParamsError, match=r"--ik-joints: unknown joint\(s\) 'bogus' \("):
        ik_joints("torso_yaw,bogus")
    assert ik_joints("torso_yaw, shoulder_pitch,elbow").joint_ids("right") == (
        "torso/torso_yaw",
        "right_arm/shoulder_pitch",
        "right_arm/elbow",
    )
