"""Fault injection for the reliability campaign: malformed payloads, floods, counted rejections.

- :func:`mutations` / :func:`mutated`: every way to break one field of a message's map;
- :func:`malformed`: a corpus of payloads a receiver of one message type must refuse;
- :func:`flood` / :func:`flood_queries`: send a corpus many times, fast and without drops;
"""

from __future__ import annotations

import dataclasses
import math
import re
import threading
import time
import types
import typing
from collections.abc import Callable, Iterable, Sequence
from typing import Any, Literal, get_args, get_origin

import msgpack
import zenoh

from protocols.codec import Message, Record

MISSING = object()  #: a mutation that deletes the field


def wrong_values(tp: Any, meta: typing.Mapping[str, Any]) -> list[Any]:
    """Values a field of annotation ``tp`` must refuse (None too when it is required)."""
    optional = get_origin(tp) in (typing.Union, types.UnionType)
    if optional:
        (tp,) = [a for a in get_args(tp) if a is not type(None)]
    nulls = [] if optional else [None]
    origin = get_origin(tp)
    if tp is float:
        return [*nulls, math.nan, math.inf, -math.inf, "1.0", True, [1.0]]
    if tp is int:
        return [*nulls, 1.5, True, "1", b"1"]
    if tp is str:
        return [*nulls, 1, b"x", ["a"], 1.0]
    if tp is bytes:
        return [*nulls, "text", 1, [1, 2]]
    if tp is bool:
        return [*nulls, 1, "true", 0.0]
    if origin is Literal:
        # a wrong value is one the literal does not name ("" is a member of some)
        return [*nulls, *(v for v in ("nonsense", 1, "") if v not in get_args(tp))]
    if origin is list:
        out: list[Any] = [*nulls, {}, "abc", 1.0]
        length = meta.get("length")
        if length is not None:
            out += [[0.0] * (length - 1), [0.0] * (length + 1)]
        return out
    if isinstance(tp, type) and issubclass(tp, Record):
        return [*nulls, [1], "x", 1.0]
    raise AssertionError(f"no wrong values for {tp!r}")


def mutations(cls: type[Record], data: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """Every (path, wrong value) of one message's map: each field (deleted when required, or
    given a wrong value), nested records' fields, and the last item of each float list."""
    hints = typing.get_type_hints(cls)
    out: list[tuple[str, Any]] = []
    for f in dataclasses.fields(cls):
        path = f"{prefix}{f.name}"
        if f.default is dataclasses.MISSING:
            out.append((path, MISSING))
        out += [(path, v) for v in wrong_values(hints[f.name], f.metadata)]
        value = data.get(f.name)
        if isinstance(value, dict):
            nested = hints[f.name]
            nested = next((a for a in get_args(nested) if a is not type(None)), nested)
            out += mutations(nested, value, f"{path}.")
        elif isinstance(value, list) and value and isinstance(value[0], float):
            i = len(value) - 1
            out += [(f"{path}[{i}]", v) for v in (math.nan, math.inf, "x", None)]
    return out


def mutated(data: dict[str, Any], path: str, value: Any) -> dict[str, Any]:
    """A deep copy of ``data`` with ``path`` (``a.b`` / ``a[i]``) set to ``value`` or deleted."""
    out = msgpack.unpackb(msgpack.packb(data, use_bin_type=True), raw=False)
    *parents, last = path.split(".")
    node = out
    for name in parents:
        node = node[name]
    if last.endswith("]"):
        name, index = last[:-1].split("[")
        node[name][int(index)] = value
    elif value is MISSING:
        del node[last]
    else:
        node[last] = value
    return out


#: Payloads no message type accepts: garbage, other msgpack values, a memory bomb (1 MB of
#: nested empty lists: a million lists, 60 MB, if a decoder expanded it).
GARBAGE: list[tuple[str, bytes]] = [
    ("empty", b""),
    ("not msgpack", b"\xc1\xc1\xc1 not msgpack"),
    ("truncated map", b"\x85\xa1v\x01"),
    ("a list", msgpack.packb([1, 2, 3])),
    ("a string", msgpack.packb("JointCommand")),
    ("nil", msgpack.packb(None)),
    ("an empty map", msgpack.packb({})),
    ("integer map keys", b"\x81\x01\x02"),
    ("invalid utf-8", b"\x81\xa1\xff\x01"),
    ("deep nesting", b"\x91" * 5000 + b"\xc0"),
    ("nested empty lists", msgpack.packb({"v": 1, "x": [[]] * 1_000_000})),
]


def malformed(example: Message, extra: Iterable[tuple[str, bytes]] = ()) -> list[tuple[str, bytes]]:
    """(label, payload) a receiver of ``type(example)`` must refuse: the garbage above, the
    example in another schema version, every one-field mutation of it, and ``extra``."""
    cls = type(example)
    wire = {"v": cls.version, **example.to_dict()}
    out = list(GARBAGE)
    out.append(("schema version 2", msgpack.packb({**wire, "v": 2}, use_bin_type=True)))
    for path, value in mutations(cls, example.to_dict()):
        label = f"{path} {'missing' if value is MISSING else repr(value)[:20]}"
        out.append((label, msgpack.packb(mutated(wire, path, value), use_bin_type=True)))
    return out + list(extra)


def repeat(corpus: Sequence[tuple[str, bytes]], n: int) -> list[bytes]:
    """``n`` payloads cycling through ``corpus`` (each entry at least once when n ≥ len)."""
    return [corpus[i % len(corpus)][1] for i in range(n)]


def flood(
    session: zenoh.Session, traffic: dict[str, list[bytes]], rate: float | None = None
) -> float:
    """Put every key's payloads, interleaving the keys, with blocking congestion control (so
    that the transport drops none and the receivers' counts are exact). ``rate``: messages/s
    in total (None: as fast as possible). Returns the achieved rate."""
    publishers = {
        k: session.declare_publisher(
            k,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.DATA,
        )
        for k in traffic
    }
    longest = max(len(p) for p in traffic.values())
    start = time.perf_counter()
    sent = 0
    try:
        for i in range(longest):
            for key, payloads in traffic.items():
                if i < len(payloads):
                    publishers[key].put(payloads[i])
                    sent += 1
            if rate is not None:
                ahead = sent / rate - (time.perf_counter() - start)
                if ahead > 0:
                    time.sleep(ahead)
    finally:
        for publisher in publishers.values():
            publisher.undeclare()
    return sent / max(time.perf_counter() - start, 1e-9)


def flood_queries(
    session: zenoh.Session, traffic: dict[str, list[bytes]], in_flight: int = 64
) -> dict[str, list[dict[str, Any]]]:
    """Send every key's requests (``in_flight`` outstanding at most) and collect the decoded
    replies per key (an undecodable or missing reply is recorded as ``{"ok": None, ...}``)."""
    replies: dict[str, list[dict[str, Any]]] = {k: [] for k in traffic}
    slots = threading.Semaphore(in_flight)
    lock = threading.Lock()
    pending: list[threading.Thread] = []

    def ask(key: str, payload: bytes) -> None:
        try:
            got = list(session.get(key, payload=payload, timeout=10.0))
            reply: dict[str, Any] = {"ok": None, "error": "no reply"}
            if got and got[0].ok is not None:
                reply = msgpack.unpackb(got[0].ok.payload.to_bytes(), raw=False)
            with lock:
                replies[key].append(reply)
        finally:
            slots.release()

    for i in range(max(len(p) for p in traffic.values())):
        for key, payloads in traffic.items():
            if i < len(payloads):
                slots.acquire()
                thread = threading.Thread(target=ask, args=(key, payloads[i]), daemon=True)
                thread.start()
                pending.append(thread)
    for thread in pending:
        thread.join(15.0)
    return replies


def logged_rejections(log: str, key: str) -> int:
    """How many rejected messages on ``key`` a component's log accounts for: one per
    ``rejected message on KEY`` line (protocols.bus.Rejections), plus the ``(+N more since
    last report)`` it folds in. Rejections after the last line are only told by the next one."""
    line = rf"rejected message on {re.escape(key)}: .*?(?:\(\+(\d+) more since last report\))?$"
    return sum(1 + int(m.group(1) or 0) for m in re.finditer(line, log, re.MULTILINE))


def wait_for_counts(
    what: str, counts: Callable[[], dict[str, int]], expected: dict[str, int], timeout: float
) -> None:
    """Poll ``counts()`` until it equals ``expected``; on timeout the AssertionError names
    each key whose count differs (got, expected)."""
    deadline = time.monotonic() + timeout
    while (got := counts()) != expected:
        if time.monotonic() > deadline:
            wrong = {
                k: (got.get(k, 0), expected.get(k, 0))
                for k in sorted(got.keys() | expected.keys())
                if got.get(k, 0) != expected.get(k, 0)
            }
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}: {wrong}")
        time.sleep(0.5)
