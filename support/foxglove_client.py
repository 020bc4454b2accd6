"""A Foxglove WebSocket protocol client, as Foxglove's app is one (protocol v1: subprotocol
``foxglove.websocket.v1``, which foxglove-sdk 0.30's server calls ``foxglove.sdk.v1``).

What it speaks (github.com/foxglove/ws-protocol, docs/spec.md): the server's JSON text
messages (``serverInfo``, ``advertise`` with each channel's id, topic, encoding, schema name,
schema and its encoding), the client's ``subscribe`` (a subscription id per channel id), and
the server's binary message data: opcode 0x01, the subscription id (u32, little-endian), the
log time (u64 ns) and the message's bytes.
"""

from __future__ import annotations

import contextlib
import json
import struct
import time
from dataclasses import dataclass
from typing import Any

from websockets.sync.client import connect

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01


@dataclass(frozen=True)
class Advertised:
    id: int
    topic: str
    encoding: str
    schema_name: str
    schema: str
    schema_encoding: str


class FoxgloveClient:
    def __init__(self, url: str, timeout: float = 30.0) -> None:
        self._connection = contextlib.ExitStack()  # closed by close()
        self.ws = self._connection.enter_context(
            connect(url, subprotocols=SUBPROTOCOLS, max_size=None, open_timeout=timeout)
        )
        self.channels: dict[int, Advertised] = {}
        self.server_info: dict[str, Any] | None = None
        self._subscribed: dict[int, int] = {}  # subscription id → channel id

    def close(self) -> None:
        self._connection.close()

    def _text(self, message: dict[str, Any]) -> None:
        if message.get("op") == "serverInfo":
            self.server_info = message
        elif message.get("op") == "advertise":
            for c in message["channels"]:
                self.channels[c["id"]] = Advertised(
                    c["id"],
                    c["topic"],
                    c["encoding"],
                    c["schemaName"],
                    c["schema"],
                    c.get("schemaEncoding", ""),
                )

    def subscribe_new(self) -> None:
        """Subscribe to every advertised channel not subscribed to yet."""
        new = [c for c in self.channels if c not in self._subscribed.values()]
        subscriptions = []
        for channel_id in new:
            subscription = len(self._subscribed) + 1
            self._subscribed[subscription] = channel_id
            subscriptions.append({"id": subscription, "channelId": channel_id})
        if subscriptions:
            self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def first_of_each(
        self, wanted: set[str], timeout: float
    ) -> dict[str, tuple[Advertised, int, bytes]]:
        """The first message (channel, log time ns, bytes) of every channel, subscribing to
        channels as they are advertised, until one of each topic in ``wanted`` (and of every
        channel advertised meanwhile) came, or ``timeout`` s passed. A channel is unsubscribed
        once its first message is in: the server drops the oldest of a slow client's queued
        messages, so a flood of images still coming would push out a one-off message (an
        event) on a loaded machine."""
        first: dict[str, tuple[Advertised, int, bytes]] = {}
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            topics = {c.topic for c in self.channels.values()}
            if first and wanted <= set(first) and topics <= set(first):
                break
            try:
                raw = self.ws.recv(timeout=max(0.01, deadline - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(raw, str):
                self._text(json.loads(raw))
                self.subscribe_new()
            elif raw[0] == MESSAGE_DATA:
                subscription, log_time = struct.unpack_from("<IQ", raw, 1)
                channel = self.channels[self._subscribed[subscription]]
                if channel.topic not in first:
                    first[channel.topic] = (channel, log_time, bytes(raw[13:]))
                    unsubscribe = {"op": "unsubscribe", "subscriptionIds": [subscription]}
                    self.ws.send(json.dumps(unsubscribe))
        return first
