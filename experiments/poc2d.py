"""Experiment 1 of the seed paper: sensory fusion in 2-D, reaching pixel targets.

The right arm reaches 4 static locations of the left image 10 times each, with the torso
locked and monocular vision, under three sensor modalities: ``vision`` (the visual term
alone, ``use_encoders=false``), ``encoders`` (the proprioceptive term alone,
``use_vision=false``: the arm is driven by the forward model of the believed joints, blind to
where the hand really is) and ``both``. A location is reached when the seen hand is inside a
5-pixel disk around it. The simulated body differs from the controller's model
(``--discrepancy``, default ``real-robot``), as the paper's robot differed from its
calibrated model, so that the encoders alone carry the model's error. One deployment per
modality; see :mod:`experiments.reach2d` for the trials and the figures computed.

The paper: vision alone reaches all locations but not by the best path, encoders alone fail
some, both reach all by the shortest path.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from experiments import reach2d
from experiments.common import Options

NAME = "poc2d"
MODALITIES: dict[str, tuple[str, ...]] = {
    "vision": ("use_encoders=false",),
    "encoders": ("use_vision=false",),
    "both": (),
}
PAPER = (
    "paper (real iCub, 4 targets × 10): vision reaches all but not by the optimal path, "
    "encoders alone fail some, both reach all by the shortest path"
)


@dataclass
class Poc2dOptions(reach2d.Reach2dOptions):
    modalities: list[str] = field(default_factory=lambda: list(MODALITIES))

    @classmethod
    def parse(cls, argv: list[str] | None) -> Poc2dOptions:
        parser = Options.parser(NAME, __doc__, discrepancy="real-robot")
        reach2d.Reach2dOptions.add_reach_arguments(parser)
        parser.add_argument(
            "--modalities",
            default=",".join(MODALITIES),
            help=f"comma-separated subset of {', '.join(MODALITIES)} (default all)",
        )
        args = parser.parse_args(argv)
        opts = cls(**vars(Options.from_args(args)))
        opts.set_reach_arguments(args)
        opts.modalities = [m.strip() for m in args.modalities.split(",") if m.strip()]
        unknown = [m for m in opts.modalities if m not in MODALITIES]
        if unknown or not opts.modalities:
            raise SystemExit(f"--modalities: expected some of {', '.join(MODALITIES)}")
        return opts


def conditions(opts: Poc2dOptions) -> list[reach2d.Condition]:
    return [reach2d.Condition(m, MODALITIES[m]) for m in opts.modalities]


def summarize(record: Path | list[Path]) -> dict[str, Any]:
    """The results from the records alone (one folder per modality)."""
    return reach2d.summarize_conditions(record, NAME)[0]


def report(results: dict[str, Any]) -> str:
    return reach2d.report(results, PAPER)


def run(opts: Poc2dOptions) -> list[dict[str, Any]]:
    return reach2d.run(opts, NAME, conditions(opts), "Experiment 1: averaged paths per modality")
