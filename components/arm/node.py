"""``aicub arm``: an arm controller process (active inference or the IK baseline).

    aicub arm --arm right --controller active-inference --name right_arm_ai
    aicub arm --arm right --controller ik --duration 6 --name right_arm_ik

Both read ``<robot>/torso/state`` and ``<robot>/<arm>_arm/state`` (and ``head/state`` in 2-D),
the hand's marker (``vision/hand``; the left arm's ``vision/hand_left``), ``vision/object``
and ``controllers/<name>/target``, step every period T of simulation time, and publish on
``<robot>/torso/command/<name>`` and ``<robot>/<arm>_arm/command/<name>`` (``source`` = the
name) and ``controllers/<name>/belief``. The active inference controller
sends velocities and stops on palm contact (``<robot>/skin/<arm>_hand``); the IK controller
sends position moves. Parameters: ``components/active_inference/defaults.toml``, a file
(``--params``) and ``--set KEY=VALUE`` overrides; the IK controller takes its joints' limits
from the same ``limits_deg`` table, so that both controllers work in the same box.

Both arms at once are two instances, and the default belief has torso_yaw in it: two default
instances would both command torso_yaw, each undoing the other. Leave the torso out of the
second one's belief, e.g. ``aicub arm --arm left --set 'joints=["shoulder_pitch",
"shoulder_roll", "shoulder_yaw", "elbow"]'`` (as deploy/both-arms.toml and
experiments/moving.py do): it then sees the torso through its encoders, as moved by the other.
``--target X Y Z`` gives an arm its goal from the start (a Target message replaces it).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from components.active_inference import params as params_module
from components.active_inference.params import ArmParams, ParamsError, model_joint_limits
from components.arm.controller import ActiveInferenceArm
from components.control.loop import run_controller
from kinematics import nominal_model
from protocols import keys
from protocols.bus import BusOptions
from protocols.joints import PARTS
from protocols.lockstep import add_clock_argument

CONTROLLERS = ("active-inference", "ik")
#: Where vision reports each hand's marker.
HAND_KEYS = {"right": keys.VISION_HAND, "left": keys.VISION_HAND_LEFT}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="aicub arm", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--arm",
        choices=("right", "left"),
        default="right",
        help="the arm (default right); the default joints include torso_yaw, so a second "
        "instance for the other arm must leave it out (--set joints=[...]), or two "
        "controllers command the torso",
    )
    parser.add_argument("--controller", choices=CONTROLLERS, default="active-inference")
    parser.add_argument(
        "--name", help="component and source name (default <arm>_arm_ai or <arm>_arm_ik)"
    )
    params_module.add_arguments(parser, "sigma_v_3d=0.01, use_vision=false")
    parser.add_argument("--space", choices=("3d", "2d"), help="visual space (same as --set)")
    parser.add_argument(
        "--attractor",
        choices=("auto", "object", "target"),
        default="auto",
        help="ρ from vision/object, from the target key, or the target once one arrived (auto)",
    )
    parser.add_argument(
        "--target",
        type=float,
        nargs="+",
        metavar="X",
        help="active inference: the attractor ρ from the start, until a Target arrives on "
        "the target key (3-D: X Y Z m in the root frame; 2-D: U V px); implies "
        "--attractor target",
    )
    ik = parser.add_argument_group("inverse kinematics")
    ik.add_argument(
        "--duration", type=float, default=6.0, help="seconds each move lasts (default 6)"
    )
    ik.add_argument(
        "--ik-joints",
        metavar="J,J,...",
        help="joints to solve (default: the belief's joints, the 'joints' parameter)",
    )
    ik.add_argument(
        "--retarget-mm",
        type=float,
        default=5.0,
        help="a seen object that moves less than this is not solved again (default 5; "
        "a Target is, whenever it changes)",
    )
    add_clock_argument(parser)
    BusOptions.add_arguments(parser)
    return parser


def load_params(args: argparse.Namespace) -> ArmParams:
    overrides = list(args.overrides)
    if args.space is not None:
        overrides.append(f'space="{args.space}"')
    if args.controller == "ik" and args.ik_joints:
        names = [j.strip() for j in args.ik_joints.split(",")]
        known = PARTS["torso"] + PARTS[f"{args.arm}_arm"]
        unknown = [j for j in names if j not in known]
        if unknown:
            raise ParamsError(
                f"--ik-joints: unknown joint(s) {', '.join(map(repr, unknown))} "
                f"(torso and {args.arm} arm joints: {', '.join(known)})"
            )
        overrides.append(f"joints={json.dumps(names)}")  # a TOML array of strings
    params = params_module.load("arm", args.params, overrides)
    params.joint_ids(args.arm)  # names are checked here, before the bus is opened
    return params


def start_target(args: argparse.Namespace, params: ArmParams) -> np.ndarray | None:
    """``--target`` checked against the controller and its visual space (the controller
    checks it against the attractor)."""
    if args.target is None:
        return None
    if args.controller != "active-inference":
        raise ParamsError("--target: the active inference controller's option")
    size = 3 if params.space == "3d" else 2
    if len(args.target) != size or not np.all(np.isfinite(args.target)):
        raise ParamsError(f"--target: {size} finite numbers in {params.space}")
    return np.array(args.target)


def build_controller(args: argparse.Namespace, params: ArmParams, name: str):
    target = start_target(args, params)
    if args.controller == "active-inference":
        return ActiveInferenceArm(
            name, args.arm, params, attractor=args.attractor, start_target=target
        )
    if params.space != "3d":
        raise ParamsError('the IK controller works in 3-D: space must be "3d"')
    # Imported here: the solver's scipy.optimize costs an active-inference arm 0.7 s of start.
    from components.ik.controller import InverseKinematicsArm
    from components.ik.solver import IkSolver

    body = nominal_model()
    limits = params.step_limits(model_joint_limits(body))
    solver = IkSolver(args.arm, params.joint_ids(args.arm), limits.mu_min, limits.mu_max, body)
    return InverseKinematicsArm(
        name,
        args.arm,
        solver,
        args.duration,
        params.period,
        attractor=args.attractor,
        retarget=args.retarget_mm / 1000.0,
    )


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    short = "ai" if args.controller == "active-inference" else "ik"
    name = args.name or f"{args.arm}_arm_{short}"
    try:
        params = load_params(args)
        controller = build_controller(args, params, name)
    except (ParamsError, ValueError) as exc:
        parser.error(str(exc))
    if not np.isfinite(args.duration) or args.duration <= 0:
        parser.error(f"--duration {args.duration}: must be positive")
    description = (
        f"{args.controller} controller of the {args.arm} arm, {params.space}, "
        f"joints {', '.join(controller.joints)}"
    )
    return run_controller(
        name,
        BusOptions.from_args(args),
        controller,
        description,
        hand_key=HAND_KEYS[args.arm],
        object_key=keys.VISION_OBJECT,
        target_space=params.space,
        lockstep=args.clock == "lockstep",
        touch_hand=f"{args.arm}_hand" if args.controller == "active-inference" else None,
    )
