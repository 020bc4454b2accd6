"""Digests of a record: one SHA-256 per channel over its payloads in order, and one over all.

Two runs of the same deployment, seed and experiment in lockstep publish the same payloads on
every deterministic channel, in the same order per channel (a channel has one sender per
key, and zenoh keeps a sender's order), so their digests match whatever the machine did.
Kept out of the overall digest: the channels under ``aicub/`` — the recorder's liveliness
events, which say when in wall time a process came and went — and the clock's own traffic
under ``<robot>/clock/`` (a tick's watermark is what had been reported when it went out,
which depends on who was quicker). No message on the other channels carries wall time.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from components.records.reader import KeyFilter, Recording

#: Channels whose payloads depend on wall time or on who was quicker (the module docstring).
UNDETERMINED_CHANNELS = ("aicub/**", "*/clock/**")


@dataclass(frozen=True)
class ChannelDigest:
    key: str
    count: int
    sha256: str
    deterministic: bool


def channel_digests(recording: Recording) -> list[ChannelDigest]:
    """Per channel, by key: the SHA-256 of its payloads (each prefixed by its length)."""
    hashes: dict[str, hashlib._Hash] = {}
    counts: dict[str, int] = {}
    for message in recording.raw():
        digest = hashes.get(message.key)
        if digest is None:
            digest = hashes[message.key] = hashlib.sha256()
            counts[message.key] = 0
        digest.update(len(message.payload).to_bytes(8, "little"))
        digest.update(message.payload)
        counts[message.key] += 1
    undetermined = KeyFilter(UNDETERMINED_CHANNELS)
    return [
        ChannelDigest(key, counts[key], hashes[key].hexdigest(), not undetermined(key))
        for key in sorted(hashes)
    ]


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
