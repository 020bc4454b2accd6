"""``aicub head``: the active inference head controller process.

Reads ``<robot>/head/state``, ``<robot>/torso/state`` and ``vision/object`` (or, with
``--track hand``, the right hand marker ``vision/hand``); every period T
of simulation time publishes velocities of neck_pitch, neck_yaw and eyes_tilt on
``<robot>/head/command/<name>`` (``source`` = the name) and a Belief on
``controllers/<name>/belief``.
Parameters: the ``[head]`` table of ``components/active_inference/defaults.toml``, a file
(``--params``) and ``--set KEY=VALUE`` overrides.
"""

from __future__ import annotations

import argparse

from components.active_inference import params as params_module
from components.active_inference.params import ParamsError
from components.control.loop import run_controller
from components.head.controller import ActiveInferenceHead
from protocols import keys
from protocols.bus import BusOptions
from protocols.lockstep import add_clock_argument

#: ``--track`` choices → the observation key the head centres.
TRACKED = {
    "object": keys.VISION_OBJECT,
    "hand": keys.VISION_HAND,
    "hand_left": keys.VISION_HAND_LEFT,
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="aicub head", description=__doc__.split("\n\n")[0])
    parser.add_argument("--name", default="head", help="component and source name (head)")
    parser.add_argument(
        "--track",
        choices=sorted(TRACKED),
        default="object",
        help="what to keep at the image centre (default object)",
    )
    params_module.add_arguments(parser, "attractor_gain=1")
    add_clock_argument(parser)
    BusOptions.add_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        params = params_module.load("head", args.params, args.overrides)
        controller = ActiveInferenceHead(args.name, params)
    except (ParamsError, ValueError) as exc:
        parser.error(str(exc))
    return run_controller(
        args.name,
        BusOptions.from_args(args),
        controller,
        f"head controller, joints {', '.join(controller.joints)}",
        lockstep=args.clock == "lockstep",
        object_key=TRACKED[args.track],
    )
