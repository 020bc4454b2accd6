"""Request/reply over zenoh queryables: msgpack maps with ``op``; replies with ``ok``.

A service declares its operations (:class:`Operations`; the stack's are in
:mod:`protocols.services`) and checks every request against them.
Replies: ``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import msgpack

from protocols.codec import ProtocolError, Record, unpack


class RpcError(RuntimeError):
    """A request that the server refused, or that got no reply."""


@dataclass(frozen=True)
class Request:
    """A decoded request: its ``op`` and the other fields, not yet checked."""

    op: str
    args: dict[str, Any]


@dataclass(frozen=True)
class Operations:
    """The operations one rpc service answers: op → the :class:`Record` of its arguments.

    Declaring them is what checks them: :meth:`parse` validates a request's fields as strictly
    as a message's (types, lengths, cross-field rules), so a bad request is refused with the
    field at fault named ``<op>.<field>`` before any handler sees it.
    """

    service: str
    requests: Mapping[str, type[Record]]
    #: op → the record of its reply's fields (beside ``ok``); an op without one answers a
    #: free-form report (e.g. ``info``'s counters).
    replies: Mapping[str, type[Record]] = field(default_factory=dict)

    def parse(self, request: Request) -> Record:
        """The request's arguments as its operation's record; raises ProtocolError."""
        kind = self.requests.get(request.op)
        if kind is None:
            known = ", ".join(self.requests)
            raise ProtocolError(
                f"op: unknown operation {request.op!r} ({self.service} knows: {known})"
            )
        return kind.from_dict(request.args, request.op)

    def parse_reply(self, op: str, reply: Mapping[str, Any]) -> Record:
        """A reply map (``decode_reply``'s) as ``op``'s reply record; raises ProtocolError
        naming the field as ``<op> reply.<field>``."""
        return self.replies[op].from_dict(dict(reply), f"{op} reply")


def encode_request(op: str, **args: Any) -> bytes:
    return msgpack.packb({"op": op, **args}, use_bin_type=True)


def decode_request(payload: bytes | None) -> Request:
    if not payload:
        raise ProtocolError("request: empty payload (expected a msgpack map with 'op')")
    data = unpack(payload, "request")
    if not isinstance(data, dict) or not isinstance(data.get("op"), str):
        raise ProtocolError("request: expected a msgpack map with a string 'op'")
    op = data.pop("op")
    return Request(op, data)


def encode_reply(ok: bool = True, error: str | None = None, **fields: Any) -> bytes:
    body: dict[str, Any] = {"ok": ok, **fields}
    if error is not None:
        body["error"] = error
    return msgpack.packb(body, use_bin_type=True)


def decode_reply(payload: bytes) -> dict[str, Any]:
    """The reply map; raises RpcError if the server said ``ok: false``."""
    data = unpack(payload, "reply", bounded=False)  # board logs hold thousands of entries
    if not isinstance(data, dict) or "ok" not in data:
        raise RpcError(f"malformed reply: {data!r}")
    if not data["ok"]:
        raise RpcError(str(data.get("error", "request failed")))
    return data
