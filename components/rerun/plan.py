"""What a re-run feeds and expects: a record split into the instants of one clock member.

A lockstep record has the robot's ticks (``<robot>/clock/tick``, each listing the members and
those it is due to) and every message on the bus. For member ``m`` the plan is, for each tick
due to ``m``, the messages to publish before it — everything stamped after the previous such
tick and at or before this one, except ``m``'s own outputs and the clock's traffic — and, per
output key (the keys ``m`` reported in its dones), the payloads ``m`` published, in order.
Fed in that order, a component sees at each tick what it saw in the run (the lockstep
visibility rules hide the rest: :mod:`protocols.lockstep`), so the same component with the
same parameters publishes the same bytes.

A member that joined mid-run is re-run from its first tick: what it had received before
joining (a target held since earlier) is not sent again.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import msgpack

from components.records.reader import RawMessage
from protocols.keys import is_clock_key
from protocols.messages import ClockTick


class PlanError(ValueError):
    """The record cannot be re-run for that member; the message says why."""


@dataclass
class Instant:
    tick: ClockTick
    inputs: list[RawMessage] = field(default_factory=list)


@dataclass
class Plan:
    member: str
    instants: list[Instant]
    #: Output key → the payloads the member published on it, in order.
    outputs: dict[str, list[bytes]]

    @property
    def output_keys(self) -> list[str]:
        return sorted(self.outputs)


def _fields(payload: bytes) -> dict[str, Any] | None:
    try:
        data = msgpack.unpackb(payload, raw=False)
    except Exception:
        return None
    return data if isinstance(data, dict) else None


def sender_of(payload: bytes) -> str | None:
    """Who a message names as its sender (a command's ``source``, a belief's ``controller``)."""
    data = _fields(payload)
    if data is None:
        return None
    sender = data.get("source", data.get("controller"))
    return sender if isinstance(sender, str) else None


def stamp_of(payload: bytes) -> float | None:
    data = _fields(payload)
    t = None if data is None else data.get("t")
    return float(t) if isinstance(t, (int, float)) and not isinstance(t, bool) else None


def is_output(message: RawMessage, member: str, output_keys: set[str]) -> bool:
    """Whether ``message`` is one of ``member``'s own outputs (a key it reported, and not
    sent in another sender's name)."""
    if message.key not in output_keys:
        return False
    sender = sender_of(message.payload)
    return sender is None or sender == member


def make_plan(messages: Iterable[RawMessage], robot: str, member: str) -> Plan:
    """Split a record's messages (in record order) into ``member``'s plan."""
    tick_key = f"{robot}/clock/tick"
    done_key = f"{robot}/clock/done/{member}"
    recorded = list(messages)
    ticks = [ClockTick.decode(m.payload) for m in recorded if m.key == tick_key]
    if not ticks:
        raise PlanError(f"no {tick_key} in the record: it was not recorded in lockstep")
    mine = [tick for tick in ticks if member in tick.due]
    if not mine:
        seen = sorted({name for tick in ticks for name in tick.members})
        raise PlanError(f"{member} never took part in the clock (members: {', '.join(seen)})")
    before = [tick.t for tick in ticks if tick.t < mine[0].t and member not in tick.members]
    start = before[-1] if before else -float("inf")
    output_keys: set[str] = set()
    for message in recorded:
        if message.key == done_key:
            output_keys.update(msgpack.unpackb(message.payload, raw=False).get("keys", []))
    instants = [Instant(tick) for tick in mine]
    times = [tick.t for tick in mine]
    outputs: dict[str, list[bytes]] = {key: [] for key in sorted(output_keys)}
    for message in recorded:
        if is_clock_key(message.key) or message.key.startswith("aicub/"):
            continue
        if is_output(message, member, output_keys):
            t = stamp_of(message.payload)
            if t is not None and start < t <= times[-1] + 1e-9:
                outputs[message.key].append(message.payload)
            continue
        t = stamp_of(message.payload)
        if t is None or t <= start or t > times[-1] + 1e-9:
            continue
        instants[bisect.bisect_left(times, t - 1e-9)].inputs.append(message)
    return Plan(member, instants, outputs)
