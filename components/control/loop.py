"""The process shell around a controller: bus in, one update per period of sim time, bus out.

Subscribes to the states of the controller's parts (``<robot>/<part>/state``) and, as asked,
the hand's observation key (``vision/hand``, ``vision/hand_left``), ``vision/object``, the
controller's target key and the palm's skin. The clock is the robot's: a tick is due when
every part has reported a state at least one period T after the last tick (states come at
100 Hz, so at T = 20 ms every other state). The wall clock is only used to wait. The inputs
wait in the loop's :class:`~protocols.bus.Inbox` until its thread takes them: when the state of
the part the robot publishes last may call for a tick (that one subscription is a callback,
which wakes the loop), at least every 50 ms, and in lockstep before each tick. So no Python
runs per message in zenoh's threads (~45 µs of CPU each) but for that one state. At each tick
it hands the latest inputs to the controller and publishes the command, one JointCommand per
part with ``source`` = the controller's name, and the Belief on ``controllers/<name>/belief``
(so a Belief means "running, with a state estimate"): the controller's own, or, when it
returned a Command alone, :func:`~components.control.controller.joint_belief`. A controller
that raises (in ``reset`` or ``update``) or returns something else is logged with the
traceback (at most once a second, the failures counted), and nothing is sent for that tick;
the loop goes on.

In lockstep (``clock``, a :class:`~protocols.lockstep.Participant`) the robot's ticks drive the
loop instead: at each one every input due has arrived, the controller steps if a period is
due, and the tick is reported done after the command went out. The robot may run up to the
command latency ahead (the controller's lookahead: its command of tick t is applied only at
t + that), so what a tick sees is chosen by time, not by arrival: the robot's states and
contacts stamped up to the tick (later ones wait for their tick), observations the newest
whose images are older than the clock's observation latency, targets the newest stamped
before the tick.

The loop also serves the controller's runtime parameters on ``controllers/<name>/params``
(:mod:`components.control.parameters`): changes accepted there are applied just before a
tick's update, each published on ``controllers/<name>/param_changes`` stamped with that tick.

A part's state time going backwards means the robot restarted: the stored states,
observations and contacts are dropped, and once a fresh set of states is in, the controller
is reset to those encoders (the target, if any, stays). Bad input is counted and logged by
the bus (wrong schema, unknown joints, a target in the wrong space) and otherwise ignored.

A controller process (``aicub arm``, ``aicub head``, ``aicub control``) is
:func:`run_controller` around its controller.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from components.control.controller import Command, Controller, Inputs, Output, joint_belief
from components.control.parameters import ParameterServer
from components.history import JointHistory
from protocols import keys
from protocols.bus import Bus, BusOptions, Inbox
from protocols.codec import ProtocolError
from protocols.component import Lifecycle, run_component
from protocols.joints import PARTS, joint_id, split_joint_id
from protocols.lockstep import VISION_MEMBER, LatestVisible, Participant
from protocols.messages import JointCommand, JointState, Observation, Target, Touch

log = logging.getLogger("aicub.control")

#: A tick is due this much (s of sim time) before a full period, so rounding never skips one.
TICK_TOLERANCE = 0.001
#: A palm contact older than this (s of sim time) no longer counts.
TOUCH_MAX_AGE = 0.1
#: Wall-clock seconds without a complete set of states before the shell says so.
STALL_WARNING = 2.0
#: Wall-clock seconds between two logged tracebacks of a failing controller.
FAILURE_LOG_INTERVAL = 1.0


def commands_by_part(
    command: Command, t: float, seq: int, source: str
) -> list[tuple[str, JointCommand]]:
    """The command split into (part, JointCommand) pairs, joints in the command's order."""
    names: dict[str, list[int]] = {}
    for k, jid in enumerate(command.joints):
        part, _ = split_joint_id(jid)
        names.setdefault(part, []).append(k)
    out = []
    for part, index in names.items():
        out.append(
            (
                part,
                JointCommand(
                    t=t,
                    seq=seq,
                    source=source,
                    mode=command.mode,
                    names=[split_joint_id(command.joints[k])[1] for k in index],
                    values=[float(command.values[k]) for k in index],
                    ref_speed=None
                    if command.ref_speed is None
                    else [float(command.ref_speed[k]) for k in index],
                ),
            )
        )
    return out


class ControlLoop:
    """Runs ``controller`` as the component ``name`` on ``bus``.

    ``hand_key`` and ``object_key`` are the observation keys it feeds as ``Inputs.hand`` and
    ``Inputs.object``, ``target_space`` the space of the targets it accepts on its target key,
    ``touch_hand`` the skin it feeds as ``Inputs.touch`` (each None: not listened to).
    """

    def __init__(
        self,
        bus: Bus,
        controller: Controller,
        name: str,
        hand_key: str | None = None,
        object_key: str | None = None,
        target_space: str | None = None,
        touch_hand: str | None = None,
        clock: Participant | None = None,
    ) -> None:
        self.bus = bus
        self.controller = controller
        self.name = name
        self.hand_key = hand_key
        self.object_key = object_key
        self.target_space = target_space
        self.touch_hand = touch_hand
        self.clock = clock
        self.parameters = ParameterServer(controller, name)
        self._cond = threading.Condition()
        self._states: dict[str, JointState] = {}
        # Realtime until the clock's model is known (latency None: the newest received).
        self._hand: LatestVisible[Observation] = LatestVisible(None)
        self._object: LatestVisible[Observation] = LatestVisible(None)
        self._target: LatestVisible[Target] = LatestVisible(None)
        self._touch: Touch | None = None
        #: Every input but the trigger's state (realtime) waits here until the loop takes it.
        self.inbox = Inbox()
        #: Realtime: the state of the part the robot publishes last wakes the loop (its
        #: callback rings); the other inputs wait in the inbox until a wake takes them.
        self._trigger = [p for p in PARTS if p in controller.parts][-1]
        self._rung = False
        #: Lockstep: the robot's messages stamped after the tick being handled, in arrival
        #: order (stamp, the store to run at their tick).
        self._early: list[tuple[float, Callable[[], None]]] = []
        #: The encoders of each tick time; ticks only go back when the robot restarted.
        self._history = JointHistory(restart_gap=0.0)
        self._ids: dict[str, tuple[list[str], tuple[str, ...]]] = {}
        self._last_tick: float | None = None
        self._seq = 0
        self.ticks = 0
        self.restarts = 0
        self.failures = 0
        self._failures_logged = 0
        self._failure_logged_at = -FAILURE_LOG_INTERVAL

    # --- input -----------------------------------------------------------------------------

    def subscribe(self) -> None:
        """Every input goes into the loop's inbox, taken by the loop's thread when it wakes:
        in lockstep at each tick; in realtime when the trigger part's state may call for a
        tick (that subscription alone is a callback, and wakes it), and at least every 50 ms."""
        robot, inbox = self.bus.robot, self.inbox
        for part in self.controller.parts:
            self.bus.subscribe(
                keys.state(robot, part),
                JointState,
                lambda _k, msg, part=part: self._on_state(part, msg),
                validate=lambda _k, msg, part=part: _check_state(part, msg),
                inbox=None if self.clock is None and part == self._trigger else inbox,
            )
        if self.hand_key is not None:
            self.bus.subscribe(
                self.hand_key, Observation, lambda _k, m: self._add(self._hand, m), inbox=inbox
            )
        if self.object_key is not None:
            self.bus.subscribe(
                self.object_key, Observation, lambda _k, m: self._add(self._object, m), inbox=inbox
            )
        if self.target_space is not None:
            self.bus.subscribe(
                keys.target(self.name),
                Target,
                lambda _k, m: self._add(self._target, m),
                validate=self._check_target,
                inbox=inbox,
            )
        if self.touch_hand is not None:
            self.bus.subscribe(
                keys.skin(robot, self.touch_hand),
                Touch,
                lambda _k, m: self._on_touch(m),
                inbox=inbox,
            )
        self.bus.serve(keys.params(self.name), self.parameters.handle)

    def _check_target(self, _key: str, target: Target) -> None:
        if target.space != self.target_space:
            raise ProtocolError(
                f"space: a {target.space} target for a controller in {self.target_space}"
            )

    def _add(self, stream: LatestVisible, message: object) -> None:
        with self._cond:
            stream.add(message)

    def _on_touch(self, touch: Touch) -> None:
        with self._cond:
            if self.clock is not None:
                self._early.append((touch.t, lambda: setattr(self, "_touch", touch)))
            else:
                self._touch = touch

    def _on_state(self, part: str, state: JointState) -> None:
        with self._cond:
            if self.clock is not None:
                self._early.append((state.t, lambda: self._store_state(part, state)))
            else:
                self._store_state(part, state)
                # Wake the loop only when there may be work: the other parts' states of the
                # same instant were published before this one.
                if part == self._trigger and self._calls_for_tick(state.t):
                    self._rung = True
                    self._cond.notify()

    def _admit_until(self, t: float) -> None:
        """Lockstep: store the robot's messages stamped up to tick ``t``, in arrival order.
        Any stamped far beyond it are from before a robot restart (the robot is never more
        than the command latency ahead): dropped."""
        due = [store for stamp, store in self._early if stamp <= t + 1e-9]
        self._early = [
            (stamp, store) for stamp, store in self._early if t + 1e-9 < stamp <= t + 1.0
        ]
        for store in due:
            store()

    def _store_state(self, part: str, state: JointState) -> None:
        previous = self._states.get(part)
        if previous is not None and state.t < previous.t - 1e-9:
            log.warning(
                "%s state time went back (%.3f → %.3f s): robot restarted",
                part,
                previous.t,
                state.t,
            )
            self._states.clear()
            # Observations and contacts of the previous run describe another robot state.
            self._hand.clear()
            self._object.clear()
            self._touch = None
        self._states[part] = state

    # --- the loop ----------------------------------------------------------------------------

    def run(self, stop: Lifecycle) -> None:
        """Step until ``stop`` is set (call :meth:`subscribe` first). The controller runs in
        this thread; the bus callbacks only store messages."""
        if self.clock is not None:
            self._run_lockstep(self.clock, stop)
            return
        last_progress = time.monotonic()
        warned = False
        while not stop.is_set():
            with self._cond:
                if not self._rung:
                    self._cond.wait(0.05)
                self._rung = False
            self.inbox.take()
            with self._cond:
                inputs = self._due_inputs()
            if inputs is None:
                if not warned and time.monotonic() - last_progress > STALL_WARNING:
                    missing = [p for p in self.controller.parts if p not in self._states]
                    log.warning(
                        "no complete robot state for %.0f s (missing: %s)",
                        STALL_WARNING,
                        ", ".join(missing) or "none, time stands still",
                    )
                    warned = True
                continue
            last_progress, warned = time.monotonic(), False
            self._step(inputs)

    def _run_lockstep(self, clock: Participant, stop: Lifecycle) -> None:
        model = clock.join(stop.requested)
        with self._cond:
            self._hand.latency = self._object.latency = model.observation_latency
            self._target.latency = 0.0
        while (tick := clock.next_tick(stop.is_set, take=self.inbox.take)) is not None:
            with self._cond:
                self._admit_until(tick.t)
                inputs = self._due_inputs(tick.t)
            if inputs is not None:
                self._step(inputs)
            clock.done(tick.t)
        clock.leave()

    def _update(self, inputs: Inputs) -> Output | Command:
        """The controller's update, after the parameter changes due at this tick."""
        for change in self.parameters.apply_due(inputs.t):
            self.bus.publish(keys.param_changes(self.name), change)
        return self.controller.update(inputs)

    def _due_inputs(self, now: float | None = None) -> Inputs | None:
        """The inputs of a due tick (resetting the controller first if needed), else None."""
        t = self._due_time()
        if t is None:
            return None
        encoders, velocities = self._encoders()
        # A tick time's encoders are those first seen at it; a time going back (a restart)
        # clears the history.
        if t != self._history.latest:
            self._history.record(t, encoders)
        last = self._last_tick
        if last is None or t < last - 1e-9:
            try:
                self.controller.reset(t, encoders)
            except Exception:
                self._failed("reset")
                return None  # not reset: no update, and reset again next time
            if last is not None:
                self.restarts += 1
            self._last_tick = t
        else:
            behind = t - last >= 2.0 * self.controller.period - TICK_TOLERANCE
            self._last_tick = t if behind else last + self.controller.period
        touch = self._touch
        touching = touch is not None and touch.contact and abs(t - touch.t) <= TOUCH_MAX_AGE
        # In lockstep what the tick may see is decided at the tick's time (``now``); in
        # realtime the newest received, whatever its time.
        seen_at = t if now is None else now
        return Inputs(
            t=t,
            encoders=encoders,
            velocities=velocities,
            hand=self._hand.at(seen_at),
            object=self._object.at(seen_at),
            target=self._target.at(seen_at),
            touch=touching,
            history=self._history,
        )

    def _due_time(self) -> float | None:
        """The robot's time if it calls for a tick (every part's state at least a period after
        the last tick, or before it: a restart) or a first reset, else None."""
        states = self._states
        if any(p not in states for p in self.controller.parts):
            return None
        t = min(states[p].t for p in self.controller.parts)
        return t if self._calls_for_tick(t) else None

    def _calls_for_tick(self, t: float) -> bool:
        """Whether robot time ``t`` calls for a tick: a period after the last one (or before
        it: a restart), or the first."""
        last = self._last_tick
        return last is None or not (
            last - 1e-9 <= t < last + self.controller.period - TICK_TOLERANCE
        )

    def _encoders(self) -> tuple[dict[str, float], dict[str, float]]:
        positions: dict[str, float] = {}
        velocities: dict[str, float] = {}
        for part, state in self._states.items():
            ids = self._joint_ids(part, state.names)
            positions.update(zip(ids, state.position, strict=True))
            velocities.update(zip(ids, state.velocity, strict=True))
        return positions, velocities

    def _joint_ids(self, part: str, names: list[str]) -> tuple[str, ...]:
        """The joint ids of ``part``'s ``names`` (remembered: a part's states name the same
        joints every time)."""
        known = self._ids.get(part)
        if known is None or known[0] != names:
            known = self._ids[part] = (list(names), tuple(joint_id(part, n) for n in names))
        return known[1]

    # --- output ------------------------------------------------------------------------------

    def _step(self, inputs: Inputs) -> None:
        """One update and its messages; a controller's failure sends nothing this tick."""
        try:
            output = self._update(inputs)
            command = output.command if isinstance(output, Output) else output
            if not isinstance(command, Command):
                raise TypeError(f"update returned {type(output).__name__}, not a Command or Output")
            outside = [j for j in command.joints if j not in inputs.encoders]
            if outside:
                raise ValueError(
                    f"the command names joints outside the controller's parts: {outside}"
                )
            if not isinstance(output, Output):
                output = Output(
                    command, joint_belief(inputs.t, self.name, command, inputs.encoders)
                )
            values = np.asarray(output.command.values, dtype=float)
            if not np.all(np.isfinite(values)):
                log.error("controller produced a non-finite command %s: not sent", values)
                return
            commands = commands_by_part(output.command, inputs.t, self._seq + 1, self.name)
            belief = dataclasses.replace(output.belief, seq=self._seq + 1)
        except Exception:
            self._failed("update")
            return
        self._seq += 1
        self.ticks += 1
        for part, command in commands:
            self.bus.publish(keys.command(self.bus.robot, part, self.name), command)
        self.bus.publish(keys.belief(self.name), belief)

    def _failed(self, method: str) -> None:
        """Log the exception being handled, with its traceback, at most once a
        FAILURE_LOG_INTERVAL (the failures in between are counted in the next report)."""
        self.failures += 1
        now = time.monotonic()
        if now - self._failure_logged_at < FAILURE_LOG_INTERVAL:
            return
        since = self.failures - self._failures_logged - 1
        more = f" (+{since} more since the last report)" if since else ""
        log.exception("controller %s failed, nothing sent%s", method, more)
        self._failures_logged, self._failure_logged_at = self.failures, now


def _check_state(part: str, state: JointState) -> None:
    unknown = [n for n in state.names if n not in PARTS[part]]
    if unknown:
        raise ProtocolError(f"names: unknown joints of {part}: {unknown}")


def run_controller(
    name: str,
    options: BusOptions,
    controller: Controller,
    description: str,
    lockstep: bool = False,
    **sources: str | None,
) -> int:
    """Run ``controller`` as the component ``name`` until stopped; returns the exit code.

    ``lockstep``: the robot's lockstep clock drives the ticks (``--clock lockstep``), with λ =
    the command latency: the robot may run that far ahead of the controller, which needs its
    command of tick t only at t + the latency. ``sources`` are
    :class:`ControlLoop`'s keywords naming what it listens to (``hand_key``, ``object_key``,
    ``target_space``, ``touch_hand``). ``description`` (what controls which joints) is logged
    once it listens, the ticks and robot restarts when it stops.
    """

    def serve(bus: Bus, stop: Lifecycle) -> None:
        # Its instants: one per period, when its parts' states are out.
        clock = (
            Participant(
                bus,
                name,
                lambda model: model.command_latency,
                period=controller.period,
                keys=tuple(keys.state(bus.robot, part) for part in controller.parts),
                reads=(VISION_MEMBER,),
            )
            if lockstep
            else None
        )
        loop = ControlLoop(bus, controller, name, clock=clock, **sources)
        loop.subscribe()
        log.info("%s", description)
        loop.run(stop)
        log.info(
            "%d ticks, %d robot restarts, %d failures", loop.ticks, loop.restarts, loop.failures
        )

    return run_component(name, options, serve)
