"""``aicub experiment NAME``, ``aicub demo`` and ``aicub metrics FILE``."""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
from collections.abc import Callable
from pathlib import Path

from components.records.reader import Recording
from deploy.harness import StackError
from experiments.common import write_results
from protocols.rpc import RpcError

#: experiment name → module (with ``NAME``, ``Options.parse``, ``run``, ``summarize``, ``report``)
EXPERIMENTS: dict[str, str] = {
    "prism": "experiments.prism",
    "poc2d": "experiments.poc2d",
    "noise": "experiments.noise",
    "adaptation": "experiments.adaptation",
    "moving": "experiments.moving",
    "faults": "experiments.faults",
}


def _module(name: str):
    if name not in EXPERIMENTS:
        raise SystemExit(f"aicub: unknown experiment {name!r} (known: {', '.join(EXPERIMENTS)})")
    return importlib.import_module(EXPERIMENTS[name])


def _options_class(module):
    return next(v for k, v in vars(module).items() if k.endswith("Options") and k != "Options")


def _interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def _stopped_cleanly(run: Callable[[], int]) -> int:
    """``run()``, with SIGTERM stopping it as Ctrl-C does (the deployment it started is taken
    down on the way out, not left running), and a failed run or a stop said in one line."""
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        return run()
    except KeyboardInterrupt:
        print("aicub: stopped; the deployment was taken down", file=sys.stderr)
        return 130
    except (RpcError, StackError) as exc:
        print(f"aicub: the run failed: {exc}", file=sys.stderr)
        return 1


def main_experiment(argv: list[str] | None = None) -> int:
    return _stopped_cleanly(lambda: _experiment(argv))


def _experiment(argv: list[str] | None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] in ("-h", "--help"):
        print(
            "usage: aicub experiment NAME [options]   (aicub experiment NAME --help)\n\n"
            f"experiments: {', '.join(EXPERIMENTS)}"
        )
        return 0
    module = _module(args[0])
    opts = _options_class(module).parse(args[1:])
    results = module.run(opts)
    for r in results:
        print(f"\n{module.NAME}, seed {r['seed']} (record {r['record']})")
        print(module.report(r))
    if len(results) > 1 and hasattr(module, "report_seeds"):
        print(f"\n{module.NAME}, " + module.report_seeds(results))
    return 0


def main_demo(argv: list[str] | None = None) -> int:
    """The README's main job: the prism experiment, active inference against IK."""
    return _stopped_cleanly(lambda: _demo(argv))


def _demo(argv: list[str] | None) -> int:
    parser = argparse.ArgumentParser(
        prog="aicub demo",
        description="The full multi-process reaching demo: the seed paper's prism experiment "
        "(router, robot server, vision, head and arm controllers, recorder under the "
        "supervisor), active inference then the IK baseline swapped in at runtime.",
    )
    parser.add_argument("--out", type=Path, default=Path("runs/demo"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    module = _module("prism")
    opts = module.PrismOptions.parse(
        ["--out", str(args.out), "--seed", str(args.seed), "--trial-timeout", "10", "--settle", "1"]
    )
    (results,) = module.run(opts)
    record = Path(results["record"])
    print(f"\nprism experiment, seed {results['seed']}, discrepancy {results['discrepancy']}")
    print(module.report(results))
    print(f"\nrecord:  {record} ({record.stat().st_size / 1e6:.1f} MB)")
    print(f"results: {record.parent / 'results.json'}")
    print(f"figures: {record.parent / 'figures'} ({len(results['figures'])} PNG files)")
    return 0


def main_metrics(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="aicub metrics", description="Recompute an experiment's results from its record alone."
    )
    parser.add_argument("file", type=Path, nargs="+", help="the run's MCAP file(s)")
    parser.add_argument("-o", "--output", type=Path, help="write results.json here")
    args = parser.parse_args(argv)
    for path in args.file:
        Recording(path)  # a clear error for a missing or non-MCAP file
    from components.analysis.series import load_run

    events = load_run(args.file).events
    names = sorted(set(events.experiment)) if events is not None else []
    if not names:
        raise SystemExit(f"{args.file[0]}: no experiment marks in this record")
    for name in names:
        module = _module(name)
        results = module.summarize(args.file)
        print(module.report(results))
        if args.output:
            write_results(args.output, results)
    return 0
