"""How a part changed hands between two controllers, from the robot's log of obeyed commands
(the swap tests and ``benchmarks/supervisor_bench.py``)."""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

from deploy.harness import Deployed
from protocols import keys
from protocols.rpc import encode_request

#: The seconds before a switch whose command intervals count as the old controller's normal ones.
NORMAL_WINDOW_S = 5.0


@dataclass(frozen=True)
class Handover:
    """How one part changed hands, from the robot's log of obeyed commands (arrival sim time,
    source). Times are sim seconds."""

    switch: float  #: the new controller's first obeyed command
    gap: float  #: from the old controller's last obeyed command to ``switch``
    #: The old controller's intervals between its consecutive obeyed commands in the
    #: ``NORMAL_WINDOW_S`` before the switch: its ordinary command jitter (empty if it was not
    #: commanding).
    intervals: list[float]
    late_old: int  #: old commands obeyed after the new one's first

    def bound(self, period: float) -> float:
        """The most the design lets ``gap`` be: the old controller stays obeyed until the new
        one's first command, so the gap is within the old one's own command interval (at most
        its largest normal one, and at least a period) plus the new one's period."""
        return max([period, *self.intervals]) + period


def handover(before: dict, after: dict, old: str, new: str) -> Handover:
    """The handover of one part between two part infos (``before`` taken before the swap)."""
    since = before["obeyed_log"][-1][0]
    log = [e for e in after["obeyed_log"] if e[1] in (old, new) and e[0] >= since]
    first_new = next(i for i, (_, source) in enumerate(log) if source == new)
    late_old = sum(1 for _, source in log[first_new:] if source == old)
    switch = log[first_new][0]
    # The old controller's own run of obeyed commands up to the switch (not across another
    # source's turn, e.g. an earlier swap), within the window.
    steady: list[float] = []
    for t, source in reversed(after["obeyed_log"]):
        if t >= switch:
            continue
        if source != old or t < switch - NORMAL_WINDOW_S:
            break
        steady.insert(0, t)
    intervals = [b - a for a, b in itertools.pairwise(steady)]
    previous = log[first_new - 1][0] if first_new else since
    return Handover(switch, switch - previous, intervals, late_old)


def part_info(d: Deployed, part: str) -> dict:
    return d.bus().call(keys.part_rpc("icubSim", part), encode_request("info"), timeout=5.0)


def obeys(d: Deployed, part: str, source: str, timeout: float = 30.0) -> dict:
    """Wait until the robot's part has obeyed ``source`` for a while; returns the part info."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        info = part_info(d, part)
        recent = [s for _, s in info["obeyed_log"][-20:]]
        if len(recent) == 20 and set(recent) == {source}:
            return info
        time.sleep(0.2)
    raise AssertionError(f"{part} is not obeying {source}: {info['obeyed_log'][-20:]}")
