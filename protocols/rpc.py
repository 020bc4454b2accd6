"""Request/reply over zenoh queryables: msgpack maps with ``op``; replies with ``ok``.

Part rpc (``<robot>/<part>/rpc``): ``info``, ``set_active_source`` (``source``), ``home``.
World rpc (``<robot>/world/rpc``): ``set_object`` (``position`` or ``waypoints`` + ``times``),
``set_marker_offset`` (``arm``, ``offset``), ``reset`` (optional ``pose``).
Replies: ``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import msgpack

from protocols.codec import ProtocolError, unpack


class RpcError(RuntimeError):
    """A request that the server refused, or that got no reply."""


@dataclass(frozen=True)
class Request:
    """A decoded request: its ``op`` and the other fields."""

    op: str
    args: dict[str, Any]

    def string(self, name: str) -> str:
        value = self.args.get(name)
        if not isinstance(value, str) or not value:
            raise ProtocolError(f"{self.op}.{name}: expected a non-empty string")
        return value

    def vector(self, name: str, length: int | None = None) -> list[float]:
        """A list of finite floats (of ``length`` items if given)."""
        return as_vector(self.args.get(name), f"{self.op}.{name}", length)

    def optional(self, name: str) -> Any:
        return self.args.get(name)


def as_vector(value: Any, where: str, length: int | None = None) -> list[float]:
    if not isinstance(value, (list, tuple)):
        raise ProtocolError(f"{where}: expected a list of numbers")
    if length is not None and len(value) != length:
        raise ProtocolError(f"{where}: expected {length} numbers, got {len(value)}")
    out = []
    for i, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ProtocolError(f"{where}[{i}]: expected a finite number, got {x!r}")
        out.append(float(x))
    return out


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
