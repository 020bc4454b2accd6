"""Experiment 2 of the seed paper: reaching pixel targets with noisy encoders.

As experiment 1 (:mod:`experiments.poc2d`) with both sensors, under Gaussian noise of
σ = 0°, 10°, 20°, 40° on every published encoder (the robot server's
``--encoder-noise-deg``), one deployment per level. Reported per level: the success rate,
the time to reach, and the oscillation measures (swings of the approach, jitter of the hand,
path length against the straight line). ``--sigma-p`` adds conditions with other encoder
variances Σ_p (rad²): the paper found that with Σ_p < 0.5 the task failed under high noise.
``--learn-precisions`` runs every condition with the variances learned online
(``learn_precisions``, :mod:`components.active_inference.precisions`), Σ_p started from 0.1
unless ``--sigma-p`` says otherwise: how far learning recovers what a small Σ_p loses.

The paper: σ = 0° and 10° nearly equal (0° slightly faster), 40° oscillates and is delayed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from experiments import reach2d
from experiments.common import Options

NAME = "noise"
DEFAULT_NOISE_DEG = (0.0, 10.0, 20.0, 40.0)
#: Σ_p (rad²) learning starts from with ``--learn-precisions``: the value that fails at 40°.
LEARNED_START_SIGMA_P = 0.1
PAPER = (
    "paper (real iCub): σ 0° and 10° nearly equal (0° slightly faster); 40° oscillates and "
    "is delayed; with Σ_p < 0.5 the task failed under high noise"
)


@dataclass
class NoiseOptions(reach2d.Reach2dOptions):
    noise_deg: list[float] = field(default_factory=lambda: list(DEFAULT_NOISE_DEG))
    sigma_p: list[float | None] = field(default_factory=lambda: [None])
    learn_precisions: bool = False

    @classmethod
    def parse(cls, argv: list[str] | None) -> NoiseOptions:
        parser = Options.parser(NAME, __doc__, discrepancy="real-robot")
        reach2d.Reach2dOptions.add_reach_arguments(parser)
        parser.add_argument(
            "--noise-deg",
            default=",".join(f"{x:g}" for x in DEFAULT_NOISE_DEG),
            help="encoder noise levels σ (deg), comma-separated (default 0,10,20,40)",
        )
        parser.add_argument(
            "--sigma-p",
            help="encoder variances Σ_p (rad²) to run each level with, comma-separated "
            "(default: the controller's own)",
        )
        parser.add_argument(
            "--learn-precisions",
            action="store_true",
            help="learn the variances online (Σ_p from 0.1 unless --sigma-p is given)",
        )
        args = parser.parse_args(argv)
        opts = cls(**vars(Options.from_args(args)))
        opts.set_reach_arguments(args)
        opts.noise_deg = _numbers(args.noise_deg, "--noise-deg", minimum=0.0)
        opts.learn_precisions = args.learn_precisions
        if args.sigma_p:
            opts.sigma_p = list(_numbers(args.sigma_p, "--sigma-p", minimum=None))
        elif args.learn_precisions:
            opts.sigma_p = [LEARNED_START_SIGMA_P]
        return opts


def _numbers(text: str, flag: str, minimum: float | None) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"{flag} {text!r}: expected comma-separated numbers") from None
    if not values:
        raise SystemExit(f"{flag}: no values")
    if minimum is None and any(v <= 0 for v in values):
        raise SystemExit(f"{flag} {text!r}: variances must be positive")
    if minimum is not None and any(v < minimum for v in values):
        raise SystemExit(f"{flag} {text!r}: must not be below {minimum}")
    return values


def conditions(opts: NoiseOptions) -> list[reach2d.Condition]:
    out = []
    for sigma_p in opts.sigma_p:
        for noise in opts.noise_deg:
            name = f"noise {noise:g}°" + ("" if sigma_p is None else f" Σp {sigma_p:g}")
            flags = () if sigma_p is None else (f"sigma_p={sigma_p}",)
            if opts.learn_precisions:
                name += " learned"
                flags = (*flags, "learn_precisions=true")
            out.append(reach2d.Condition(name, flags, noise))
    return out


def summarize(record: Path | list[Path]) -> dict[str, Any]:
    """The results from the records alone (one folder per noise level)."""
    return reach2d.summarize_conditions(record, NAME)[0]


def report(results: dict[str, Any]) -> str:
    return reach2d.report(results, PAPER)


def run(opts: NoiseOptions) -> list[dict[str, Any]]:
    return reach2d.run(opts, NAME, conditions(opts), "Experiment 2: averaged paths per noise σ")
