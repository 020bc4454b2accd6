"""``aicub sim``: the MuJoCo iCub on the bus, with the iCub's port layout.

One thread (the main one) owns the :class:`~robot_sim.simulation.Simulation` — MjData and the
renderer — and runs physics at 1 ms of sim time per step, paced to ``--rtf`` × wall time (or
as fast as it can with ``--rtf max``). zenoh callbacks only decode and validate, then enqueue;
rpc handlers wait for the physics thread to run their request between two steps. Published
(every message carries sim time ``t``):

- ``<robot>/<part>/state`` JointState of every part at 100 Hz;
- ``<robot>/cam/left``, ``<robot>/cam/right`` Image at 30 Hz (both eyes at the same ``t``
  and ``seq``), with the intrinsics ``K``;
- ``<robot>/world/truth`` WorldTruth and ``<robot>/skin/{right,left}_hand`` Touch at 100 Hz.

Served: ``<robot>/<part>/rpc`` (``info``, ``set_active_source``, ``home``) and
``<robot>/world/rpc`` (``set_object``, ``set_marker_offset``, ``reset``, ``get_truth``,
``info``). Bad input on any key is counted (visible in ``info``), logged at most once a second
per key with the reason, and otherwise ignored. Publishing runs in its own thread so that a
slow subscriber never stalls physics (messages beyond a bounded queue are dropped, counted).
"""

from __future__ import annotations

import argparse
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from protocols import keys
from protocols.bus import Bus, BusOptions
from protocols.codec import Message, ProtocolError
from protocols.component import run_component
from protocols.joints import ALL_JOINT_IDS, PARTS
from protocols.messages import JointCommand
from protocols.rpc import Request, as_vector
from robot_sim import discrepancy, mjcf, poses
from robot_sim.simulation import DEFAULT_OBJECT_POSITION, SimConfig, Simulation, noisy_joints
from robot_sim.world import ObjectPath

log = logging.getLogger("aicub.sim")

STATE_EVERY = 10  # physics steps per state/truth/skin message: 100 Hz at 1 ms
IMAGE_RATE = 30.0  # Hz of sim time


class Pacer:
    """Keeps sim time at ``rtf`` × wall time; ``rtf=None`` runs free.

    When the simulation falls more than ``max_lag`` (s of wall time) behind, it does not race
    to catch up (that would burst messages); the schedule restarts from now. ``clock`` (s) and
    ``sleep`` are the wall clock's, replaceable for tests.
    """

    def __init__(
        self,
        rtf: float | None,
        max_lag: float = 0.1,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.rtf = rtf
        self.max_lag = max_lag
        self._clock = clock
        self._sleep = sleep
        self.resets = 0
        self._anchor: tuple[float, float] | None = None
        self._window: tuple[float, float] | None = None
        self.achieved: float | None = None

    def wait(self, sim_t: float) -> None:
        """Return when wall time has caught up with sim time ``sim_t`` (s)."""
        now = self._clock()
        self._measure(now, sim_t)
        if self.rtf is None:
            return
        if self._anchor is None:
            self._anchor = (now, sim_t)
        wall0, sim0 = self._anchor
        due = wall0 + (sim_t - sim0) / self.rtf
        if due - now >= 0.001:
            self._sleep(due - now)
        elif now - due > self.max_lag:
            self._anchor = (now, sim_t)
            self.resets += 1

    def _measure(self, now: float, sim_t: float) -> None:
        """The achieved real-time factor over windows of at least 2 s of wall time."""
        if self._window is None:
            self._window = (now, sim_t)
            return
        wall0, sim0 = self._window
        if now - wall0 >= 2.0:
            self.achieved = (sim_t - sim0) / (now - wall0)
            self._window = (now, sim_t)


class Outbox:
    """Publishes from a thread of its own; a full queue drops (and counts) messages."""

    def __init__(self, bus: Bus, size: int = 256) -> None:
        self.bus = bus
        self.dropped = 0
        self._queue: queue.Queue[tuple[str, Message] | None] = queue.Queue(maxsize=size)
        self._thread = threading.Thread(target=self._run, name="sim-outbox", daemon=True)
        self._thread.start()

    def put(self, key: str, message: Message) -> None:
        try:
            self._queue.put_nowait((key, message))
        except queue.Full:
            self.dropped += 1

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            key, message = item
            try:
                self.bus.publish(key, message)
            except Exception:  # a closing session must not kill the thread silently
                log.exception("publishing on %s failed", key)


class SimServer:
    """Wires a Simulation to the bus and runs its physics loop."""

    def __init__(self, bus: Bus, sim: Simulation, rtf: float | None) -> None:
        self.bus = bus
        self.sim = sim
        self.robot = bus.robot
        self.pacer = Pacer(rtf)
        self._inbox: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._outbox = Outbox(bus)
        self._ticks = 0
        self._frames = 0

    # --- bus side (zenoh threads) ----------------------------------------------------------

    def declare(self) -> None:
        for part in PARTS:
            self.bus.subscribe(
                keys.command(self.robot, part),
                JointCommand,
                self._on_command(part),
                validate=lambda _key, cmd, part=part: cmd.check_part(part),
            )
            self.bus.serve(keys.part_rpc(self.robot, part), self._part_rpc(part))
        self.bus.serve(keys.world_rpc(self.robot), self._world_rpc)

    def _on_command(self, part: str) -> Callable[[str, JointCommand], None]:
        def enqueue(_key: str, cmd: JointCommand) -> None:
            self._inbox.put(lambda: self.sim.command(part, cmd))

        return enqueue

    def _in_physics(self, fn: Callable[[], dict[str, Any] | None]) -> Future[dict[str, Any]]:
        """Run ``fn`` in the physics thread between two steps; a future of its reply fields
        and ``t`` (the bus replies when it completes, without holding zenoh's thread)."""
        future: Future[dict[str, Any]] = Future()

        def run() -> None:
            try:
                future.set_result({"t": self.sim.t, **(fn() or {})})
            except Exception as exc:
                future.set_exception(exc)

        self._inbox.put(run)
        return future

    def _part_rpc(self, part: str) -> Callable[[Request], Future[dict[str, Any]]]:
        board = self.sim.controllers[part]
        prefix = f"{self.robot}/{part}/"

        def handle(request: Request) -> Future[dict[str, Any]]:
            if request.op == "info":
                entries = request.optional("log")
                if entries is not None and (
                    isinstance(entries, bool) or not isinstance(entries, int)
                ):
                    raise ProtocolError("info.log: expected an integer number of log entries")

                def info() -> dict[str, Any]:
                    out = board.info() if entries is None else board.info(entries)
                    rejected = self.bus.rejections.snapshot()
                    out["rejections"] = {k: n for k, n in rejected.items() if k.startswith(prefix)}
                    return out

                return self._in_physics(info)
            if request.op == "set_active_source":
                if "source" not in request.args:
                    raise ProtocolError("set_active_source.source: missing (null or '' clears it)")
                source = request.args["source"]
                if source is not None and not isinstance(source, str):
                    raise ProtocolError("set_active_source.source: expected a string or null")

                handover = request.args.get("handover", False)
                if not isinstance(handover, bool):
                    raise ProtocolError("set_active_source.handover: expected true or false")

                def set_source() -> dict[str, Any]:
                    board.set_active_source(source, handover)
                    log.info("%s: active source %s", part, board.active_source or "(anyone)")
                    return {
                        "active_source": board.active_source,
                        "pending_source": board.pending_source,
                    }

                return self._in_physics(set_source)
            if request.op == "home":
                return self._in_physics(lambda: self.sim.home(part))
            raise ProtocolError(
                f"op: unknown operation {request.op!r} (info, set_active_source, home)"
            )

        return handle

    def _world_rpc(self, request: Request) -> Future[dict[str, Any]]:
        sim = self.sim
        op = request.op
        if op == "set_object":
            if "position" in request.args:
                position = request.vector("position", 3)
                return self._in_physics(lambda: sim.set_object(position))
            if "waypoints" in request.args:
                raw = request.args["waypoints"]
                if not isinstance(raw, list):
                    raise ProtocolError("set_object.waypoints: expected a list of 3-vectors")
                waypoints = [
                    as_vector(p, f"set_object.waypoints[{i}]", 3) for i, p in enumerate(raw)
                ]
                times = request.vector("times", len(waypoints))
                return self._in_physics(lambda: sim.set_object_path(waypoints, times))
            raise ProtocolError("set_object: expected 'position' or 'waypoints' with 'times'")
        if op == "set_marker_offset":
            arm = request.string("arm")
            offset = request.vector("offset", 3)
            return self._in_physics(lambda: sim.set_marker_offset(arm, offset))
        if op == "reset":
            raw_pose = request.optional("pose")
            if raw_pose is not None and not isinstance(raw_pose, dict):
                raise ProtocolError("reset.pose: expected a map of joint id → rad")
            try:
                pose = poses.check_pose(raw_pose or {}, "reset.pose")
            except ValueError as exc:
                raise ProtocolError(str(exc)) from None

            def reset() -> dict[str, Any]:
                sim.reset(pose)
                return {"pose": sim.layout.as_mapping(sim.layout.positions(sim.data))}

            return self._in_physics(reset)
        if op == "get_truth":
            return self._in_physics(lambda: sim.truth(0).to_dict())
        if op == "info":
            return self._in_physics(self._world_info)
        raise ProtocolError(
            f"op: unknown operation {op!r} (set_object, set_marker_offset, reset, get_truth, info)"
        )

    def _world_info(self) -> dict[str, Any]:
        sim = self.sim
        cam = sim.camera
        return {
            "discrepancy": sim.config.discrepancy.describe(),
            "encoder_noise_deg": math.degrees(sim.config.encoder_noise),
            "encoder_noise_on": sim.config.encoder_noise_on,
            "camera": {"width": cam.width, "height": cam.height, "K": cam.matrix.ravel().tolist()},
            "marker_offset": {arm: list(v) for arm, v in sim.world.markers.items()},
            "marker_radius": mjcf.MARKER_RADIUS,
            "object_radius": mjcf.OBJECT_RADIUS,
            "object": sim.world.path.position(sim.t).tolist(),
            "rtf": self.pacer.rtf,
            "rtf_achieved": self.pacer.achieved,
            "pacer_resets": self.pacer.resets,
            "dropped_messages": self._outbox.dropped,
            "rejections": {
                k: n for k, n in self.bus.rejections.snapshot().items() if "/world/" in k
            },
        }

    # --- physics thread --------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        self.declare()
        log.info(
            "simulating at rtf %s, cameras %d×%d, discrepancy %s, encoder noise %.2f deg",
            "max" if self.pacer.rtf is None else self.pacer.rtf,
            self.sim.camera.width,
            self.sim.camera.height,
            self.sim.config.discrepancy.describe(),
            math.degrees(self.sim.config.encoder_noise),
        )
        steps = 0
        try:
            while not stop.is_set():
                self._drain_inbox()
                self.sim.step()
                steps += 1
                if steps % STATE_EVERY == 0:
                    self._publish_sensors()
                if self.sim.t + 1e-9 >= self._frames / IMAGE_RATE:
                    self._publish_images()
                self.pacer.wait(self.sim.t)
        finally:
            self._outbox.close()
            self.sim.close()

    def _drain_inbox(self) -> None:
        while True:
            try:
                job = self._inbox.get_nowait()
            except queue.Empty:
                return
            job()

    def _publish_sensors(self) -> None:
        seq = self._ticks
        self._ticks += 1
        for part, state in self.sim.joint_states(seq).items():
            self._outbox.put(keys.state(self.robot, part), state)
        self._outbox.put(keys.world_truth(self.robot), self.sim.truth(seq))
        for arm in ("right", "left"):
            self._outbox.put(keys.skin(self.robot, f"{arm}_hand"), self.sim.touch(arm, seq))

    def _publish_images(self) -> None:
        seq = self._frames
        self._frames += 1
        for eye in ("left", "right"):
            self._outbox.put(keys.camera(self.robot, eye), self.sim.image(eye, seq))


# --- command line ----------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="aicub sim", description="The MuJoCo iCub robot server.")
    parser.add_argument("--rtf", default="1.0", help="real-time factor, or 'max' (default 1.0)")
    parser.add_argument(
        "--discrepancy",
        default="none",
        help=f"body error: a preset ({', '.join(discrepancy.PRESETS)}) or a TOML file",
    )
    parser.add_argument("--seed", type=int, help="seed of the discrepancy and encoder noise")
    parser.add_argument(
        "--encoder-noise-deg", type=float, default=0.0, help="σ of encoder noise (deg)"
    )
    parser.add_argument(
        "--encoder-noise-on",
        nargs="+",
        metavar="PART|PART/JOINT",
        help="the encoders the noise is on (default: every joint)",
    )
    parser.add_argument("--camera-size", default="320x240", choices=sorted(mjcf.CAMERA_SIZES))
    parser.add_argument(
        "--velocity-limit-deg", type=float, default=10.0, help="velocity command clamp (deg/s)"
    )
    parser.add_argument(
        "--ref-speed-limit-deg",
        type=float,
        default=100.0,
        help="position-mode reference speed clamp (deg/s)",
    )
    parser.add_argument(
        "--pose", help="start pose: TOML file of [part] tables of joint = deg (default: seed's)"
    )
    parser.add_argument(
        "--joint",
        action="append",
        default=[],
        metavar="PART/JOINT=DEG",
        help="start pose override (repeatable)",
    )
    parser.add_argument(
        "--object",
        type=float,
        nargs=3,
        default=list(DEFAULT_OBJECT_POSITION),
        metavar=("X", "Y", "Z"),
        help="initial object centre, root frame (m)",
    )
    BusOptions.add_arguments(parser)
    return parser


def config_from_args(args: argparse.Namespace) -> tuple[SimConfig, float | None]:
    """The simulation config and the real-time factor (None: as fast as possible)."""
    if args.rtf == "max":
        rtf = None
    else:
        try:
            rtf = float(args.rtf)
        except ValueError:
            raise ValueError(f"--rtf {args.rtf!r}: expected a number or 'max'") from None
        if not (math.isfinite(rtf) and rtf > 0):
            raise ValueError(f"--rtf {args.rtf!r}: must be positive")
    for name in ("encoder_noise_deg", "velocity_limit_deg", "ref_speed_limit_deg"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"--{name.replace('_', '-')} {value}: must be ≥ 0")
    noise_on = None if args.encoder_noise_on is None else tuple(args.encoder_noise_on)
    noisy_joints(ALL_JOINT_IDS, noise_on)
    try:
        ObjectPath.static(args.object)
    except ProtocolError as exc:
        raise ValueError(f"--object: {exc}") from None
    start = poses.pose_from_toml(args.pose) if args.pose else dict(poses.SEED_START_POSE_DEG)
    start.update(poses.pose_from_assignments(args.joint))
    config = SimConfig(
        camera=mjcf.CameraSpec.named(args.camera_size),
        discrepancy=discrepancy.load(args.discrepancy, args.seed),
        encoder_noise=math.radians(args.encoder_noise_deg),
        encoder_noise_on=noise_on,
        noise_seed=args.seed or 0,
        velocity_limit=math.radians(args.velocity_limit_deg),
        ref_speed_limit=math.radians(args.ref_speed_limit_deg),
        start_pose=poses.radians(start),
        object_position=tuple(args.object),
    )
    return config, rtf


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        config, rtf = config_from_args(args)
    except (ValueError, OSError) as exc:
        parser.error(str(exc))
    options = BusOptions.from_args(args)
    # Build the model before announcing the component, so that "alive" means "serving".
    sim = Simulation(config)
    return run_component("sim", options, lambda bus, stop: SimServer(bus, sim, rtf).run(stop))
