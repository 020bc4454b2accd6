"""``aicub control MODULE:CLASS``: a controller class of one's own, run as a component.

    aicub control examples.reach:ResolvedRateReach --name reach
    aicub control examples.gaze:CentreObject --name gaze --clock lockstep

``CLASS`` is a controller (:mod:`components.control.controller`: its ``parts``, ``period``,
``reset`` and ``update``) in the importable module ``MODULE`` (the current directory is
searched first, as ``python -m`` does). It is built with no arguments, or with
``parts=(...)`` when ``--parts`` is given, and runs in the same shell as the built-in
controllers (:mod:`components.control.loop`): ticks on sim time, its Belief, its liveliness
token ``aicub/alive/<name>``, swaps, the lockstep clock, bad input counted. It is fed the
states of its parts, the hand's observation (``vision/hand``, or ``vision/hand_left`` with
``--hand left``), ``vision/object``, its Targets (``controllers/<name>/target``, in
``--space``) and the palm's touch of that hand.

A ``MODULE:CLASS`` that does not import, is not there or is not a controller is refused with
one line naming what was wrong (exit code 2), before the bus is opened.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import os
import re
import sys
from collections.abc import Sequence

from components.control.controller import Controller, controller_problem
from components.control.loop import run_controller
from protocols import keys
from protocols.bus import BusOptions
from protocols.joints import PARTS
from protocols.lockstep import add_clock_argument

#: ``--hand`` → the observation key of that hand's marker.
HAND_KEYS = {"right": keys.VISION_HAND, "left": keys.VISION_HAND_LEFT}
_SPEC = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


class SpecError(ValueError):
    """A MODULE:CLASS that names no usable controller; the message says why."""


def spec_problem(spec: str) -> str | None:
    """What is wrong with the form of ``spec`` (``MODULE:CLASS``), or None."""
    if _SPEC.match(spec) is None:
        return f"{spec!r} is not MODULE:CLASS (e.g. examples.reach:ResolvedRateReach)"
    return None


def load_controller(spec: str, parts: Sequence[str] | None = None) -> Controller:
    """The controller ``MODULE:CLASS`` built (with ``parts=`` if given); raises SpecError."""
    problem = spec_problem(spec)
    if problem is not None:
        raise SpecError(problem)
    module_name, class_name = spec.split(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # a user's module may fail to import in any way
        raise SpecError(f"cannot import {module_name!r}: {type(exc).__name__}: {exc}") from None
    cls = getattr(module, class_name, None)
    if not isinstance(cls, type):
        found = "nothing" if cls is None else f"a {type(cls).__name__}"
        raise SpecError(f"{spec}: {module_name} has {found} named {class_name!r}, not a class")
    if parts is not None and "parts" not in _parameters(cls):
        raise SpecError(f"{spec} takes no `parts` argument: --parts needs __init__(self, parts)")
    try:
        controller = cls() if parts is None else cls(parts=tuple(parts))
    except Exception as exc:
        called = "()" if parts is None else f"(parts={tuple(parts)!r})"
        raise SpecError(f"{spec}{called} failed: {type(exc).__name__}: {exc}") from None
    problem = controller_problem(controller)
    if problem is not None:
        raise SpecError(f"{spec} is not a controller: {problem}")
    return controller


def _parameters(cls: type) -> tuple[str, ...]:
    """The names ``cls(...)`` takes (none known: empty)."""
    try:
        return tuple(inspect.signature(cls).parameters)
    except (TypeError, ValueError):
        return ()


def default_name(spec: str) -> str:
    """``examples.reach:ResolvedRateReach`` → ``resolved_rate_reach``."""
    class_name = spec.rpartition(":")[2]
    return re.sub(r"(?<!^)(?=[A-Z])", "_", class_name).lower()


def parts_argument(text: str) -> tuple[str, ...]:
    parts = tuple(p.strip() for p in text.split(",") if p.strip())
    unknown = [p for p in parts if p not in PARTS]
    if not parts or unknown:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected robot parts separated by commas ({', '.join(PARTS)})"
        )
    return parts


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="aicub control", description=__doc__.split("\n\n")[0])
    parser.add_argument("spec", metavar="MODULE:CLASS", help="the controller class")
    parser.add_argument(
        "--parts",
        type=parts_argument,
        metavar="PART,PART",
        help="build the class with parts=(...) (default: the class's own parts)",
    )
    parser.add_argument("--name", help="component and source name (default: CLASS in snake_case)")
    parser.add_argument(
        "--hand",
        choices=sorted(HAND_KEYS),
        default="right",
        help="whose marker is Inputs.hand and whose palm Inputs.touch (default right)",
    )
    parser.add_argument(
        "--space",
        choices=("3d", "2d"),
        default="3d",
        help="the space of the Targets it accepts (default 3d)",
    )
    add_clock_argument(parser)
    BusOptions.add_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # As `python -m`: a user's module next to where the command runs is found first.
    if os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())
    try:
        controller = load_controller(args.spec, args.parts)
    except SpecError as exc:
        print(f"aicub control: {exc}", file=sys.stderr)
        return 2
    name = args.name or default_name(args.spec)
    return run_controller(
        name,
        BusOptions.from_args(args),
        controller,
        f"{args.spec} controller of {', '.join(controller.parts)}",
        lockstep=args.clock == "lockstep",
        hand_key=HAND_KEYS[args.hand],
        object_key=keys.VISION_OBJECT,
        target_space=args.space,
        touch_hand=f"{args.hand}_hand",
    )
