"""``aicub sim``: the MuJoCo iCub on the bus, with the iCub's port layout.

One thread (the main one) owns the :class:`~robot_sim.simulation.Simulation` — MjData and the
renderer — and runs physics at 1 ms of sim time per step, paced to ``--rtf`` × wall time (or
as fast as it can with ``--rtf max``). zenoh callbacks only decode and validate, then enqueue;
rpc handlers wait for the physics thread to run their request between two steps. Published
(every message carries sim time ``t``):

- ``<robot>/<part>/state`` JointState of every part at 100 Hz;
- ``<robot>/cam/left``, ``<robot>/cam/right`` Image at 30 Hz (both eyes at the same ``t``
  and ``seq``), with the intrinsics ``K``;
- ``<robot>/world/truth`` WorldTruth and ``<robot>/skin/{right,left}_hand`` Touch at 100 Hz;
- ``<robot>/world/faults`` SensorFault at each injected fault's onset and end, stamped with
  the physics step it took effect at (an instant of the clock of its own when that is
  between two states).

Served: ``<robot>/<part>/rpc`` (``info``, ``set_active_source``, ``home``) and
``<robot>/world/rpc`` (``set_object``, ``set_marker_offset``, ``reset``, ``get_truth``,
``info``, ``inject_fault``, ``clear_fault``: :mod:`robot_sim.faults`). Bad input on any key
is counted (visible in ``info``), logged at most once a second per key with the reason, and
otherwise ignored. In realtime, publishing runs in its own thread so that a slow subscriber
never stalls physics (messages beyond a bounded queue are dropped, counted); in lockstep the
physics thread publishes itself, since the clock waits for the subscribers anyway and a tick
then goes out without waiting for another thread to wake (docs/PERFORMANCE.md).
"""

from __future__ import annotations

import argparse
import collections
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

from protocols import keys
from protocols.arguments import number_above
from protocols.bus import Bus, BusOptions
from protocols.codec import Message, ProtocolError
from protocols.component import run_component
from protocols.joints import ALL_JOINT_IDS, PARTS
from protocols.keys import clock_done, clock_member, clock_rpc, clock_tick
from protocols.lockstep import CLOCK_MODES, DEFAULT_PARTICIPANT_TIMEOUT, ClockError
from protocols.messages import ClockDone, ClockTick, JointCommand, watermark_fields
from protocols.rpc import Request
from protocols.services import (
    CLOCK_RPC,
    PART_RPC,
    WORLD_RPC,
    ClearFault,
    ClockJoin,
    ClockLeave,
    ClockPause,
    ClockResume,
    ClockStatus,
    ClockStep,
    GetTruth,
    Home,
    InjectFault,
    PartInfo,
    Reset,
    SetActiveSource,
    SetMarkerOffset,
    SetObject,
    WorldInfo,
)
from robot_sim import discrepancy, mjcf, poses
from robot_sim.clock import Barrier, CommandSchedule, StepBudget
from robot_sim.simulation import DEFAULT_OBJECT_POSITION, SimConfig, Simulation, noisy_joints
from robot_sim.world import ObjectPath

log = logging.getLogger("aicub.sim")

STATE_EVERY = 10  # physics steps per state/truth/skin message: 100 Hz at 1 ms
IMAGE_RATE = 30.0  # Hz of sim time
#: Lockstep time model defaults (s of sim time), chosen so that an image's render to the
#: command it leads to applied is 33 ms at the median, as measured in realtime mode: 10 ms
#: to the observation, 10 ms on average to the next controller tick, 13 ms to the robot.
DEFAULT_COMMAND_LATENCY = 0.013
DEFAULT_OBSERVATION_LATENCY = 0.010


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


class CpuAccount:
    """CPU seconds of one thread by activity (``time.thread_time``: this thread only, not the
    renderer's own threads), charged as each activity ends."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._mark: float | None = None

    def charge(self, activity: str) -> None:
        """The thread's CPU since the previous charge goes to ``activity``."""
        now = time.thread_time()
        if self._mark is not None:
            self.seconds[activity] = self.seconds.get(activity, 0.0) + now - self._mark
        self._mark = now


#: One instant's messages: (key, message) pairs, published in this order.
Batch = list[tuple[str, Message]]


class Outbox:
    """Publishes the robot's messages, one instant's at a time.

    In realtime from a thread of its own, so that a slow subscriber never stalls physics: a
    full queue drops (and counts) them. In lockstep (the bus keeps a ledger: every message
    numbered, so that a tick counts what went before it) in the caller's thread, at once: the
    clock waits for the subscribers anyway, so a link that blocks stalls the world either way,
    and a thread handing on the tick cost every member's tick 0.6 ms of wall time (median;
    1.7 ms at p90) before it went out.

    **After a cut, the present, not the backlog.** A put that blocks for ``cut_after`` wall
    seconds or more means the link is gone (a pulled cable, a router away): zenoh's queue is
    full and so, soon, is this one. In realtime, once the put returns (the link is back), the
    rest of that instant and every queued instant older than ``STALE_INSTANTS`` state periods
    before the newest are dropped and counted in ``stale_dropped``, so that the controllers
    resume on current states instead of stepping through a second-old backlog. Under load a
    put never blocks that long, and nothing is dropped.
    """

    #: Queued instants (10 ms of sim time apart) kept after a cut: the newest two.
    STALE_INSTANTS = 2

    def __init__(self, bus: Bus, size: int = 64, cut_after: float = 0.5) -> None:
        self.bus = bus
        self.cut_after = cut_after
        self.dropped = 0
        self.stale_dropped = 0
        #: In the caller's thread (lockstep), or from the outbox's own.
        self.inline = bus.ledger is not None
        #: The publishing thread's CPU (none when inline).
        self.cpu = CpuAccount()
        #: Instants to publish, None to stop.
        self._queue: queue.Queue[Batch | None] = queue.Queue(maxsize=size)
        self._thread: threading.Thread | None = None
        if not self.inline:
            self._thread = threading.Thread(target=self._run, name="sim-outbox", daemon=True)
            self._thread.start()

    def put(self, messages: Batch) -> None:
        """Publish (key, message) pairs in this order: queued, or when inline at once."""
        if self.inline:
            for key, message in messages:
                self._publish(key, message)
            return
        try:
            self._queue.put_nowait(list(messages))
        except queue.Full:
            self.dropped += len(messages)

    def put_tick(self, key: str, message: Message) -> None:
        """Publish the clock's own traffic (a tick: lockstep, so inline), after everything
        put before it."""
        self._publish(key, message)

    def close(self) -> None:
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(timeout=5.0)

    def _publish(self, key: str, message: Message) -> None:
        try:
            self.bus.publish(key, message)
        except Exception:  # a closing session must not kill the robot silently
            log.exception("publishing on %s failed", key)

    def _run(self) -> None:
        pending: collections.deque[Batch | None] = collections.deque()
        while (batch := pending.popleft() if pending else self._queue.get()) is not None:
            self.cpu.charge("waiting")
            for i, (key, message) in enumerate(batch):
                blocked = time.monotonic()
                self._publish(key, message)
                blocked = time.monotonic() - blocked
                if blocked >= self.cut_after:
                    pending.extend(self._after_cut(blocked, batch[i + 1 :]))
                    break
            self.cpu.charge("publishing")

    def _after_cut(self, blocked: float, rest: Batch) -> list[Batch | None]:
        """After a put blocked ``blocked`` s with ``rest`` of its instant unsent: what to send
        next, the newest :attr:`STALE_INSTANTS` instants of ``rest`` and the queue (then None
        if the outbox is closing); the older ones are dropped and counted."""
        instants = [rest] if rest else []
        closing = False
        while not closing:
            try:
                batch = self._queue.get_nowait()
            except queue.Empty:
                break
            if batch is None:
                closing = True
            else:
                instants.append(batch)
        stale, kept = instants[: -self.STALE_INSTANTS], instants[-self.STALE_INSTANTS :]
        if stale:
            count = sum(len(b) for b in stale)
            self.stale_dropped += count
            log.warning(
                "a put blocked %.2f s (the link was cut): dropped %d messages of sim t %.3f to "
                "%.3f s, publishing on from %.3f s",
                blocked,
                count,
                stale[0][0][1].t,
                stale[-1][0][1].t,
                kept[0][0][1].t,
            )
        return [*kept, None] if closing else list(kept)


@dataclass(frozen=True)
class ClockConfig:
    """How the robot keeps time: ``realtime`` paced to ``rtf``, or ``lockstep`` with its
    participants (:mod:`protocols.lockstep`); latencies in s of sim time."""

    mode: str = "realtime"
    command_latency: float = DEFAULT_COMMAND_LATENCY
    observation_latency: float = DEFAULT_OBSERVATION_LATENCY
    participant_timeout: float = DEFAULT_PARTICIPANT_TIMEOUT
    paused: bool = False

    @property
    def lockstep(self) -> bool:
        return self.mode == "lockstep"


class SimServer:
    """Wires a Simulation to the bus and runs its physics loop."""

    def __init__(
        self, bus: Bus, sim: Simulation, rtf: float | None, clock: ClockConfig | None = None
    ) -> None:
        self.bus = bus
        self.sim = sim
        self.robot = bus.robot
        self.pacer = Pacer(rtf)
        self.clock = clock or ClockConfig()
        self.budget = StepBudget(paused=self.clock.paused)
        self.barrier = Barrier(self.clock.participant_timeout)
        self.schedule = CommandSchedule()
        if self.clock.lockstep:
            bus.lockstep("sim")
        self._inbox: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._outbox = Outbox(bus)
        self._ticks = 0
        self._frames = 0
        self._instants = 0
        self._ticks_sent = 0
        self.stale_commands = 0
        self._missing_since: float | None = None
        self._step_waiters: list[Future[dict[str, Any]]] = []
        self._clear_until = -math.inf
        #: Wall seconds physics waited for each member (for ``status``: who slows the robot).
        self.waited: dict[str, float] = {}
        #: The physics thread's CPU: stepping, rendering, sensors, publishing (in realtime:
        #: queueing for the outbox's thread), and the rest (requests, commands, the clock,
        #: pacing).
        self.cpu = CpuAccount()

    # --- bus side (zenoh threads) ----------------------------------------------------------

    def declare(self) -> None:
        for part in PARTS:
            self.bus.subscribe(
                keys.commands(self.robot, part),
                JointCommand,
                self._on_command(part),
                validate=lambda key, cmd: keys.check_command(key, cmd),
            )
            self.bus.serve(keys.part_rpc(self.robot, part), self._part_rpc(part))
        self.bus.serve(keys.world_rpc(self.robot), self._world_rpc)
        self.bus.serve(clock_rpc(self.robot), self._clock_rpc)
        if self.clock.lockstep:
            self.bus.subscribe(
                clock_done(self.robot, "*"),
                ClockDone,
                self._received_done,
            )
            self._members_watch = self.bus.session.liveliness().declare_subscriber(
                clock_member(self.robot, "*"), self._on_member_token
            )

    def _on_command(self, part: str) -> Callable[[str, JointCommand], None]:
        def enqueue(key: str, cmd: JointCommand) -> None:
            if self.clock.lockstep:
                self._inbox.put(lambda: self._schedule_command(key, part, cmd))
            else:
                self._inbox.put(lambda: self.sim.command(part, cmd))

        return enqueue

    def _schedule_command(self, key: str, part: str, cmd: JointCommand) -> None:
        """Lockstep: hold a command until its tick plus the command latency."""
        at = cmd.t + self.clock.command_latency
        if at < self.sim.t - 1e-9:
            self.stale_commands += 1
            self.bus.rejections.reject(
                key,
                f"t: {cmd.t:.6f} s is a time already past (applied at t + "
                f"{self.clock.command_latency * 1e3:.0f} ms, the robot is at {self.sim.t:.6f} s)",
            )
            return
        handing_over = self.sim.controllers[part].pending_source == cmd.source
        self.schedule.add(at, lambda: self.sim.command(part, cmd), cmd.source, handing_over)

    def _received_done(self, key: str, done: ClockDone) -> None:
        arrived = time.monotonic()  # the member's answer ends here, not when physics looks
        self._inbox.put(lambda: self._on_done(key, done, arrived))

    def _on_done(self, key: str, done: ClockDone, arrived: float) -> None:
        try:
            if key != clock_done(self.robot, done.name):
                raise ProtocolError(f"name: {done.name!r} on another participant's key")
            self.barrier.done(done, arrived)
            self._clear_until = -math.inf  # its commands must be here before they are due
            self._send_ticks()  # a tick may have waited for it
        except ProtocolError as exc:
            self.bus.rejections.reject(key, str(exc))

    def _on_member_token(self, sample: Any) -> None:
        import zenoh

        if sample.kind != zenoh.SampleKind.DELETE:
            return
        name = str(sample.key_expr).rsplit("/", 1)[-1]

        def lose() -> None:
            if self.barrier.lose(name):
                log.warning("%s is gone (t=%.3f s): not waiting for it any more", name, self.sim.t)
                self._send_ticks()

        self._inbox.put(lose)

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
            match PART_RPC.parse(request):
                case PartInfo(log=entries):

                    def info() -> dict[str, Any]:
                        out = board.info() if entries is None else board.info(entries)
                        rejected = self.bus.rejections.snapshot()
                        out["rejections"] = {
                            k: n for k, n in rejected.items() if k.startswith(prefix)
                        }
                        return out

                    return self._in_physics(info)
                case SetActiveSource(source=source, handover=handover):

                    def set_source() -> dict[str, Any]:
                        board.set_active_source(source, handover)
                        log.info("%s: active source %s", part, board.active_source or "(anyone)")
                        return {
                            "active_source": board.active_source,
                            "pending_source": board.pending_source,
                        }

                    return self._in_physics(set_source)
                case Home():
                    return self._in_physics(lambda: self.sim.home(part))
            raise AssertionError(f"{request.op} is declared but not served")

        return handle

    def _world_rpc(self, request: Request) -> Future[dict[str, Any]]:
        sim = self.sim
        match WORLD_RPC.parse(request):
            case SetObject(position=list() as position):
                return self._in_physics(lambda: sim.set_object(position))
            case SetObject(waypoints=list() as waypoints, times=list() as times):
                return self._in_physics(lambda: sim.set_object_path(waypoints, times))
            case SetMarkerOffset(arm=arm, offset=offset):
                return self._in_physics(lambda: sim.set_marker_offset(arm, offset))
            case Reset(pose=pose):

                def reset() -> dict[str, Any]:
                    sim.reset(pose or {})
                    return {"pose": sim.layout.as_mapping(sim.layout.positions(sim.data))}

                return self._in_physics(reset)
            case GetTruth():
                return self._in_physics(lambda: sim.truth(0).to_dict())
            case WorldInfo():
                return self._in_physics(self._world_info)
            case InjectFault() as fault:
                return self._in_physics(lambda: {"id": sim.faults.inject(fault)})
            case ClearFault(id=fault_id):
                return self._in_physics(lambda: {"cleared": sim.faults.clear(fault_id)})
        raise AssertionError(f"{request.op} is declared but not served")

    def _clock_rpc(self, request: Request) -> Future[dict[str, Any]]:
        match CLOCK_RPC.parse(request):
            case ClockStatus():
                return self._in_physics(self._clock_status)
            case ClockPause():
                return self._in_physics(self._pause)
            case ClockResume():
                return self._in_physics(lambda: (self.budget.resume(), self._clock_status())[1])
            case ClockStep(steps=steps, seconds=seconds, wait=wait):
                n = steps if steps is not None else max(1, round(seconds / self.sim.dt))
                if not wait:
                    return self._in_physics(lambda: (self.budget.step(n), self._clock_status())[1])
                done: Future[dict[str, Any]] = Future()

                def step_and_wait() -> None:
                    self.budget.step(n)
                    self._step_waiters.append(done)

                self._inbox.put(step_and_wait)
                return done
            case ClockJoin() as join:
                self._require_lockstep("join")
                return self._in_physics(lambda: self._join(join))
            case ClockLeave(name=name, session=session):
                self._require_lockstep("leave")
                return self._in_physics(lambda: self._leave(name, session))
        raise AssertionError("every declared operation is handled")  # pragma: no cover

    def _leave(self, name: str, session: str) -> dict[str, Any]:
        left = self.barrier.leave(name, session)
        self._send_ticks()  # a held tick may have waited for it
        return {"left": left}

    def _pause(self) -> dict[str, Any]:
        """Pause; the reply says whether the clock was paused already (so that whoever
        paused it for a while knows whether to resume it after)."""
        before = self.budget.paused
        self.budget.pause()
        return {**self._clock_status(), "paused_before": before}

    def _require_lockstep(self, op: str) -> None:
        if not self.clock.lockstep:
            raise ClockError(f"{op}: the robot's clock is realtime (start it --clock lockstep)")

    def _join(self, join: ClockJoin) -> dict[str, Any]:
        self.barrier.join(
            join.name,
            join.session,
            join.lookahead,
            self.sim.t,
            join.period,
            tuple(join.keys or ()),
            join.hang_timeout,
            tuple(join.reads or ()),
            join.output_latency,
        )
        log.info(
            "%s joined the clock at t=%.3f s (lookahead %.3f s, instants: every %s on %s%s)",
            join.name,
            self.sim.t,
            join.lookahead,
            f"{join.period:g} s" if join.period else "instant",
            ", ".join(join.keys or ()) or "anything",
            f"; reads {', '.join(join.reads)}" if join.reads else "",
        )
        return self._watermark_fields()

    def _watermark_fields(self) -> dict[str, Any]:
        """Everything reported so far: the members' dones and what this robot queued."""
        watermark = dict(self.barrier.watermark)
        ledger = self.bus.ledger
        if ledger is not None:
            watermark.update({("sim", key): n for key, n in ledger.sent().items()})
        return watermark_fields(watermark)

    def _clock_status(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "mode": self.clock.mode,
            "paused": self.budget.paused,
            "steps_left": self.budget.steps_left,
            "timestep": self.sim.dt,
            "command_latency": self.clock.command_latency,
            "observation_latency": self.clock.observation_latency,
            "participant_timeout": self.clock.participant_timeout,
            "rtf": self.pacer.rtf,
            "rtf_achieved": self.pacer.achieved,
            "instants": self._instants,
            "rejections": {
                k: n for k, n in self.bus.rejections.snapshot().items() if "/clock/" in k
            },
        }
        if self.clock.lockstep:
            out.update(self.barrier.status(self.sim.t + self.sim.dt))
            out["waited_s"] = {name: round(s, 3) for name, s in sorted(self.waited.items())}
            out["stale_commands"] = self.stale_commands
            out["scheduled_commands"] = len(self.schedule)
        return out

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
            "faults": sim.faults.describe(),
            "object_radius": mjcf.OBJECT_RADIUS,
            "object": sim.world.path.position(sim.t).tolist(),
            "rtf": self.pacer.rtf,
            "rtf_achieved": self.pacer.achieved,
            "pacer_resets": self.pacer.resets,
            "dropped_messages": self._outbox.dropped,
            "stale_dropped": self._outbox.stale_dropped,
            "cpu_s": self.cpu_seconds(),
            "clock": self._clock_status(),
            "rejections": {
                k: n for k, n in self.bus.rejections.snapshot().items() if "/world/" in k
            },
        }

    def cpu_seconds(self) -> dict[str, float]:
        """CPU seconds so far of the physics and publishing threads (realtime only), by
        activity."""
        return {
            **{f"physics thread: {k}": v for k, v in self.cpu.seconds.items()},
            **{f"publishing thread: {k}": v for k, v in dict(self._outbox.cpu.seconds).items()},
        }

    # --- physics thread --------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        self.declare()
        log.info(
            "simulating at rtf %s, clock %s%s, cameras %d×%d, discrepancy %s, encoder noise "
            "%.2f deg",
            "max" if self.pacer.rtf is None else self.pacer.rtf,
            self.clock.mode,
            " (paused)" if self.budget.paused else "",
            self.sim.camera.width,
            self.sim.camera.height,
            self.sim.config.discrepancy.describe(),
            math.degrees(self.sim.config.encoder_noise),
        )
        steps = 0
        lockstep, sim, budget, charge = self.clock.lockstep, self.sim, self.budget, self.cpu.charge
        try:
            # Everything between two charges goes to the activity of the second: from the
            # last step's publishing to the next step, "requests and clock".
            while not stop.is_set():
                self._drain_inbox()
                if not budget.allows():
                    self._answer_step_waiters()
                    self.barrier.hold_timers()  # paused: nobody is holding the world back
                    self._wait_inbox(0.05)
                    continue
                if lockstep:
                    if not self._wait_barrier(stop):
                        continue
                    self.schedule.run_due(sim.t)
                charge("requests and clock")
                sim.step()
                budget.took_step()
                steps += 1
                charge("physics")
                published = self._publish_faults()
                if steps % STATE_EVERY == 0:
                    published += self._publish_sensors()
                t = sim.t
                if t + 1e-9 >= self._frames / IMAGE_RATE:
                    published += self._publish_images()
                if published:
                    self._instant_published(tuple(published))
                self.pacer.wait(t)
        finally:
            self._outbox.close()
            self.sim.close()

    def _answer_step_waiters(self) -> None:
        """Paused after a ``step`` with ``wait``: reply once every member has finished the
        instant reached (in lockstep), so that what it published is out."""
        if not self._step_waiters:
            return
        if self.clock.lockstep and not self.barrier.finished():
            return
        status = {"t": self.sim.t, **self._clock_status()}
        for waiter in self._step_waiters:
            waiter.set_result(status)
        self._step_waiters.clear()

    def _instant_published(self, published: tuple[str, ...]) -> None:
        """Everything stamped now is out (on the keys ``published``): in lockstep, the tick
        that says so, naming the members whose instant it is."""
        self._instants += 1
        if not self.clock.lockstep:
            return
        self.barrier.issued(self.sim.t, published)
        self._clear_until = -math.inf
        self._send_ticks()

    def _send_ticks(self) -> None:
        """Lockstep: publish the ticks the barrier releases (those whose members' reads are
        finished), each with the watermark of everything reported by then."""
        for t, due in self.barrier.release():
            self._ticks_sent += 1
            self._outbox.put_tick(
                clock_tick(self.robot),
                ClockTick(
                    t=t,
                    seq=self._ticks_sent,
                    members=sorted(self.barrier.members),
                    due=sorted(due),
                    **self._watermark_fields(),
                    command_latency=self.clock.command_latency,
                    observation_latency=self.clock.observation_latency,
                ),
            )

    def _wait_barrier(self, stop: threading.Event) -> bool:
        """Lockstep: whether physics may take its next step (False: look at the inbox and
        the stop flag again). Waits while a member has not finished an instant it must, or
        the commands the members reported have not all arrived here. Once clear, physics
        may run to the barrier's horizon until the next instant is issued or a done changes
        the watermark."""
        until = self.sim.t + self.sim.dt
        if until <= self._clear_until:
            return True
        blocking = self.barrier.blocking(until)
        if blocking:
            dropped = self.barrier.expire(until, blocking)
            for name in dropped:
                log.warning(
                    "stopped waiting for %s at t=%.3f s: no done within %.1f s (it joins again "
                    "when it is back)",
                    name,
                    self.sim.t,
                    self.clock.participant_timeout,
                )
            if dropped:
                self._send_ticks()  # a held tick may have waited for one let go
            started = time.monotonic()
            self._wait_inbox(0.05)
            waited = time.monotonic() - started
            for name in blocking:  # wall time the robot stood still for each
                self.waited[name] = self.waited.get(name, 0.0) + waited
            return False
        ledger = self.bus.ledger
        assert ledger is not None  # lockstep declares it
        missing = ledger.wait(self.barrier.watermark, timeout=0.05)
        if missing and not stop.is_set():
            # Reported but not here: in flight, or lost with a dead sender after its done.
            if self._missing_since is None:
                self._missing_since = time.monotonic()
            if time.monotonic() - self._missing_since <= self.clock.participant_timeout:
                return False
            log.warning(
                "t=%.3f s: going on without %s (reported, never delivered)",
                self.sim.t,
                ", ".join(f"{p}:{k}#{n}" for (p, k), n in sorted(missing.items())),
            )
            ledger.set_baseline(self.barrier.watermark)
        self._missing_since = None
        self._clear_until = self.barrier.horizon()
        self._drain_inbox()  # the commands just counted in (a done among them clears it)
        return True

    def _wait_inbox(self, timeout: float) -> None:
        try:
            job = self._inbox.get(timeout=timeout)
        except queue.Empty:
            return
        job()

    def _drain_inbox(self) -> None:
        inbox = self._inbox
        while not inbox.empty():  # (physics takes from it alone: not empty stays so)
            inbox.get_nowait()()

    def _publish_faults(self) -> list[str]:
        """Queue (in lockstep: publish) the faults' onsets and ends at this step (first, so
        that they come before the readings they change); returns their key once if any."""
        events = self.sim.update_faults()
        if not events:
            return []
        key = keys.world_faults(self.robot)
        for event in events:
            log.info("t=%.3f s: fault %d (%s) %s", event.t, event.id, event.kind, event.phase)
        self._put([(key, event) for event in events], activity="physics")
        return [key]

    def _publish_sensors(self) -> list[str]:
        """Queue (in lockstep: publish) the joint states, the truth and the contacts; returns
        their keys."""
        seq = self._ticks
        self._ticks += 1
        out = [
            (keys.state(self.robot, part), state)
            for part, state in self.sim.joint_states(seq).items()
        ]
        out.append((keys.world_truth(self.robot), self.sim.truth(seq)))
        for arm in ("right", "left"):
            out.append((keys.skin(self.robot, f"{arm}_hand"), self.sim.touch(arm, seq)))
        return self._put(out, activity="sensors")

    def _publish_images(self) -> list[str]:
        """Queue (in lockstep: publish) both eyes' images; returns their keys."""
        seq = self._frames
        self._frames += 1
        eyes = [keys.camera(self.robot, eye) for eye in ("left", "right")]
        images = [
            (key, self.sim.image(eye, seq))
            for eye, key in zip(("left", "right"), eyes, strict=True)
        ]
        return self._put(images, activity="rendering")

    def _put(self, messages: Batch, activity: str) -> list[str]:
        """Hand ``messages`` to the outbox (in lockstep: publish them); returns their keys.
        The physics thread's CPU so far goes to ``activity``, the handing on to publishing."""
        self.cpu.charge(activity)
        self._outbox.put(messages)
        self.cpu.charge("publishing")
        return [key for key, _ in messages]


# --- command line ----------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="aicub sim", description="The MuJoCo iCub robot server.")
    parser.add_argument("--rtf", default="1.0", help="real-time factor, or 'max' (default 1.0)")
    clock = parser.add_argument_group("clock")
    clock.add_argument(
        "--clock",
        choices=CLOCK_MODES,
        default="realtime",
        help="realtime: paced to --rtf whoever keeps up; lockstep: sim time advances only when "
        "every participant is done (deterministic; --rtf is then a ceiling)",
    )
    clock.add_argument(
        "--command-latency-ms",
        type=number_above(0.0, inclusive=True),
        default=DEFAULT_COMMAND_LATENCY * 1e3,
        help="lockstep: a command of tick t is applied at t + this (default 13)",
    )
    clock.add_argument(
        "--observation-latency-ms",
        type=number_above(0.0, inclusive=True),
        default=DEFAULT_OBSERVATION_LATENCY * 1e3,
        help="lockstep: an observation of images rendered at t is used from t + this (default 10)",
    )
    clock.add_argument(
        "--participant-timeout",
        type=number_above(0.0),
        default=DEFAULT_PARTICIPANT_TIMEOUT,
        metavar="S",
        help="lockstep: wall seconds to wait for a participant before going on without it "
        "(default 2)",
    )
    clock.add_argument(
        "--paused", action="store_true", help="start with the clock paused (aicub clock resume)"
    )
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


def clock_from_args(args: argparse.Namespace) -> ClockConfig:
    return ClockConfig(
        mode=args.clock,
        command_latency=args.command_latency_ms / 1e3,
        observation_latency=args.observation_latency_ms / 1e3,
        participant_timeout=args.participant_timeout,
        paused=args.paused,
    )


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
    clock = clock_from_args(args)
    return run_component(
        "sim", options, lambda bus, stop: SimServer(bus, sim, rtf, clock).run(stop)
    )
