"""argparse ``type`` functions shared by every command line: a bad value is an argument error
naming the option and the rule, before any session or file is opened."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from protocols.bus import key_expression_problem


def number_above(low: float, inclusive: bool = False, unit: str = "") -> Callable[[str], float]:
    """A finite number > ``low`` (≥ with ``inclusive``), in ``unit`` when one is named."""
    rule = f"≥ {low:g}" if inclusive else f"> {low:g}"
    noun = f"a number of {unit}" if unit else "a number"
    subject = f"{unit} must" if unit else "must"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {noun}") from None
        if not (math.isfinite(value) and (value >= low if inclusive else value > low)):
            raise argparse.ArgumentTypeError(f"{text!r}: {subject} be finite and {rule}")
        return value

    return parse


def whole_number(text: str) -> int:
    """An integer ≥ 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be ≥ 0")
    return value


def key_expression(text: str) -> str:
    """A zenoh key expression (``icubSim/*/state``, ``vision/**``)."""
    problem = key_expression_problem(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return text
