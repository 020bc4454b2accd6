"""Digests of a record: one SHA-256 per channel over its payloads in order, and one over all.

Two runs of the same deployment, seed and experiment in lockstep publish the same payloads on
every deterministic channel, so their digests match whatever the machine did. A channel's
payloads are taken in the order of their sim time ``t``, those of one time in the order of
their bytes: zenoh keeps each sender's order, but a channel that two senders share
interleaves them as they arrive, which is the scheduler's doing, not the run's (commands no
longer share one: each sender has its own key, ``<robot>/<part>/command/<source>``). (A
payload without ``t`` counts as the latest.)
Kept out of the overall digest: the channels under ``aicub/`` — the recorder's liveliness
events, which say when in wall time a process came and went — and the clock's own traffic
under ``<robot>/clock/`` (a tick's watermark is what had been reported when it went out,
which depends on who was quicker). No message on the other channels carries wall time.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import msgpack

from components.records.reader import KeyFilter, Recording

#: Channels whose payloads depend on wall time or on who was quicker (the module docstring).
UNDETERMINED_CHANNELS = ("aicub/**", "*/clock/**")


@dataclass(frozen=True)
class ChannelDigest:
    key: str
    count: int
    sha256: str
    deterministic: bool


def _stamp(payload: bytes) -> float:
    try:
        t = msgpack.unpackb(payload, raw=False).get("t")
    except Exception:  # not a msgpack map
        return math.inf
    return float(t) if isinstance(t, (int, float)) and not isinstance(t, bool) else math.inf


def channel_digests(recording: Recording) -> list[ChannelDigest]:
    """Per channel, by key: the SHA-256 of its payloads (each prefixed by its length), in
    the order of the module docstring."""
    payloads: dict[str, list[tuple[float, bytes]]] = {}
    for message in recording.raw():
        payloads.setdefault(message.key, []).append((_stamp(message.payload), message.payload))
    undetermined = KeyFilter(UNDETERMINED_CHANNELS)
    out = []
    for key in sorted(payloads):
        digest = hashlib.sha256()
        for _t, payload in sorted(payloads[key]):
            digest.update(len(payload).to_bytes(8, "little"))
            digest.update(payload)
        out.append(
            ChannelDigest(key, len(payloads[key]), digest.hexdigest(), not undetermined(key))
        )
    return out


def record_digest(channels: list[ChannelDigest]) -> str:
    """The SHA-256 over the deterministic channels' keys, counts and digests."""
    overall = hashlib.sha256()
    for channel in channels:
        if channel.deterministic:
            overall.update(f"{channel.key} {channel.count} {channel.sha256}\n".encode())
    return overall.hexdigest()


def format_digests(channels: list[ChannelDigest]) -> str:
    """One line per channel (``-`` marks one left out of the digest), then ``digest <hex>``."""
    width = max([3, *(len(c.key) for c in channels)])
    lines = [
        f"{c.sha256}  {'' if c.deterministic else '-'}{c.key:<{width}}  {c.count:>8}"
        for c in channels
    ]
    lines.append(f"digest {record_digest(channels)}")
    return "\n".join(lines)
