"""Vision service figures: processing time, latency on the wire, and the accuracy sweep.

    MUJOCO_GL=egl .venv/bin/python -m benchmarks.vision_bench [--scenes 200] [--no-live]

1. Processing time of one 320×240 (and 640×480) pair in-process: detection of every target
   the service runs (hand, hand_left, object) in both eyes and triangulation.
2. Accuracy sweep on MuJoCo renders of the simulator's robot (zero discrepancy), in-process,
   with every target the service runs: random arm and head poses with the hand marker and the
   object in view at 0.25–0.5 m, sampled until ``--scenes`` of them are clear (nothing in front
   of either target in either eye). Rows: clear poses static; the head yawing at 10 deg/s with
   states every 10 ms (read at the image time by the service's history); reported apart, the
   poses where a link or the other target hides part of one; and all sampled poses together
   (unfiltered). Then the checks that refuse partly hidden balls, with their thresholds: the
   centroid's offset from the hull's ellipse per blob, and the two eyes' ball sizes. Last, a
   smaller sweep with both hands in view (the left hand's marker on vision/hand_left).
3. Live: router + ``aicub sim`` + ``aicub vision`` as processes. The service's own latency
   (image pair arrival → both observations published, from ``vision/rpc`` info), and the
   accuracy of live observations against ``<robot>/world/truth``, static and with the head
   turning at 10 deg/s (pixels against the truth projected at the encoders of each image's
   time).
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

from components.history import JointHistory
from components.vision.observe import Observer
from components.vision.service import SIM_TARGETS
from components.vision.sync import ImagePair
from kinematics import nominal_model
from kinematics.camera import ICUB_SIM_CAMERA
from protocols import keys
from protocols.joints import PARTS
from protocols.keys import VISION_RPC
from protocols.messages import JointCommand, JointState, Observation
from protocols.rpc import encode_request
from robot_sim.mjcf import CameraSpec
from support.evaluation import (
    BOTH_HANDS,
    Scene,
    TargetError,
    TruthRenderer,
    errors,
    sample_clear_scene,
    sample_scene,
)
from support.probe import TruthProbe, command_pose

MODEL = nominal_model()
#: the targets of the one-hand sweeps (hand_left is detected too, and not in view)
TARGETS = ("hand", "object")


def service_observer() -> Observer:
    """An Observer of every target the service runs, with its default thresholds."""
    return Observer(MODEL, list(SIM_TARGETS.values()))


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
    observer = service_observer()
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


def whole_pixel_errors(err: TargetError, observation: Observation) -> list[float]:
    """The pixel errors of the eyes that saw the target whole (``clipped`` flags a biased
    centroid: cut by the border, or partly hidden)."""
    detections = {"left": observation.left, "right": observation.right}
    return [p for eye, p in err.pixel.items() if p is not None and not detections[eye].clipped]


def sweep(n_scenes: int, seed: int) -> None:
    renderer = TruthRenderer(MODEL)
    camera = renderer.spec.pinhole
    observer = service_observer()
    rng = np.random.default_rng(seed)
    kinds = ("static", "moving", "moving stale", "hidden", "all")
    rows = {(kind, name): ([], []) for kind in kinds for name in TARGETS}
    no_xyz = dict.fromkeys(rows, 0)
    #: per target, whether whole or partly hidden: blob offsets (px), size mismatches
    offsets = {(name, hidden): [] for name in TARGETS for hidden in (False, True)}
    mismatches = {(name, hidden): [] for name in TARGETS for hidden in (False, True)}
    hidden_fractions: dict[str, list[float]] = {name: [] for name in TARGETS}
    clear = sampled = 0
    while clear < n_scenes:
        scene = sample_scene(rng, MODEL, camera)
        sampled += 1
        renderer.pose(scene)
        fractions = renderer.visible_fraction(camera, scene.q, MODEL)
        visible = {name: min(fractions[name].values()) for name in TARGETS}
        hidden = {name: visible[name] < 1.0 for name in TARGETS}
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
        for name in TARGETS:
            if hidden[name]:
                hidden_fractions[name].append(visible[name])
        for kind, q in runs:
            seen = observer.observe(pair, q)
            result = errors(
                {name: seen[name].observation for name in TARGETS}, truth, MODEL, camera, scene.q
            )
            for name, err in result.items():
                kinds_here = [kind]
                if kind == "static":
                    kinds_here = ["all"] + (["hidden"] if hidden[name] else [])
                    if not any(hidden.values()):
                        kinds_here.append("static")
                    key = (name, hidden[name])
                    offsets[key] += [b.offset for b in seen[name].blobs.values() if b]
                    if seen[name].size_mismatch is not None:
                        mismatches[key].append(seen[name].size_mismatch)
                whole_px = whole_pixel_errors(err, seen[name].observation)
                for k in kinds_here:
                    e3, px = rows[(k, name)]
                    if err.xyz is None:
                        no_xyz[(k, name)] += 1
                    else:
                        e3.append(err.xyz)
                    px += whole_px
    renderer.close()

    print(
        f"\n## Accuracy sweep (in-process renders, zero discrepancy, {n_scenes} clear poses of "
        f"{sampled} sampled)\n"
    )
    print(HEADER)
    labels = {
        "static": "static",
        "moving": "head 10 deg/s, encoders at image t",
        "moving stale": "head 10 deg/s, state 10 ms old",
        "hidden": "partly hidden (links, other target)",
        "all": f"all {sampled} sampled poses (unfiltered)",
    }
    for kind in kinds:
        for name in TARGETS:
            e3, px = rows[(kind, name)]
            missing = no_xyz[(kind, name)]
            label = f"{name}: {labels[kind]}"
            if e3:
                note = f"  ({missing} without xyz)" if missing else ""
                print(row(label, np.array(e3), np.array(px)) + note)
            elif missing:
                print(f"{label:<44} {0:>5}  ({missing} poses, none with xyz)")
            else:
                print(f"{label:<44} {0:>5}  (no such pose)")
    print("(3-D: the observations with xyz; pixels: the eyes that saw the target whole)")
    for name, fractions in hidden_fractions.items():
        if fractions:
            print(
                f"{name} partly hidden in {len(fractions)} sampled poses (visible fraction of "
                f"the silhouette min {min(fractions):.2f}, median {np.median(fractions):.2f})"
            )
        else:
            print(f"{name} never hidden in the sampled poses")
    print_hidden_checks(offsets, mismatches)


def print_hidden_checks(offsets: dict, mismatches: dict) -> None:
    """The figures behind TargetColour.max_offset_px and max_size_mismatch."""
    target = SIM_TARGETS["object"]
    print(
        f"\n## Partly hidden balls: the checks (thresholds: offset ≤ {target.max_offset_px} px, "
        f"|ln(R_l/R_r)| ≤ {target.max_size_mismatch})\n"
    )
    print(f"{'':<24} {'blobs':>6} {'offset px':^23} {'pairs':>6} {'size mismatch':^15}")
    print(f"{'':<24} {'':>6} {'median':>7} {'p99.9':>7} {'max':>7} {'':>6} {'p99.9':>7} {'max':>7}")
    for (name, hidden), values in offsets.items():
        if not values:
            continue
        o, m = np.array(values), np.array(mismatches[(name, hidden)])
        cells = f"{name + (' partly hidden' if hidden else ' whole'):<24} {len(o):>6}"
        cells += f" {np.median(o):>7.3f} {np.percentile(o, 99.9):>7.3f} {o.max():>7.3f}"
        if m.size:
            cells += f" {m.size:>6} {np.percentile(m, 99.9):>7.4f} {m.max():>7.4f}"
        print(cells)
    print(
        "(blobs: both eyes' blobs of the sampled poses; size mismatch: pairs whose silhouettes "
        "both passed, so triangulated)"
    )


def both_hands(n_scenes: int, seed: int) -> None:
    """Both hands and the object in view: each marker on its own target."""
    renderer = TruthRenderer(MODEL)
    camera = renderer.spec.pinhole
    observer = service_observer()
    rng = np.random.default_rng(seed)
    names = ("hand", "hand_left", "object")
    results = {name: ([], []) for name in names}
    for _ in range(n_scenes):
        scene, _ = sample_clear_scene(rng, renderer, MODEL, **BOTH_HANDS)
        images = renderer.images()
        seen = observer.observe(ImagePair(0.0, images["left"], images["right"]), scene.q)
        observations = {name: seen[name].observation for name in names}
        for name, err in errors(observations, renderer.truth(), MODEL, camera, scene.q).items():
            e3, px = results[name]
            if err.xyz is not None:
                e3.append(err.xyz)
            px += whole_pixel_errors(err, observations[name])
    renderer.close()
    print(f"\n## Both hands in view ({n_scenes} clear poses, 0.2–0.5 m)\n")
    print(HEADER)
    for name, (e3, px) in results.items():
        print(row(f"{name}: static", np.array(e3), np.array(px)))


def live(n_poses: int, seconds: float, seed: int, discrepancy: str) -> None:
    from deploy.harness import RouterStack

    source = "vision_bench"
    with tempfile.TemporaryDirectory() as logs:
        stack = RouterStack(Path(logs))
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
                for name, (e3, px) in static.items():
                    observations = probe.since(name, t0)
                    e3 += probe.xyz_errors(name, observations).tolist()
                    px += probe.pixel_errors(name, observations, MODEL, ICUB_SIM_CAMERA).tolist()

            t0 = probe.now()
            yaw = np.radians(10.0) * (-1.0 if scenes[-1].q["head/neck_yaw"] > 0 else 1.0)
            for seq in range(50):
                command = JointCommand(0.0, 1000 + seq, source, "velocity", ["neck_yaw"], [yaw])
                bus.publish(keys.command(keys.DEFAULT_ROBOT, "head"), command)
                time.sleep(0.04)
            moving = {}
            for name in TARGETS:
                observations = probe.since(name, t0 + 0.2)
                moving[name] = (
                    probe.xyz_errors(name, observations),
                    probe.pixel_errors(name, observations, MODEL, ICUB_SIM_CAMERA),
                    observations,
                )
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
    for name, (e3, px, seen) in moving.items():
        clipped = sum(1 for o in seen if o.left.clipped or o.right.clipped)
        note = f"  ({len(seen)} observations, {clipped} clipped in an eye)"
        print(row(f"{name}: head 10 deg/s", e3, px) + note)
    print(
        "(pixel errors: the detections seen whole, against the truth projected at the encoders "
        "of each image's time)"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=200, help="clear poses in the sweep")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--both-hands-scenes", type=int, default=30, help="clear poses with both hands in view"
    )
    parser.add_argument("--live-poses", type=int, default=5)
    parser.add_argument("--live-seconds", type=float, default=5.0, help="sim s of static poses")
    parser.add_argument("--no-live", action="store_true", help="skip the multi-process part")
    parser.add_argument(
        "--discrepancy",
        default="none",
        help="aicub sim --discrepancy for the live part (the vision keeps the nominal model)",
    )
    args = parser.parse_args()

    print(
        "## Processing time per image pair (in-process, every target of the service, both eyes)\n"
    )
    for size in ("320x240", "640x480"):
        median, p95 = processing_time(size, 300)
        print(f"{size}: median {median:.2f} ms, p95 {p95:.2f} ms")
    sweep(args.scenes, args.seed)
    both_hands(args.both_hands_scenes, args.seed)
    if not args.no_live:
        live(args.live_poses, args.live_seconds, args.seed, args.discrepancy)
    return 0


if __name__ == "__main__":
    sys.exit(main())
