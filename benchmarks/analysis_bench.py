"""Analysis figures: how long looking at a record takes, per second of recorded run.

    MUJOCO_GL=egl .venv/bin/python -m benchmarks.analysis_bench [--seconds 30]

Writes a record of ``--seconds`` of a reach deployment's traffic
(``support.synthetic``: joint states, world truth and skins at 100 Hz, two
320×240 MuJoCo-rendered eyes and three observations at 30 Hz, the arm's 3-D and the head's 2-D
Belief and their commands at 50 Hz), then times, each in this process:

1. ``load_run`` (every series but the images);
2. ``plot_run`` (all figures, PNG, 100 dpi);
3. ``write_video`` (left eye, and ``--both``), mp4v;
4. ``export_foxglove`` (every message converted and validated);

and prints wall seconds, seconds of run per wall second, and the output sizes.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from components.analysis.foxglove import export_foxglove
from components.analysis.plots import plot_run
from components.analysis.series import load_run
from components.analysis.video import write_video
from components.recorder.writer import RecordWriter
from support.synthetic import SystemTraffic

T0 = 1_700_000_000 * 10**9


def write_record(path: Path, seconds: float) -> int:
    """The synthetic run; returns the message count."""
    writer = RecordWriter(path)
    n = 0
    for n, item in enumerate(SystemTraffic().messages(seconds)):
        writer.write(item.key, T0 + round(item.t * 1e9) + n, item.message.encode())
        if n % 2000 == 1999:
            writer.flush()
    writer.close()
    return n + 1


def timed(label: str, seconds: float, job) -> object:
    start = time.perf_counter()
    result = job()
    wall = time.perf_counter() - start
    print(f"{label:<28} {wall:7.2f} s wall   {seconds / wall:7.1f} s of run per s")
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=30.0, help="recorded run length, s")
    args = parser.parse_args()
    s = args.seconds
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        record = folder / "run.mcap"
        count = write_record(record, s)
        print(f"record: {s:g} s of run, {count} messages, {record.stat().st_size / 1e6:.1f} MB")
        run = timed("load_run", s, lambda: load_run(record))
        figures = timed("plot_run (all figures)", s, lambda: plot_run(run, folder / "figures"))
        print(
            f"  {len(figures)} figures, {sum(f.path.stat().st_size for f in figures) / 1e3:.0f} kB"
        )
        left = timed("write_video (left)", s, lambda: write_video([record], folder / "left.mp4"))
        both = timed(
            "write_video (--both)", s, lambda: write_video([record], folder / "both.mp4", both=True)
        )
        for v in (left, both):
            print(f"  {v.path.name}: {v.frames} frames, {v.path.stat().st_size / 1e6:.1f} MB")
        out = folder / "run.foxglove.mcap"
        summary = timed("export_foxglove", s, lambda: export_foxglove([record], out))
        written = sum(c for _, c in summary.topics.values())
        size = out.stat().st_size / 1e6
        print(f"  {written} messages on {len(summary.topics)} topics, {size:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
