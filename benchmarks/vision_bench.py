"""Vision service figures: processing time, latency on the wire, and the accuracy sweep.

    MUJOCO_GL=egl .venv/bin/python benchmarks/vision_bench.py [--scenes 200] [--no-live]

1. Processing time of one 320×240 (and 640×480) pair in-process: detection of both targets
   in both eyes and triangulation.
2. Accuracy sweep on MuJoCo renders of the simulator's robot (zero discrepancy), in-process:
   random arm and head poses with both targets in view at 0.25–0.5 m. Rows: static poses; the
   head yawing at 10 deg/s with states every 10 ms (read at the image time by the service's
   history); and, reported apart, poses where the robot's links hide part of a target.
3. Live: router + ``aicub sim`` + ``aicub vision`` as processes. The service's own latency
   (image pair arrival → both observations published, from ``vision/rpc`` info), and the
   accuracy of live observations against ``<robot>/world/truth``, static and with the head
   turning at 10 deg/s.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from components.vision.detection import SIM_HAND, SIM_OBJECT  # noqa: E402
from components.vision.evaluation import (  # noqa: E402
    Scene,
    TruthRenderer,
    errors,
    sample_clear_scene,
    sample_scene,
)
from components.vision.observe import Observer  # noqa: E402
from components.vision.probe import TruthProbe, command_pose  # noqa: E402
from components.vision.service import VISION_RPC  # noqa: E402
from components.vision.sync import ImagePair, JointHistory  # noqa: E402
from kinematics import nominal_model  # noqa: E402
from kinematics.camera import ICUB_SIM_CAMERA  # noqa: E402
from protocols import keys  # noqa: E402
from protocols.joints import PARTS  # noqa: E402
from protocols.messages import JointCommand, JointState  # noqa: E402
from protocols.rpc import encode_request  # noqa: E402
from robot_sim.mjcf import CameraSpec  # noqa: E402

MODEL = nominal_model()
TARGETS = ("hand", "object")


def row(label: str, e3_m: np.ndarray, px: np.ndarray | None) -> str:
    e3 = np.asarray(e3_m) * 1e3
    if not len(e3):
        return f"{label:<44} {0:>5}  (no observation with xyz)"
    cells = f"{label:<44} {len(e3):>5} {np.median(e3):>7.2f} {np.percentile(e3, 95):>7.2f}"
    cells += f" {e3.max():>7.2f}"
    if px is not None and len(px):
        cells += f" {np.median(px):>7.2f} {np.percentile(px, 95):>7.2f} {np.max(px):>7.2f}"
    else:
        cells += f" {'—':>7} {'—':>7} {'—':>7}"
    return cells


HEADER = (
    f"{'':<44} {'n':>5} {'3-D error (mm)':^23} {'pixel error (px)':^23}\n"
    f"{'':<44} {'':>5} {'median':>7} {'p95':>7} {'max':>7} {'median':>7} {'p95':>7} {'max':>7}"
)


def processing_time(size: str, pairs: int) -> tuple[float, float]:
    """Median and p95 (ms) of Observer.observe on rendered pairs of one camera size."""
    renderer = TruthRenderer(MODEL, CameraSpec.named(size))
    rng = np.random.default_rng(0)
    scene, _ = sample_clear_scene(rng, renderer, MODEL)
    images = renderer.images()
    renderer.close()
    pair = ImagePair(0.0, images["left"], images["right"])
    observer = Observer(MODEL, [SIM_HAND, SIM_OBJECT])
    times = []
    for _ in range(pairs):
        start = time.perf_counter()
        observer.observe(pair, scene.q)
        times.append(time.perf_counter() - start)
    ms = np.array(times) * 1e3
    return float(np.median(ms)), float(np.percentile(ms, 95))


def moving_head_q(scene: Scene, t_image: float, speed: float) -> dict[str, float]:
    """The joints the service reads at ``t_image`` from states every 10 ms of a neck yawing
    at ``speed`` (rad/s), none of them at the image time."""
    history = JointHistory(["torso", "head"])
    for t in np.arange(0.0, t_image + 0.05, 0.01):
        yaw = scene.q["head/neck_yaw"] + speed * (t - t_image)
        q = scene.q | {"head/neck_yaw": yaw}
        for part in ("torso", "head"):
            names = list(PARTS[part])
            position = [q.get(f"{part}/{n}", 0.0) for n in names]
            velocity = [speed if f"{part}/{n}" == "head/neck_yaw" else 0.0 for n in names]
            history.add(part, JointState(float(t), 0, names, position, velocity))
    return history.at(t_image)


def sweep(n_scenes: int, seed: int) -> None:
    renderer = TruthRenderer(MODEL)
    camera = renderer.spec.pinhole
    observer = Observer(MODEL, [SIM_HAND, SIM_OBJECT])
    rng = np.random.default_rng(seed)
    rows = {
        (kind, name): ([], [])
        for kind in ("static", "moving", "moving stale", "marker hidden", "object hidden")
        for name in TARGETS
    }
    no_xyz = dict.fromkeys(rows, 0)
    hidden_fractions = []
    clear = 0
    while clear < n_scenes:
        scene = sample_scene(rng, MODEL, camera)
        renderer.pose(scene)
        fractions = renderer.visible_fraction(camera, scene.q, MODEL)
        hidden = {name: min(fractions[name].values()) < 0.95 for name in TARGETS}
        images = renderer.images(t=1.0 / 30.0)
        truth = renderer.truth()
        pair = ImagePair(1.0 / 30.0, images["left"], images["right"])
        runs = [("static", scene.q)]
        if not any(hidden.values()):
            clear += 1
            speed = np.radians(10.0)
            runs.append(("moving", moving_head_q(scene, pair.t, speed)))
            stale_yaw = scene.q["head/neck_yaw"] - speed * 0.01
            runs.append(("moving stale", scene.q | {"head/neck_yaw": stale_yaw}))
        else:
            if hidden["hand"]:
                hidden_fractions.append(min(fractions["hand"].values()))
            runs = [(f"{name} hidden", scene.q) for name in TARGETS if hidden[name]]
        for kind, q in runs:
            seen = observer.observe(pair, q)
            result = errors(
                {name: s.observation for name, s in seen.items()}, truth, MODEL, camera, scene.q
            )
            for name, err in result.items():
                if kind.endswith("hidden") and not kind.startswith(name):
                    continue
                e3, px = rows[(kind, name)]
                if err.xyz is None:
                    no_xyz[(kind, name)] += 1
                else:
                    e3.append(err.xyz)
                px += [p for p in err.pixel.values() if p is not None]
    renderer.close()

    print(f"\n## Accuracy sweep (in-process renders, zero discrepancy, {n_scenes} clear poses)\n")
    print(HEADER)
    labels = {
        "static": "static",
        "moving": "head 10 deg/s, encoders at image t",
        "moving stale": "head 10 deg/s, state 10 ms old",
        "marker hidden": "marker partly hidden by links",
        "object hidden": "object partly hidden by links",
    }
    for (kind, name), (e3, px) in rows.items():
        if e3:
            missing = f"  ({no_xyz[(kind, name)]} without xyz)" if no_xyz[(kind, name)] else ""
            print(row(f"{name}: {labels[kind]}", np.array(e3), np.array(px)) + missing)
        elif no_xyz[(kind, name)]:
            print(f"{name}: {labels[kind]:<38} {no_xyz[(kind, name)]} poses, none with xyz")
    if hidden_fractions:
        print(
            f"\nmarker partly hidden in {len(hidden_fractions)} sampled poses "
            f"(visible fraction min {min(hidden_fractions):.2f}, "
            f"median {np.median(hidden_fractions):.2f})"
        )
    else:
        print("\nmarker never hidden by the robot's links in the sampled poses")


def live(n_poses: int, seconds: float, seed: int, discrepancy: str) -> None:
    from tests.processes import Stack

    source = "vision_bench"
    with tempfile.TemporaryDirectory() as logs:
        stack = Stack(Path(logs))
        try:
            stack.start("sim", ["sim", "--discrepancy", discrepancy, "--seed", str(seed)])
            stack.start("vision", ["vision", "--stats-interval", "3600"])
            stack.wait_alive("sim")
            stack.wait_alive("vision")
            bus = stack.bus()
            probe = TruthProbe(bus)
            renderer = TruthRenderer(MODEL)
            rng = np.random.default_rng(seed)
            scenes = [
                sample_clear_scene(rng, renderer, MODEL, margin=30.0)[0] for _ in range(n_poses)
            ]
            renderer.close()
            probe.wait(probe.ready, 30.0, "states and truth")

            static = {name: ([], []) for name in TARGETS}
            for k, scene in enumerate(scenes):
                place = encode_request("set_object", position=scene.object_position.tolist())
                bus.call(keys.world_rpc(keys.DEFAULT_ROBOT), place)
                command_pose(bus, scene.q, source, seq=k)
                probe.wait(lambda s=scene: probe.settled(s.q), 30.0, f"pose {k}")
                t0 = probe.now()
                probe.wait_sim_time(seconds / n_poses)
                q = probe.q()
                for name, (e3, px) in static.items():
                    observations = probe.since(name, t0)
                    e3 += probe.xyz_errors(name, observations).tolist()
                    px += probe.pixel_errors(name, observations, MODEL, ICUB_SIM_CAMERA, q).tolist()

            t0 = probe.now()
            yaw = np.radians(10.0) * (-1.0 if scenes[-1].q["head/neck_yaw"] > 0 else 1.0)
            for seq in range(50):
                command = JointCommand(0.0, 1000 + seq, source, "velocity", ["neck_yaw"], [yaw])
                bus.publish(keys.command(keys.DEFAULT_ROBOT, "head"), command)
                time.sleep(0.04)
            moving = {}
            for name in TARGETS:
                observations = probe.since(name, t0 + 0.2)
                moving[name] = (probe.xyz_errors(name, observations), len(observations))
            stats = bus.call(VISION_RPC, encode_request("info"))
            rtf = bus.call(keys.world_rpc(keys.DEFAULT_ROBOT), encode_request("info"))
        finally:
            stack.close()

    print(
        f"\n## Live: router + aicub sim + aicub vision (320×240, 30 Hz, discrepancy "
        f"{discrepancy!r})\n"
    )
    lat = stats["latency_ms"]
    print(
        f"latency, image pair arrival → observations published: median {lat['median']:.2f} ms, "
        f"p95 {lat['p95']:.2f} ms, max {lat['max']:.2f} ms over {lat['n']} pairs"
    )
    print(
        f"pairs {stats['pairs']}, dropped while busy {stats['dropped_busy']}, stale "
        f"{stats['stale_images']}, unmatched {stats['unmatched_images']}, rays missed "
        f"{stats['rays_missed']}, without state {stats['without_state']}, sim rtf achieved "
        f"{rtf.get('rtf_achieved'):.3f}\n"
    )
    print(HEADER)
    for name, (e3, px) in static.items():
        print(row(f"{name}: static ({n_poses} poses)", np.array(e3), np.array(px)))
    for name, (e3, seen) in moving.items():
        print(row(f"{name}: head 10 deg/s", e3, None) + f"  ({seen} observations)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=200, help="clear poses in the sweep")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--live-poses", type=int, default=5)
    parser.add_argument("--live-seconds", type=float, default=5.0, help="sim s of static poses")
    parser.add_argument("--no-live", action="store_true", help="skip the multi-process part")
    parser.add_argument(
        "--discrepancy",
        default="none",
        help="aicub sim --discrepancy for the live part (the vision keeps the nominal model)",
    )
    args = parser.parse_args()

    print("## Processing time per image pair (in-process, both targets, both eyes)\n")
    for size in ("320x240", "640x480"):
        median, p95 = processing_time(size, 300)
        print(f"{size}: median {median:.2f} ms, p95 {p95:.2f} ms")
    sweep(args.scenes, args.seed)
    if not args.no_live:
        live(args.live_poses, args.live_seconds, args.seed, args.discrepancy)
    return 0


if __name__ == "__main__":
    sys.exit(main())
