"""The lockstep clock: one sim time for the whole robot, advanced when every participant is done.

The robot server (``aicub sim --clock lockstep``) coordinates; every process of the loop that
declares itself — vision, the controllers, the experiment driver, the recorder — takes part.
The coordinator keeps no list of them: a participant joins by rpc and says how far behind it
may run. All keys are under ``<robot>/clock/``:

- ``rpc``: ``join``, ``leave``, ``status``, ``pause``, ``resume``, ``step``
  (``protocols.services.CLOCK_RPC``);
- ``tick``: a :class:`~protocols.messages.ClockTick` once the robot has published everything
  stamped ``t`` (its states, images, truth and contacts of that instant);
- ``done/<name>``: a :class:`~protocols.messages.ClockDone` when ``<name>`` has handled every
  input due by ``t`` and published its outputs for ``t``;
- ``member/<name>``: the participant's liveliness token (gone: it died, stop waiting for it).

**Delivery is part of the barrier.** In lockstep every message a participant publishes carries
an attachment ``[producer, n]``: the n-th message of that producer on that key. A done
reports the participant's n per key; a tick carries the *watermark*, for every (producer,
key) the n reported so far. Before a participant handles tick t it waits until it has
received, on every key it subscribes to, each producer's messages up to the watermark
(:meth:`Ledger.wait`). So what a participant sees at t does not depend on what the OS
scheduler did with the messages in flight.

**Its instants.** A participant declares which instants are its own: multiples of a period
at which the robot published on some keys (a controller: its period, when its parts' states
are out; vision: the images'; the recorder: every 0.1 s; the experiment: every state). The
robot ticks it only there (a tick lists whose instant it is, ``due``) and waits for it only
there. A done may also free it until a horizon (``until``): the experiment, which looks at
the world only where it waits, lets it run there in one go.

**Lookahead.** A participant declares λ (s) when it joins: the coordinator steps physics into
``(t, t + dt]`` only once that participant has finished every instant of its before
``t + dt − λ``. A controller declares the command latency (its command of tick t is needed
only at t + that), vision the observation latency plus 40 ms (nothing of the robot's
needs its observations: the ticks that read them wait for them, below), the recorder
0.2 s, the experiment 0. One that lags picks what a tick sees by time, not by arrival: the
robot's messages stamped up to the tick (later ones wait for their own tick).

**Visibility.** A message stamped τ by another participant is used at tick t only if
``τ + latency < t`` (:func:`visible`; latency 0 but for vision's observations): what was
published for the current instant, or is not older than its latency, may or may not have
arrived yet, so it is ignored whether or not it did. The robot's own data of instant t is
delivered before tick t. **What a participant reads** it declares when it joins (``reads``:
the members whose outputs it uses; the controllers and the experiment read vision), and a
producer how old its outputs are when used (``output_latency``: vision's observation
latency). A tick due to a reader goes out only once every producer it reads has finished the
instants whose outputs the reader may use at that tick, so the tick's watermark has them: the
robot steps on meanwhile, and an image pair is worked on while physics runs to the next tick
that may use it (``robot_sim.clock.Barrier``).

**Time model** (:class:`ClockModel`, options of the robot server): a command computed at tick
τ is applied before the first physics step that starts at or after τ + ``command_latency``;
an observation of the images rendered at τ is used by the ticks after τ +
``observation_latency``.
"""

from __future__ import annotations

import argparse
import logging
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, TypeVar

import msgpack

from protocols.codec import Message
from protocols.keys import clock_done, clock_member, clock_rpc, clock_tick
from protocols.messages import ClockDone, ClockTick, Watermark, watermark_of
from protocols.rpc import RpcError, encode_request

if TYPE_CHECKING:
    import zenoh

    from protocols.bus import Bus

log = logging.getLogger("aicub.lockstep")

#: The clock modes of the robot server.
CLOCK_MODES = ("realtime", "lockstep")
#: The experiment driver's name on the clock (an operator's: the access control grants it).
EXPERIMENT_MEMBER = "experiment"
#: Vision's name on the clock: the controllers and the experiment read its observations.
VISION_MEMBER = "vision"
#: Wall seconds the coordinator waits for a participant before it stops waiting for it.
DEFAULT_PARTICIPANT_TIMEOUT = 2.0
#: Wall seconds a participant waits for its inputs of a tick before it goes on without them
#: (a producer that died after reporting them; logged).
DELIVERY_TIMEOUT = 2.0
#: Wall seconds between two takes of a participant's inbox while its inputs of a tick are not
#: all in (:meth:`Ledger.wait`): a sample's arrival in an inbox wakes no one.
TAKE_POLL = 0.0005

M = TypeVar("M", bound=Message)
R = TypeVar("R")


def visible(stamp: float, tick_t: float, latency: float = 0.0) -> bool:
    """Whether a message stamped ``stamp`` (s) by another participant is used at tick
    ``tick_t``: older than ``latency``, so that it is sure to have arrived."""
    return stamp + latency < tick_t - 1e-9


class LatestVisible(Generic[M]):
    """The newest message of a stream that a tick may use: in lockstep the newest
    :func:`visible` one (``latency`` s old), in realtime (``latency`` None) the newest received.
    """

    def __init__(self, latency: float | None, depth: int = 16) -> None:
        self.latency = latency
        self._messages: deque[M] = deque(maxlen=depth)

    def add(self, message: M) -> None:
        self._messages.append(message)

    def at(self, t: float) -> M | None:
        if self.latency is None:
            return self._messages[-1] if self._messages else None
        for message in reversed(self._messages):
            if visible(message.t, t, self.latency):
                return message
        return None

    def clear(self) -> None:
        self._messages.clear()


@dataclass(frozen=True)
class ClockModel:
    """The coordinator's time model (s of sim time): see the module docstring."""

    timestep: float
    command_latency: float
    observation_latency: float

    @classmethod
    def from_reply(cls, reply: Mapping[str, Any]) -> ClockModel:
        return cls(
            float(reply["timestep"]),
            float(reply["command_latency"]),
            float(reply["observation_latency"]),
        )


def watermark_of_reply(reply: Mapping[str, Any]) -> Watermark:
    return watermark_of(reply["producers"], reply["keys"], reply["counts"])


class Ledger:
    """Delivery accounting of one bus session in lockstep: what it sent, what it received.

    ``stamp`` numbers each message sent per key (the attachment); ``received`` records the
    highest number seen per (producer, key) on the keys this session listens to. A number
    at or below the baseline (the watermark when this session joined) is never waited for:
    those messages went out before it listened.
    """

    def __init__(self, producer: str) -> None:
        self.producer = producer
        self._sent: dict[str, int] = {}
        self._received: Watermark = {}
        self._baseline: Watermark = {}
        self._listening: list[zenoh.KeyExpr] = []
        self._wants: dict[str, bool] = {}
        self._send_lock = threading.Lock()
        self._cond = threading.Condition()

    # --- sending ---------------------------------------------------------------------------

    @property
    def send_lock(self) -> threading.Lock:
        """Held from numbering a message to handing it to zenoh, so that numbers go out in
        order on every key."""
        return self._send_lock

    def stamp(self, key: str) -> bytes:
        """The attachment of the next message on ``key`` (call with :attr:`send_lock` held)."""
        n = self._sent.get(key, 0) + 1
        self._sent[key] = n
        return msgpack.packb([self.producer, n])

    def sent(self) -> dict[str, int]:
        with self._send_lock:
            return dict(self._sent)

    # --- receiving -------------------------------------------------------------------------

    def listen(self, expression: str) -> None:
        """This session subscribes to ``expression``: wait for what the watermark has on it."""
        import zenoh  # here: building the wire types must not load zenoh

        with self._cond:
            self._listening.append(zenoh.KeyExpr(expression))
            self._wants.clear()

    def wants(self, key: str) -> bool:
        with self._cond:
            return self._wants_locked(key)

    def _wants_locked(self, key: str) -> bool:
        wanted = self._wants.get(key)
        if wanted is None:
            import zenoh

            expr = zenoh.KeyExpr(key)
            wanted = any(expr.intersects(listened) for listened in self._listening)
            self._wants[key] = wanted
        return wanted

    def received(self, key: str, attachment: bytes | None) -> None:
        """Record a sample's attachment (samples without one come from outside the clock)."""
        if attachment is None:
            return
        try:
            producer, n = msgpack.unpackb(attachment)
        except Exception:  # not ours: a sample from a tool outside the clock
            return
        if not isinstance(producer, str) or not isinstance(n, int):
            return
        with self._cond:
            if n > self._received.get((producer, key), 0):
                self._received[(producer, key)] = n
                self._cond.notify_all()

    def set_baseline(self, watermark: Mapping[tuple[str, str], int]) -> None:
        with self._cond:
            self._baseline = dict(watermark)

    def missing(self, watermark: Mapping[tuple[str, str], int]) -> Watermark:
        """The (producer, key) → number of the watermark not received yet."""
        with self._cond:
            return self._missing_locked(watermark)

    def _missing_locked(self, watermark: Mapping[tuple[str, str], int]) -> Watermark:
        out: Watermark = {}
        for (producer, key), n in watermark.items():
            if producer == self.producer or n <= self._baseline.get((producer, key), 0):
                continue
            if self._received.get((producer, key), 0) < n and self._wants_locked(key):
                out[(producer, key)] = n
        return out

    def wait(
        self,
        watermark: Mapping[tuple[str, str], int],
        timeout: float = DELIVERY_TIMEOUT,
        take: Callable[[], object] | None = None,
    ) -> Watermark:
        """Block until every message of the watermark on this session's keys arrived, or
        ``timeout`` wall seconds passed; returns what is still missing (empty: all in).

        ``take`` (an :class:`~protocols.bus.Inbox`'s): handles the samples waiting there,
        which count as received only once taken; called first and, while some are missing,
        every :data:`TAKE_POLL` seconds."""
        deadline = time.monotonic() + timeout
        while True:
            if take is not None:
                take()
            with self._cond:
                missing = self._missing_locked(watermark)
                left = deadline - time.monotonic()
                if not missing or left <= 0:
                    return missing
                self._cond.wait(left if take is None else min(left, TAKE_POLL))


class ClockError(RpcError):
    """The clock refused a request (the message says why), or it cannot be reached."""


class RealtimeClockError(ClockError):
    """A participant found the robot's clock in realtime mode: there is nothing to join."""


def add_clock_argument(parser: argparse.ArgumentParser) -> None:
    """``--clock``: whether a component takes part in the robot's lockstep clock."""
    parser.add_argument(
        "--clock",
        choices=CLOCK_MODES,
        default="realtime",
        help="lockstep: take part in the robot's lockstep clock (the sim's --clock lockstep); "
        "realtime (default): follow the robot's time as it comes",
    )


def clock_call(bus: Bus, op: str, timeout: float = 5.0, **args: Any) -> dict[str, Any]:
    """A request to the robot's clock; raises ClockError with the clock's reason."""
    try:
        return bus.call(clock_rpc(bus.robot), encode_request(op, **args), timeout=timeout)
    except RpcError as exc:
        raise ClockError(str(exc)) from None


class Participant:
    """A component's membership of the lockstep clock.

    ``lookahead`` is λ in sim seconds, or a function of the coordinator's
    :class:`ClockModel`. ``period`` and ``keys`` declare which instants are the member's:
    multiples of ``period`` s (0: any) at which the robot published on one of ``keys`` (key
    expressions; empty: on anything). The others it does not handle, and the robot does not
    wait for it there. ``reads`` names the members whose outputs it uses (its ticks wait for
    them), ``output_latency`` (s, or a function of the model) how old its own outputs are
    when others use them. Use::

        member = Participant(bus, name, lookahead)
        member.join(stopping)                     # after subscribing to the inputs
        while (tick := member.next_tick(stopping)) is not None:
            ...                                   # every input due by tick.t has arrived
            member.done(tick.t)                   # after publishing the outputs for tick.t
    """

    def __init__(
        self,
        bus: Bus,
        name: str,
        lookahead: float | Callable[[ClockModel], float],
        period: float = 0.0,
        keys: tuple[str, ...] = (),
        hang_timeout: float | None = None,
        reads: tuple[str, ...] = (),
        output_latency: float | Callable[[ClockModel], float] = 0.0,
    ) -> None:
        self.bus = bus
        self.name = name
        self._lookahead = lookahead
        self._output_latency = output_latency
        self.period = period
        self.keys = tuple(keys)
        self.hang_timeout = hang_timeout
        self.reads = tuple(reads)
        self.model: ClockModel | None = None
        self.ledger = bus.lockstep(name)
        self._ticks: queue.SimpleQueue[ClockTick] = queue.SimpleQueue()
        self._token: Any = None
        self._seq = 0
        self._last_done = -math.inf
        self._last_tick = -math.inf  #: the newest tick's time (going back: the robot restarted)
        bus.subscribe(clock_tick(bus.robot), ClockTick, lambda _k, tick: self._ticks.put(tick))

    @property
    def lookahead(self) -> float:
        return self._of_model(self._lookahead)

    @property
    def output_latency(self) -> float:
        return self._of_model(self._output_latency)

    def _of_model(self, value: float | Callable[[ClockModel], float]) -> float:
        if self.model is None:
            raise ClockError("not joined")
        return value(self.model) if callable(value) else value

    def join(self, stopping: Callable[[], bool] = lambda: False) -> ClockModel:
        """Join the clock, retrying until the robot answers (or ``stopping()``); declares the
        member token first, so that the coordinator can tell when this process dies."""
        if self._token is None:
            self._token = self.bus.session.liveliness().declare_token(
                clock_member(self.bus.robot, self.name)
            )
        said = False
        while not stopping():
            try:
                status = clock_call(self.bus, "status")
                if status["mode"] != "lockstep":
                    raise RealtimeClockError(
                        f"{self.name} takes part in a lockstep clock, but the robot's clock is "
                        f"{status['mode']} (start the sim with --clock lockstep)"
                    )
                self.model = ClockModel.from_reply(status)
                reply = clock_call(
                    self.bus,
                    "join",
                    name=self.name,
                    session=str(self.bus.session.info.zid()),
                    lookahead=self.lookahead,
                    period=self.period,
                    keys=list(self.keys) or None,
                    hang_timeout=self.hang_timeout,
                    reads=list(self.reads) or None,
                    output_latency=self.output_latency,
                )
            except RealtimeClockError:
                raise
            except ClockError as exc:
                if not said:
                    log.info("%s: waiting to join the lockstep clock (%s)", self.name, exc)
                    said = True
                time.sleep(0.2)
                continue
            self.ledger.set_baseline(watermark_of_reply(reply))
            self._last_done = float(reply["t"])
            log.info(
                "%s joined the lockstep clock at t=%.3f s (lookahead %.3f s)",
                self.name,
                reply["t"],
                self.lookahead,
            )
            return self.model
        raise ClockError("stopped before joining the clock")

    def next_tick(
        self,
        stopping: Callable[[], bool] = lambda: False,
        poll: float = 0.1,
        take: Callable[[], object] | None = None,
    ) -> ClockTick | None:
        """The next tick this member takes part in, once its inputs are in; None if
        ``stopping()`` turned true first. Rejoins when a tick no longer lists it (the robot
        restarted, or stopped waiting for it). ``take``: the caller's inbox's (its inputs
        that wait there are in once taken, in this thread: :meth:`Ledger.wait`)."""
        while not stopping():
            try:
                tick = self._ticks.get(timeout=poll)
            except queue.Empty:
                continue
            if tick.t < self._last_tick - 1e-9:  # sim time went back: a new robot
                log.warning("%s: the robot restarted (t=%.3f s): joining again", self.name, tick.t)
                self._last_tick = tick.t
                self.join(stopping)
                continue
            self._last_tick = tick.t
            if tick.t <= self._last_done + 1e-9:
                continue  # from before this member joined
            if self.name not in tick.members:
                log.warning(
                    "%s: the clock no longer lists it at t=%.3f s: joining again", self.name, tick.t
                )
                self.join(stopping)
                continue
            if self.name not in tick.due:
                continue  # not one of its instants
            missing = self.ledger.wait(tick.watermark, take=take)
            if missing:
                log.warning(
                    "%s: tick t=%.3f s handled without %s",
                    self.name,
                    tick.t,
                    ", ".join(f"{p}:{k}#{n}" for (p, k), n in sorted(missing.items())),
                )
            return tick
        return None

    def done(self, t: float, until: float | None = None) -> None:
        """Report instant ``t`` finished, with what this member has published so far (and,
        with ``until``, every instant of its before ``until``)."""
        sent = self.ledger.sent()
        self._seq += 1
        self._last_done = t
        self.bus.publish(
            clock_done(self.bus.robot, self.name),
            ClockDone(
                t=t,
                seq=self._seq,
                name=self.name,
                keys=sorted(sent),
                counts=[sent[k] for k in sorted(sent)],
                until=until,
            ),
        )

    def leave(self) -> None:
        """Tell the clock not to wait for this member any more (best effort)."""
        try:
            clock_call(
                self.bus,
                "leave",
                timeout=1.0,
                name=self.name,
                session=str(self.bus.session.info.zid()),
            )
        except ClockError as exc:
            log.info("%s: leaving the clock: %s", self.name, exc)


class Hold:
    """A participant that lets the clock run up to a horizon and holds the world there.

    For the experiment driver: :meth:`advance_to` acknowledges every instant before the
    horizon at once and returns at the first instant at or after it, with the world held
    there (its inputs in) until the next call. What the caller publishes in between is
    stamped for that instant and goes out before the clock moves on.
    """

    def __init__(self, member: Participant, stopping: Callable[[], bool]) -> None:
        self.member = member
        self._stopping = stopping
        self.t: float | None = None  #: the instant held, if any
        self._paused_by_me = False

    def advance_to(self, t: float, wall_timeout: float = 120.0) -> float:
        """Let the world run until sim time ``t`` (s); returns the instant now held."""
        deadline = time.monotonic() + wall_timeout
        if self.t is not None:
            if t <= self.t + 1e-9:
                return self.t
            # Nothing to see before t: the robot runs there without asking.
            self.member.done(self.t, until=t)
            self.t = None
        if self._paused_by_me:
            clock_call(self.member.bus, "resume")
            self._paused_by_me = False
        while True:
            tick = self.member.next_tick(lambda: self._stopping() or time.monotonic() > deadline)
            if tick is None:
                raise TimeoutError(f"lockstep clock did not reach {t:.3f} s")
            if tick.t >= t - 1e-9:
                self.t = tick.t
                return tick.t
            self.member.done(tick.t, until=t)

    def paused_while(self, action: Callable[[], R]) -> R:
        """Run ``action`` with the clock paused where it is held and this member out of it,
        for an action that steps the clock itself (a swap: the arbiter steps the paused world
        through the handover). Joins again where the action left the world, still paused;
        the next :meth:`advance_to` resumes it. Either way the world moves only as the
        action makes it, so the run stays deterministic."""
        clock_call(self.member.bus, "pause")
        self._paused_by_me = True
        self.t = None
        self.member.leave()
        try:
            return action()
        finally:
            self.member.join(self._stopping)

    def release(self) -> None:
        """Finish the instant held (the world may go on without this member)."""
        if self.t is not None:
            self.member.done(self.t)
            self.t = None

    def stop_here(self) -> None:
        """Pause the clock at the instant held and leave it: the world stays there (the end
        of a run, so that nothing more happens before the deployment stops), once every
        member has finished the instants up to it (so that the record ends alike in every
        run)."""
        clock_call(self.member.bus, "pause")
        self.release()
        self.member.leave()
        wait_finished(self.member.bus)


def wait_finished(bus: Bus, timeout: float = 10.0) -> None:
    """Wait until every member of the (paused) clock has finished every instant issued and
    no tick is held, at most ``timeout`` wall seconds (a member that hangs is not let go
    while the clock is paused: logged)."""
    deadline = time.monotonic() + timeout
    while True:
        status = clock_call(bus, "status")
        if not status["unfinished"] and not status["held_ticks"]:
            return
        if time.monotonic() > deadline:
            log.warning(
                "members %s have not finished the instants issued (%d ticks held)",
                ", ".join(status["unfinished"]),
                status["held_ticks"],
            )
            return
        time.sleep(0.02)
