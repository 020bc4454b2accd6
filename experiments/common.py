"""What every experiment shares: its options, its components, progress output, results files."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from components.active_inference import params
from deploy.harness import ComponentSpec
from experiments.stack import RunningStack
from protocols.lockstep import CLOCK_MODES

#: Where runs go unless ``--out`` says otherwise.
DEFAULT_OUT = Path("runs/experiments")


@dataclass
class Options:
    """The options common to every experiment (see ``aicub experiment --help``)."""

    seed: int = 0
    discrepancy: str = "none"
    encoder_noise_deg: float = 0.0
    #: The encoders the noise is on (parts or joint ids); None: the experiment's choice.
    encoder_noise_on: list[str] | None = None
    out: Path = DEFAULT_OUT
    repeat: int = 1
    clock: str = "lockstep"
    rtf: str = "max"
    arm_overrides: list[str] = field(default_factory=list)
    head_overrides: list[str] = field(default_factory=list)
    quiet: bool = False

    def seeds(self) -> range:
        """The runs' seeds: ``seed``, ``seed`` + 1, …, ``repeat`` of them."""
        return range(self.seed, self.seed + self.repeat)

    @staticmethod
    def parser(name: str, doc: str, discrepancy: str) -> argparse.ArgumentParser:
        """``aicub experiment NAME``'s parser with the common options; its description is
        the first paragraph of the experiment module's ``doc``."""
        parser = argparse.ArgumentParser(
            prog=f"aicub experiment {name}", description=doc.split("\n\n")[0]
        )
        Options.add_arguments(parser, discrepancy)
        return parser

    @staticmethod
    def add_arguments(parser: argparse.ArgumentParser, discrepancy: str) -> None:
        parser.add_argument("--seed", type=int, default=0, help="seed of the run (default 0)")
        parser.add_argument(
            "--discrepancy",
            default=discrepancy,
            help=f"body error: a preset (none, small, real-robot) or a TOML file "
            f"(default {discrepancy})",
        )
        parser.add_argument(
            "--encoder-noise-deg",
            type=float,
            default=0.0,
            help="σ of the encoders' Gaussian noise (deg)",
        )
        parser.add_argument(
            "--encoder-noise-on",
            nargs="+",
            metavar="PART|PART/JOINT",
            help="the encoders the noise is on (default: the belief's joints in the 2-D"
            " experiments, every joint in the others)",
        )
        parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
        parser.add_argument(
            "--repeat",
            type=int,
            default=1,
            help="runs with seeds seed, seed+1, … (results averaged)",
        )
        parser.add_argument(
            "--clock",
            choices=CLOCK_MODES,
            default="lockstep",
            help="lockstep (default): every process in step with the robot, the same result "
            "on any machine; realtime: paced to --rtf, whoever keeps up",
        )
        parser.add_argument(
            "--rtf",
            help="real-time factor of the simulator, or max (default: max in lockstep, as fast "
            "as every process allows; 1.0 in realtime)",
        )
        params.add_arguments(
            parser, "sigma_p=0.1", dest="arm_overrides", whose="arm controller ", with_file=False
        )
        params.add_arguments(
            parser,
            "attractor_gain=1",
            "--head-set",
            "head_overrides",
            whose="head controller ",
            with_file=False,
        )
        parser.add_argument("--quiet", action="store_true", help="no progress lines")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Options:
        if args.repeat < 1:
            raise SystemExit("--repeat: expected at least 1")
        return cls(
            seed=args.seed,
            discrepancy=args.discrepancy,
            encoder_noise_deg=args.encoder_noise_deg,
            encoder_noise_on=args.encoder_noise_on,
            out=args.out,
            repeat=args.repeat,
            clock=args.clock,
            rtf=args.rtf or ("max" if args.clock == "lockstep" else "1.0"),
            arm_overrides=args.arm_overrides,
            head_overrides=args.head_overrides,
            quiet=args.quiet,
        )


def deployment_per_seed(
    name: str,
    options: Options,
    components: Callable[[int], list[ComponentSpec]],
    drive: Callable[[RunningStack, int, Progress], None],
) -> Iterator[tuple[int, RunningStack, Progress]]:
    """For each seed: run ``components(seed)`` as one deployment in ``<out>/<name>-seed<N>``,
    ``drive`` it, stop it; then yield (seed, the stopped stack, its progress printer), its
    record complete."""
    for seed in options.seeds():
        run_id = f"{name}-seed{seed}"
        progress = Progress(run_id, options.quiet)
        progress(f"starting the deployment (discrepancy {options.discrepancy}, seed {seed})")
        with RunningStack(
            name, components(seed), options.out, run_id, clock=options.clock
        ) as stack:
            progress(f"all components live ({options.clock} clock); record {stack.record}")
            drive(stack, seed, progress)
            stack.end_of_run()
        yield seed, stack, progress


def sim_component(options: Options, seed: int, extra: Sequence[str] = ()) -> ComponentSpec:
    noise_on = (
        []
        if options.encoder_noise_on is None
        else ["--encoder-noise-on", *options.encoder_noise_on]
    )
    return ComponentSpec(
        "sim",
        "sim",
        [
            "--rtf",
            options.rtf,
            "--discrepancy",
            options.discrepancy,
            "--seed",
            str(seed),
            "--encoder-noise-deg",
            str(options.encoder_noise_deg),
            *noise_on,
            *extra,
        ],
    )


def recorder_component() -> ComponentSpec:
    return ComponentSpec(
        "recorder",
        "record",
        ["-o", "{run_dir}/record.mcap", "--deployment", "{run_dir}/deployment.toml"],
    )


def overrides(flags: Sequence[str]) -> list[str]:
    return [arg for flag in flags for arg in ("--set", flag)]


class Progress:
    """One line per step on stderr, with the wall time since the start."""

    def __init__(self, name: str, quiet: bool = False) -> None:
        self.name = name
        self.quiet = quiet
        self.start = time.monotonic()

    def __call__(self, text: str) -> None:
        if not self.quiet:
            print(
                f"[{self.name} {time.monotonic() - self.start:6.1f}s] {text}",
                file=sys.stderr,
                flush=True,
            )


def write_results(path: Path, results: dict[str, Any]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2, allow_nan=False) + "\n")
    return path


def fmt(value: float | None, digits: int = 2) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def fmt_mean_sd(mean: float | None, sd: float | None, digits: int = 2) -> str:
    """'mean ± sd' ('—' without a mean)."""
    if mean is None:
        return "—"
    return f"{mean:.{digits}f} ± {(sd or 0.0):.{digits}f}"


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A plain-text table with aligned columns."""
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows, strict=True)]
    lines = ["  ".join(str(h).ljust(w) for h, w in zip(header, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(lines)
