"""How far a re-run's outputs are from the recorded ones: per key, per message, at the end.

Messages are compared in order per key. Two payloads are identical when their bytes are;
otherwise their difference is the largest absolute difference between numbers at the same
place in the two decoded maps (a command's values, a belief's μ, an observation's xyz), and
infinite when their shapes differ (a field present in one only, lists of other lengths).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import msgpack


@dataclass(frozen=True)
class Difference:
    key: str
    index: int
    t: float | None
    largest: float  #: the largest absolute difference of a number (inf: other shapes)


@dataclass(frozen=True)
class KeyComparison:
    key: str
    recorded: int
    rerun: int
    identical: int  #: messages with the same bytes at the same place
    largest: float  #: over the messages both have (0: none differ)
    first_difference_t: float | None

    @property
    def same(self) -> bool:
        return self.recorded == self.rerun == self.identical


def largest_difference(a: Any, b: Any) -> float:
    """The largest absolute difference of the numbers of two decoded values (see above)."""
    if isinstance(a, bool) or isinstance(b, bool):
        return 0.0 if type(a) is type(b) and a == b else math.inf
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return abs(float(a) - float(b))
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return math.inf
        return max((largest_difference(a[k], b[k]) for k in a), default=0.0)
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return math.inf
        return max((largest_difference(x, y) for x, y in zip(a, b, strict=True)), default=0.0)
    return 0.0 if a == b else math.inf


def differences(
    recorded: Mapping[str, list[bytes]], rerun: Mapping[str, list[bytes]]
) -> list[Difference]:
    """Every message pair that differs, by key then order."""
    out = []
    for key in sorted(recorded):
        for i, (a, b) in enumerate(zip(recorded[key], rerun.get(key, []), strict=False)):
            if a == b:
                continue
            old, new = msgpack.unpackb(a, raw=False), msgpack.unpackb(b, raw=False)
            t = old.get("t") if isinstance(old, dict) else None
            out.append(Difference(key, i, t, largest_difference(old, new)))
    return out


def compare(
    recorded: Mapping[str, list[bytes]], rerun: Mapping[str, list[bytes]]
) -> list[KeyComparison]:
    found = differences(recorded, rerun)
    out = []
    for key in sorted(recorded):
        mine = [d for d in found if d.key == key]
        both = min(len(recorded[key]), len(rerun.get(key, [])))
        out.append(
            KeyComparison(
                key,
                len(recorded[key]),
                len(rerun.get(key, [])),
                both - len(mine),
                max((d.largest for d in mine), default=0.0),
                mine[0].t if mine else None,
            )
        )
    return out
