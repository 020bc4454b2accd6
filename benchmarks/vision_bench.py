"""Vision service figures: processing time, latency on the wire, and the accuracy sweep.

    MUJOCO_GL=egl .venv/bin/python -m benchmarks.vision_bench [--scenes 200] [--no-live]
        [--cpu-only]

0. CPU per image pair of the service process (the issue's budget: ≤ 1 ms at 320×240 with
   every target on): a router and ``aicub vision`` as processes, this process publishing
   rendered pairs at 30 Hz with head and torso states at 100 Hz over the bus, as the robot
   server does; utime + stime of the whole vision process over its pairs processed, the
   median of ``--cpu-repeats`` runs, with the share of its threads.
1. Processing time of one 320×240 (and 640×480) pair in-process: detection of every target
   the service runs (hand, hand_left, object) in both eyes and triangulation, as thread CPU
   time, back to back and paced at 30 Hz (each pair then starts on cold caches, as in the
   service).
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
import math
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from components.history import JointHistory
from components.vision.observe import Observer
from components.vision.service import EYE_PARTS, SIM_TARGETS
from components.vision.sync import ImagePair
from kinematics import nominal_model
from kinematics.camera import ICUB_SIM_CAMERA
from protocols import keys
from protocols.bus import Bus
from protocols.joints import PARTS
from protocols.keys import VISION_RPC
from protocols.messages import Image, JointCommand, JointState, Observation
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


def rendered_scenes(size: str, n: int, seed: int) -> list[tuple[Scene, dict[str, Image]]]:
    """``n`` clear scenes (the hand marker and the object in view) and their image pairs."""
    renderer = TruthRenderer(MODEL, CameraSpec.named(size))
    rng = np.random.default_rng(seed)
    scenes = []
    for _ in range(n):
        scene, _ = sample_clear_scene(rng, renderer, MODEL)
        scenes.append((scene, renderer.images()))
    renderer.close()
    return scenes


def processing_time(size: str, pairs: int, period: float) -> tuple[float, float]:
    """Median and p95 (ms) of the thread CPU time of Observer.observe on rendered pairs of one
    camera size, one every ``period`` s (0: back to back)."""
    scenes = rendered_scenes(size, 8, seed=0)
    observer = service_observer()
    times = []
    for k in range(pairs):
        scene, images = scenes[k % len(scenes)]
        pair = ImagePair(0.0, images["left"], images["right"])
        time.sleep(period)
        start = time.thread_time()
        observer.observe(pair, scene.q)
        times.append(time.thread_time() - start)
    ms = np.array(times) * 1e3
    return float(np.median(ms)), float(np.percentile(ms, 95))


class PairPublisher:
    """Plays the robot server's part for the vision service: the image pairs of ``scenes`` in
    turn at 30 Hz of sim time and head and torso states at 100 Hz (each scene's joints), in
    real time, on a sim time that runs on across :meth:`run` calls."""

    def __init__(self, bus: Bus, scenes: list[tuple[Scene, dict[str, Image]]]) -> None:
        self.bus = bus
        self.scenes = scenes
        self.sim_t = 0.0
        self.states = 0
        self.pairs = 0  # the next pair's number (its sim time × 30)
        self.published = 0

    def run(self, seconds: float, images: bool = True) -> None:
        """Publish for ``seconds`` (states only when ``images`` is false)."""
        origin = time.monotonic() - self.sim_t
        end = self.sim_t + seconds
        self.pairs = max(self.pairs, math.ceil(self.sim_t * 30.0))
        while (now := time.monotonic() - origin) < end:
            t_state, t_pair = self.states / 100.0, self.pairs / 30.0
            if now >= t_state:
                scene, _ = self.scenes[round(t_state * 30.0) % len(self.scenes)]
                self._publish_states(t_state, scene.q)
                self.states += 1
            elif images and now >= t_pair:
                _, pair = self.scenes[self.pairs % len(self.scenes)]
                for eye, image in pair.items():
                    retimed = replace(image, t=round(t_pair, 6), seq=self.pairs)
                    self.bus.publish(keys.camera(keys.DEFAULT_ROBOT, eye), retimed)
                self.pairs += 1
                self.published += 1
            else:
                time.sleep(max(0.0, min(t_state, t_pair if images else end) - now))
        self.sim_t = end

    def _publish_states(self, t: float, q: dict[str, float]) -> None:
        for part in EYE_PARTS:
            names = list(PARTS[part])
            position = [q.get(f"{part}/{n}", 0.0) for n in names]
            state = JointState(round(t, 6), self.states, names, position, [0.0] * len(names))
            self.bus.publish(keys.state(keys.DEFAULT_ROBOT, part), state)


#: How :func:`thread_cpu` groups a process's threads.
THREAD_KINDS = ("worker (main thread)", "callback threads (Python)", "zenoh runtime threads")


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU time (s) of each of a process's threads by kind: its main thread (the vision
    worker), the others named ``python`` (zenoh's callback threads, which decode, validate
    and pair; OpenCV's and OpenBLAS's pools), and zenoh's runtime threads (rx, tx, app, …)."""
    out = dict.fromkeys(THREAD_KINDS, 0.0)
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:  # the thread ended meanwhile
            continue
        name, fields = stat[stat.index("(") + 1 : stat.rindex(")")], stat.split(")")[-1].split()
        kind = THREAD_KINDS[0] if int(tid) == pid else THREAD_KINDS[1 if name == "python" else 2]
        out[kind] += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return out


def service_cpu(seconds: float, repeats: int) -> float:
    """Print the vision service's CPU per pair (the median of ``repeats`` runs of ``seconds``)
    and its parts; returns the median (ms)."""
    from deploy.harness import RouterStack, cpu_seconds

    scenes = rendered_scenes("320x240", 12, seed=3)
    per_pair, idle, states_only = [], [], []
    threads = {kind: [] for kind in THREAD_KINDS}
    with tempfile.TemporaryDirectory() as logs:
        stack = RouterStack(Path(logs))
        try:
            stack.start("vision", ["vision", "--stats-interval", "3600"])
            stack.wait_alive("vision")
            pid = stack.procs["vision"].pid
            bus = stack.bus()
            publisher = PairPublisher(bus, scenes)
            publisher.run(2.0)  # warm-up: first pairs, imports, caches
            for _ in range(repeats):
                cpu = cpu_seconds(pid)
                time.sleep(2.0)
                idle.append((cpu_seconds(pid) - cpu) / 2.0)
                cpu = cpu_seconds(pid)
                publisher.run(2.0, images=False)
                states_only.append((cpu_seconds(pid) - cpu) / 2.0)
                cpu, parts = cpu_seconds(pid), thread_cpu(pid)
                pairs = bus.call(VISION_RPC, encode_request("info"))["pairs"]
                publisher.run(seconds)
                time.sleep(0.2)  # the last pair processed
                pairs = bus.call(VISION_RPC, encode_request("info"))["pairs"] - pairs
                per_pair.append((cpu_seconds(pid) - cpu) / pairs)
                for kind, used in thread_cpu(pid).items():
                    threads[kind].append((used - parts[kind]) / pairs)
            stats = bus.call(VISION_RPC, encode_request("info"))
        finally:
            stack.close()
    median = float(np.median(per_pair)) * 1e3
    print(
        "\n## CPU of the service process (router + aicub vision, 320×240 pairs at 30 Hz and "
        "head/torso states at 100 Hz published over the bus, every target on)\n"
    )
    print(f"CPU per pair in the service: {median:.2f} ms (target ≤ 1 ms)")
    runs = ", ".join(f"{1e3 * x:.2f}" for x in per_pair)
    print(f"  runs of {seconds:g} s: {runs} ms per pair")
    for kind, values in threads.items():
        print(f"  {kind}: {1e3 * float(np.median(values)):.2f} ms per pair")
    print(
        f"  idle: {1e3 * float(np.median(idle)):.1f} ms of CPU per s; states alone (200 messages "
        f"per s, no images): {1e3 * float(np.median(states_only)):.1f} ms per s"
    )
    print(
        f"  pairs {stats['pairs']} of {publisher.published} sent, dropped while busy "
        f"{stats['dropped_busy']}, stale {stats['stale_images']}, unmatched "
        f"{stats['unmatched_images']}, rays missed {stats['rays_missed']}"
    )
    return median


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
                bus.publish(keys.command(keys.DEFAULT_ROBOT, "head", source), command)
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
    parser.add_argument(
        "--no-live", action="store_true", help="skip the multi-process parts (0 and 3)"
    )
    parser.add_argument(
        "--cpu-only", action="store_true", help="the service's CPU and processing time only"
    )
    parser.add_argument("--cpu-seconds", type=float, default=10.0, help="s of pairs per run")
    parser.add_argument("--cpu-repeats", type=int, default=3, help="runs (their median)")
    parser.add_argument(
        "--discrepancy",
        default="none",
        help="aicub sim --discrepancy for the live part (the vision keeps the nominal model)",
    )
    args = parser.parse_args()

    if not args.no_live:
        service_cpu(args.cpu_seconds, args.cpu_repeats)
    print(
        "\n## Processing time per image pair (in-process thread CPU, every target of the "
        "service, both eyes)\n"
    )
    for size in ("320x240", "640x480"):
        for period, label in ((0.0, "back to back"), (1.0 / 30.0, "one every 33 ms")):
            median, p95 = processing_time(size, 150, period)
            print(f"{size}, {label}: median {median:.2f} ms, p95 {p95:.2f} ms")
    if args.cpu_only:
        return 0
    sweep(args.scenes, args.seed)
    both_hands(args.both_hands_scenes, args.seed)
    if not args.no_live:
        live(args.live_poses, args.live_seconds, args.seed, args.discrepancy)
    return 0


if __name__ == "__main__":
    sys.exit(main())
