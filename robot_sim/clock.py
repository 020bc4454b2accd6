"""The robot's clock, as bookkeeping: the lockstep barrier, the command schedule, pause and step.

No bus and no wall clock of its own (``clock`` is injectable): the server's physics thread
feeds it and asks it. The protocol and the time model are :mod:`protocols.lockstep`'s.

- :class:`Barrier` keeps the members (name, session, lookahead λ, which instants are theirs:
  a period and the keys whose publication makes an instant theirs, whose outputs they read),
  the instants due to each and not finished yet, and the watermark of what they reported
  publishing. Physics may step into ``(t, t + dt]`` when no member is
  :meth:`~Barrier.blocking` it: every member finished every instant of its before
  ``t + dt − λ`` (so a command of tick τ is in before the step that starts at τ + λ). A member
  that blocks for longer than ``timeout`` wall seconds is dropped (:meth:`~Barrier.expire`).
- **Ticks wait for what their members read.** A member ``m`` that reads member ``p``'s
  outputs uses those stamped τ at its ticks after τ + ``p.output_latency``. So the tick of an
  instant t due to ``m`` goes out only once ``p`` finished every instant τ with
  τ + latency < t (:meth:`~Barrier.release`); until then it is held, and so is every tick
  after it (ticks go out in order), while physics steps on within the members' lookaheads.
  That is what lets vision work on an image pair while the robot steps on: its observations
  are needed by the controllers' next tick that may use them, not by the next physics step.
  Whom a held tick waits for is whom the world waits for (:meth:`~Barrier.blocking`).
- **How long each member takes to answer** (:attr:`Member.answers`): the wall time from its
  tick's going out to its done's arrival, the last :data:`ANSWERS_KEPT` of them, in
  ``status`` as their median and 90th percentile. Roughly, per tick, the world stands still
  for a member as long as its answer takes beyond what physics can do meanwhile.
- :class:`CommandSchedule` holds commands until their application time (tick + latency).
- :class:`StepBudget` is pause, resume and step N, in both clock modes.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections import deque
from collections.abc import Callable, Collection
from dataclasses import dataclass, field

from protocols.codec import ProtocolError
from protocols.lockstep import ClockError
from protocols.messages import ClockDone, Watermark

#: Sim seconds of slack when comparing instants (physics steps are 1 ms).
EPS = 1e-9
#: Answer times kept per member for ``status`` (10 sim s of a controller's ticks).
ANSWERS_KEPT = 500


@dataclass
class Member:
    name: str
    session: str
    lookahead: float  #: λ, s of sim time
    joined_t: float  #: sim time it joined at
    #: The instants that are its: multiples of ``period`` (s; 0: any) at which the robot
    #: published on a key matching ``keys`` (none: every instant).
    period: float = 0.0
    keys: tuple[str, ...] = ()
    done_t: float = -math.inf  #: the latest instant it finished
    due: deque[float] = field(default_factory=deque)  #: its instants not finished yet
    #: Its instants before this are finished in advance (a done's ``until``).
    free_until: float = -math.inf
    blocked_since: float | None = None  #: wall time it started holding the world back
    #: Wall seconds it may hold the world back before it is let go (None: the barrier's).
    hang_timeout: float | None = None
    #: The members whose outputs it uses at its ticks (a controller: vision's observations).
    reads: tuple[str, ...] = ()
    #: Its outputs stamped τ are used by other members' ticks after τ + this (s).
    output_latency: float = 0.0
    #: Its ticks out and not answered yet: (instant, wall time the tick went out).
    awaiting: deque[tuple[float, float]] = field(default_factory=deque)
    #: Wall seconds from a tick's going out to the arrival of its done, the newest last (a
    #: tick finished by the done of a later one is not timed).
    answers: deque[float] = field(default_factory=lambda: deque(maxlen=ANSWERS_KEPT))

    def __post_init__(self) -> None:
        self.done_t = self.joined_t

    def wants(self, t: float, published: tuple[str, ...], matches: Callable[[str, str], bool]):
        """Whether instant ``t``, at which the robot published ``published``, is its."""
        if self.period > 0:
            phase = t / self.period
            if abs(phase - round(phase)) > 1e-6:
                return False
        return not self.keys or any(matches(e, k) for e in self.keys for k in published)


class Barrier:
    """Who takes part, which instants are whose, what they finished, and whether physics
    may step on."""

    def __init__(
        self,
        timeout: float,
        clock: Callable[[], float] = time.monotonic,
        matches: Callable[[str, str], bool] | None = None,
    ) -> None:
        self.timeout = timeout
        self._clock = clock
        self._matches = matches or _intersects
        self.members: dict[str, Member] = {}
        self.watermark: Watermark = {}
        self.last_instant: float | None = None
        #: Members dropped for holding the world longer than ``timeout``, by name.
        self.timeouts: dict[str, int] = {}
        #: Members gone without leaving (their process died), by name.
        self.lost: dict[str, int] = {}
        self.joins = 0
        #: Instants issued whose ticks are not out yet, oldest first: (t, the members due).
        self.held: deque[tuple[float, list[Member]]] = deque()

    # --- membership ------------------------------------------------------------------------

    def join(
        self,
        name: str,
        session: str,
        lookahead: float,
        t: float,
        period: float = 0.0,
        keys: tuple[str, ...] = (),
        hang_timeout: float | None = None,
        reads: tuple[str, ...] = (),
        output_latency: float = 0.0,
    ) -> None:
        """Admit ``name`` at sim time ``t``; raises ClockError naming what was wrong."""
        if not name or "/" in name or "*" in name:
            raise ClockError(f"join.name: {name!r} is not a participant name")
        if not (math.isfinite(lookahead) and lookahead >= 0):
            raise ClockError(f"join.lookahead: {lookahead!r} must be a finite number ≥ 0 (s)")
        if not (math.isfinite(period) and period >= 0):
            raise ClockError(f"join.period: {period!r} must be a finite number ≥ 0 (s)")
        if not (math.isfinite(output_latency) and output_latency >= 0):
            raise ClockError(
                f"join.output_latency: {output_latency!r} must be a finite number ≥ 0 (s)"
            )
        if name in reads:
            raise ClockError(f"join.reads: {name} cannot read its own outputs")
        taken = self.members.get(name)
        if taken is not None:
            if taken.session == session:
                raise ClockError(f"join: {name} has already joined (at t={taken.joined_t:.3f} s)")
            raise ClockError(f"join: the name {name} is taken by another session")
        self.members[name] = Member(
            name,
            session,
            lookahead,
            t,
            period,
            tuple(keys),
            hang_timeout=hang_timeout,
            reads=tuple(reads),
            output_latency=output_latency,
        )
        self.joins += 1

    def leave(self, name: str, session: str | None = None) -> bool:
        """Stop waiting for ``name`` (only that session's, if given); whether it was there."""
        member = self.members.get(name)
        if member is None or (session is not None and member.session != session):
            return False
        del self.members[name]
        return True

    def lose(self, name: str) -> bool:
        """``name``'s process is gone (its member token vanished)."""
        if self.leave(name):
            self.lost[name] = self.lost.get(name, 0) + 1
            return True
        return False

    # --- instants and acknowledgements -----------------------------------------------------

    def issued(self, t: float, published: tuple[str, ...] = ()) -> list[str]:
        """The robot published instant ``t`` (on the keys ``published``); returns the
        members it is due to. Its tick is held until :meth:`release` hands it out."""
        self.last_instant = t
        due = []
        for member in self.members.values():
            if t < member.free_until - EPS:
                continue
            if member.wants(t, published, self._matches):
                member.due.append(t)
                due.append(member)
        self.held.append((t, due))
        return [member.name for member in due]

    def waits_for(self, t: float, due: list[Member]) -> list[str]:
        """The members whose unfinished instants the tick of ``t`` must wait for: those read
        by a member it is due to, with an instant τ not finished whose outputs that member
        may use at t (τ + their output latency < t)."""
        waited = []
        for reader in self._still_here(due):
            for read in reader.reads:
                producer = self.members.get(read)
                if (
                    producer is not None
                    and producer.due
                    and producer.due[0] + producer.output_latency < t - EPS
                    and read not in waited
                ):
                    waited.append(read)
        return waited

    def release(self) -> list[tuple[float, list[str]]]:
        """The held ticks that may go out now, in order: (t, the members still due)."""
        out = []
        now = self._clock()
        while self.held:
            t, due = self.held[0]
            if self.waits_for(t, due):
                break
            self.held.popleft()
            members = self._still_here(due)
            for member in members:
                member.awaiting.append((t, now))
            out.append((t, [member.name for member in members]))
        return out

    def _still_here(self, due: list[Member]) -> list[Member]:
        """Those of ``due`` still members (not one let go, nor another session that has
        joined under its name since)."""
        return [m for m in due if self.members.get(m.name) is m]

    def finished(self) -> bool:
        """Whether every member has finished every instant issued (no tick held)."""
        return not self.held and not any(m.due for m in self.members.values())

    def done(self, message: ClockDone, arrived: float | None = None) -> None:
        """Record a member's done (``arrived``: the wall time it came in, default now);
        raises ProtocolError (counted by the caller) if it is not a member's, or is for an
        instant already finished or not due to it."""
        member = self.members.get(message.name)
        if member is None:
            raise ProtocolError(f"name: {message.name} is not a member of the clock (join first)")
        if message.t <= member.done_t + EPS:
            raise ProtocolError(
                f"t: {message.t:.6f} s is a time already past for {message.name} "
                f"(done up to {member.done_t:.6f} s)"
            )
        if not any(abs(t - message.t) <= EPS for t in member.due):
            raise ProtocolError(
                f"t: {message.t:.6f} s is not an instant of {message.name}'s (not issued yet, "
                "or not one it takes part in)"
            )
        while member.due and member.due[0] <= message.t + EPS:
            member.due.popleft()
        while member.awaiting and member.awaiting[0][0] <= message.t + EPS:
            t, sent_at = member.awaiting.popleft()
            if abs(t - message.t) <= EPS:
                member.answers.append((self._clock() if arrived is None else arrived) - sent_at)
        member.done_t = message.t
        member.blocked_since = None
        if message.until is not None:
            member.free_until = message.until
        for key, n in zip(message.keys, message.counts, strict=True):
            self.watermark[(message.name, key)] = n

    def blocking(self, until: float) -> list[str]:
        """The members that must finish an instant before physics may reach ``until``: one
        of theirs before ``until − λ``; for one whose tick of that instant is held, the
        members the held tick waits for."""
        held_t, held_waits = math.inf, []
        if self.held:
            held_t, held_waits = self.held[0][0], self.waits_for(*self.held[0])
        out: list[str] = []
        for m in self.members.values():
            if not (m.due and m.due[0] < until - m.lookahead - EPS):
                continue
            names = held_waits if held_waits and m.due[0] >= held_t - EPS else [m.name]
            out.extend(name for name in names if name not in out)
        return out

    def horizon(self) -> float:
        """The furthest physics may reach before a member blocks it (inf: nobody would)."""
        return min(
            (m.due[0] + m.lookahead + EPS for m in self.members.values() if m.due),
            default=math.inf,
        )

    def hold_timers(self) -> None:
        """The world stands still for another reason (the clock is paused): time from now
        until the members block physics again does not count against them."""
        for member in self.members.values():
            member.blocked_since = None

    def expire(self, until: float, blocking: list[str] | None = None) -> list[str]:
        """Drop (and count) the members that have held physics back from ``until`` for more
        than their hang timeout (default ``timeout``) wall seconds; returns their names.
        ``blocking``: :meth:`blocking` of ``until``, if the caller has it."""
        now = self._clock()
        blocking = set(self.blocking(until) if blocking is None else blocking)
        dropped = []
        for member in list(self.members.values()):
            if member.name not in blocking:
                member.blocked_since = None
                continue
            if member.blocked_since is None:
                member.blocked_since = now
            elif now - member.blocked_since > (member.hang_timeout or self.timeout):
                del self.members[member.name]
                self.timeouts[member.name] = self.timeouts.get(member.name, 0) + 1
                dropped.append(member.name)
        return dropped

    def status(self, until: float) -> dict[str, object]:
        return {
            "members": [
                {
                    "name": m.name,
                    "lookahead": m.lookahead,
                    "period": m.period,
                    "keys": list(m.keys),
                    "reads": list(m.reads),
                    "output_latency": m.output_latency,
                    "done_t": m.done_t,
                    "answer_ms": _percentiles_ms(m.answers),
                }
                for m in self.members.values()
            ],
            "waiting_on": self.blocking(until),
            "held_ticks": len(self.held),
            "unfinished": [m.name for m in self.members.values() if m.due],
            "timeouts": dict(self.timeouts),
            "lost": dict(self.lost),
            "joins": self.joins,
        }


def _percentiles_ms(seconds: Collection[float]) -> dict[str, float] | None:
    """The median and 90th percentile of ``seconds`` in ms (nearest rank), None if empty."""
    if not seconds:
        return None
    ordered = sorted(seconds)
    return {
        "median": 1e3 * ordered[(len(ordered) - 1) // 2],
        "p90": 1e3 * ordered[math.ceil(0.9 * len(ordered)) - 1],
    }


def _intersects(expression: str, key: str) -> bool:
    import zenoh  # here: the bookkeeping is tested without loading zenoh for most of it

    return zenoh.KeyExpr(expression).intersects(zenoh.KeyExpr(key))


class CommandSchedule:
    """Jobs held until a sim time (a command until its tick + the command latency).

    Jobs due at the same time run ``first`` ones first, then in the order of their ``source``
    (a command's sender), then of arrival: two controllers' commands for one instant arrive in
    either order, and which one a board takes first must not depend on that. During a
    handover the new controller's command goes first, so that from its first tick on the old
    one is not obeyed.
    """

    def __init__(self) -> None:
        self._heap: list[tuple[float, bool, str, int, Callable[[], None]]] = []
        self._order = itertools.count()

    def add(
        self, at: float, job: Callable[[], None], source: str = "", first: bool = False
    ) -> None:
        heapq.heappush(self._heap, (round(at, 9), not first, source, next(self._order), job))

    def run_due(self, t: float) -> int:
        """Run every job due at or before ``t`` (see the class docstring for the order); how
        many ran."""
        ran = 0
        while self._heap and self._heap[0][0] <= t + EPS:
            job = heapq.heappop(self._heap)[-1]
            job()
            ran += 1
        return ran

    def clear(self) -> None:
        self._heap.clear()

    def __len__(self) -> int:
        return len(self._heap)


class StepBudget:
    """Pause, resume, and step N physics steps; running free when not paused."""

    def __init__(self, paused: bool = False) -> None:
        self._left: int | None = 0 if paused else None

    @property
    def paused(self) -> bool:
        return self._left == 0

    @property
    def steps_left(self) -> int | None:
        """Steps still allowed before pausing (None: running)."""
        return self._left

    def allows(self) -> bool:
        return self._left is None or self._left > 0

    def took_step(self) -> None:
        if self._left is not None and self._left > 0:
            self._left -= 1

    def pause(self) -> None:
        self._left = 0

    def resume(self) -> None:
        self._left = None

    def step(self, n: int) -> None:
        """Run ``n`` more steps, then pause (added to those still allowed)."""
        self._left = (self._left or 0) + n
