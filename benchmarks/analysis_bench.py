"""Analysis figures: how long looking at a record takes, per second of recorded run.

    MUJOCO_GL=egl .venv/bin/python benchmarks/analysis_bench.py [--seconds 30]

Writes a record of ``--seconds`` of system traffic (``components.records.synthetic``: four
joint states and the world truth at 100 Hz, two 320×240 MuJoCo-rendered eyes at 30 Hz) plus a
3-D arm Belief at 50 Hz, then times, each in this process:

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
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from components.analysis.foxglove import export_foxglove  # noqa: E402
from components.analysis.plots import plot_run  # noqa: E402
from components.analysis.series import load_run  # noqa: E402
from components.analysis.video import write_video  # noqa: E402
from components.recorder.writer import RecordWriter  # noqa: E402
from components.records.synthetic import SystemTraffic  # noqa: E402
from kinematics import nominal_model  # noqa: E402
from protocols import keys  # noqa: E402
from protocols.messages import Belief  # noqa: E402

JOINTS = ("torso/torso_yaw", "right_arm/shoulder_roll", "right_arm/shoulder_yaw", "right_arm/elbow")
T0 = 1_700_000_000 * 10**9


def write_record(path: Path, seconds: float) -> int:
    """The synthetic run with beliefs; returns the message count."""
    model = nominal_model()
    traffic = SystemTraffic()
    writer = RecordWriter(path)
    q: dict[str, float] = {}
    next_belief, n = 0.0, 0
    for n, item in enumerate(traffic.messages(seconds)):
        writer.write(item.key, T0 + round(item.t * 1e9) + n, item.message.encode())
        if item.key.endswith("/state"):
            part = item.key.split("/")[-2]
            q.update(
                {
                    f"{part}/{j}": x
                    for j, x in zip(item.message.names, item.message.position, strict=True)
                }
            )
        if item.t >= next_belief and q:
            mu = [q.get(j, 0.0) + 0.01 for j in JOINTS]
            hand = model.marker_position("right", q)
            belief = Belief(
                t=item.t,
                seq=n,
                controller="bench",
                space="3d",
                joints=list(JOINTS),
                mu=mu,
                mu_dot=[0.0] * 4,
                action=[0.0] * 4,
                encoders=[q.get(j, 0.0) for j in JOINTS],
                free_energy=1.0,
                error_proprio=[-0.01] * 4,
                error_dynamics=[0.0] * 4,
                error_visual=[0.0] * 3,
                hand_predicted=list(hand),
                hand_seen=list(hand),
                attractor=[-0.3, 0.1, 0.05],
            )
            writer.write(keys.belief("bench"), T0 + round(item.t * 1e9) + n, belief.encode())
            next_belief += 0.02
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
