"""Typed msgpack messages: strict decoding and JSON Schemas from one declaration.

A message type is a frozen dataclass deriving from :class:`Message`; an rpc request's
arguments are a :class:`Record` (see :mod:`protocols.rpc`). Their annotations are the schema
(the types :func:`convert` knows); ``field(metadata={"length": n})`` fixes a list's length,
``{"wire": key}`` names a field whose key is a Python keyword.
Cross-field rules go in ``_check``. Every failure raises :class:`ProtocolError` naming the
field and the problem.

On the wire every message is a msgpack map with ``v`` (schema version), ``t`` (sim time, s)
and ``seq``; unknown extra keys are ignored so that newer senders stay readable.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, TypeVar, get_args, get_origin

import msgpack

SCHEMA_VERSION = 1
#: Upper bound of one decoded payload (bytes); a 640×480 rgb8 image is 0.9 MiB.
MAX_PAYLOAD = 16 * 1024 * 1024
#: Structure bounds of a decoded message or request: the longest list or map, and how many
#: lists and maps one payload may hold (what the stack sends has a few dozen of a few dozen
#: items). They cap what a payload expands into at MAX_CONTAINERS × MAX_ITEMS objects;
#: without them 15 MB of nested empty lists decode into 15 million lists (1 GB, 5 s).
MAX_ITEMS = 1024
MAX_CONTAINERS = 256


class ProtocolError(ValueError):
    """A payload that is not a valid message of the expected type."""


M = TypeVar("M", bound="Record")


@dataclass(frozen=True)
class Record:
    """A typed map: the base of messages and of their nested parts."""

    def _check(self) -> None:
        """Cross-field validation; raise ProtocolError. Called after field decoding."""

    def to_dict(self) -> dict[str, Any]:
        return {_wire_name(f): _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls: type[M], data: Any, where: str = "") -> M:
        """Validate a decoded map into an instance; raises ProtocolError."""
        if not isinstance(data, dict):
            raise ProtocolError(f"{where or cls.__name__}: expected a map, got {_kind(data)}")
        hints = _hints(cls)
        values: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            name = _wire_name(f)
            path = f"{where}.{name}" if where else name
            if name not in data:
                if f.default is not dataclasses.MISSING:
                    values[f.name] = f.default
                    continue
                raise ProtocolError(f"{path}: missing field")
            values[f.name] = convert(data[name], hints[f.name], path, f.metadata)
        try:
            obj = cls(**values)
        except TypeError as exc:  # pragma: no cover - dataclass signature mismatch
            raise ProtocolError(f"{where or cls.__name__}: {exc}") from exc
        try:
            obj._check()
        except ProtocolError as exc:
            raise ProtocolError(f"{where}: {exc}" if where else str(exc)) from None
        return obj

    @classmethod
    def json_schema(cls) -> dict[str, Any]:
        """The JSON Schema (draft 2020-12) of this record's map."""
        hints = _hints(cls)
        props: dict[str, Any] = {}
        required: list[str] = []
        for f in dataclasses.fields(cls):
            props[_wire_name(f)] = _schema_of(hints[f.name], f.metadata)
            if f.default is dataclasses.MISSING:
                required.append(_wire_name(f))
        schema: dict[str, Any] = {"type": "object", "properties": props, "required": required}
        if cls.__doc__:
            schema["description"] = " ".join(cls.__doc__.split())
        return schema


@dataclass(frozen=True)
class Message(Record):
    """A top-level message: carries ``t`` (sim time, s) and ``seq``."""

    version: ClassVar[int] = SCHEMA_VERSION

    def encode(self) -> bytes:
        """The msgpack bytes of this message, with ``v``."""
        return msgpack.packb({"v": self.version, **self.to_dict()}, use_bin_type=True)

    @classmethod
    def decode(cls: type[M], payload: bytes | bytearray | memoryview) -> M:
        """Decode and validate msgpack bytes; raises ProtocolError naming what was wrong."""
        data = unpack(payload, cls.__name__)
        if not isinstance(data, dict):
            raise ProtocolError(f"{cls.__name__}: expected a map, got {_kind(data)}")
        version = data.get("v")
        if version != cls.version:
            raise ProtocolError(f"v: expected schema version {cls.version}, got {version!r}")
        return cls.from_dict(data)

    @classmethod
    def json_schema(cls) -> dict[str, Any]:
        schema = super().json_schema()
        schema = {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": cls.__name__,
            **schema,
        }
        schema["properties"] = {"v": {"const": cls.version}, **schema["properties"]}
        schema["required"] = ["v", *schema["required"]]
        return schema


def unpack(payload: bytes | bytearray | memoryview, what: str, bounded: bool = True) -> Any:
    """msgpack-decode a payload of at most MAX_PAYLOAD bytes; raises ProtocolError.

    ``bounded``: also refuse lists and maps longer than MAX_ITEMS and payloads holding more
    than MAX_CONTAINERS of them (off only for replies of trusted servers, e.g. board logs).
    """
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"{what}: payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    limits: dict[str, Any] = {}
    if bounded:
        containers = 0

        def count(container: Any) -> Any:
            nonlocal containers
            containers += 1
            if containers > MAX_CONTAINERS:
                raise ValueError(f"more than {MAX_CONTAINERS} lists and maps")
            return container

        limits = dict(
            max_array_len=MAX_ITEMS, max_map_len=MAX_ITEMS, list_hook=count, object_hook=count
        )
    try:
        return msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True, **limits)
    except Exception as exc:  # msgpack raises several unrelated types
        raise ProtocolError(
            f"{what}: not msgpack or beyond the size limits ({type(exc).__name__}: {exc})"
        ) from None


def _wire_name(f: dataclasses.Field) -> str:
    """A field's key on the wire: its name, or ``metadata["wire"]`` for a key that is a Python
    keyword (``from``)."""
    return f.metadata.get("wire", f.name)


def _plain(value: Any) -> Any:
    """A field's value as msgpack data: records (also in lists) as maps."""
    if isinstance(value, Record):
        return value.to_dict()
    if isinstance(value, list):
        return [_plain(x) for x in value]
    return value


def _kind(value: Any) -> str:
    return type(value).__name__


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def _is_optional(tp: Any) -> tuple[bool, Any]:
    if get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(get_args(tp)) == 2:
            return True, args[0]
    return False, tp


def _number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProtocolError(f"{path}: expected a number, got {_kind(value)}")
    x = float(value)
    if not math.isfinite(x):
        raise ProtocolError(f"{path}: not finite ({value})")
    return x


#: What a value must be, as said in an error (``got`` follows).
_EXPECTED = {bool: "true or false", int: "an integer", str: "a string", bytes: "bytes"}


def convert(value: Any, tp: Any, path: str, meta: typing.Mapping[str, Any] | None = None) -> Any:
    """``value`` checked against the annotation ``tp``; raises ProtocolError naming ``path``.

    The one validation of decoded data, for messages, rpc requests, controller parameters and
    deployment files alike: ``float`` (finite, ints accepted), ``int``, ``str``, ``bytes``,
    ``bool``, ``Literal[...]``, ``list[X]`` (``meta["length"]`` fixes its length),
    ``tuple[X, ...]`` and ``tuple[A, B, …]`` (from lists), ``dict[str, X]``, a :class:`Record`,
    and ``X | None``.
    """
    meta = meta or {}
    optional, tp = _is_optional(tp)
    if value is None:
        if optional:
            return None
        raise ProtocolError(f"{path}: must not be null")
    origin = get_origin(tp)
    if tp is float:
        return _number(value, path)
    if tp in _EXPECTED:
        ok = isinstance(value, tp) and not (tp is int and isinstance(value, bool))
        if not ok:
            raise ProtocolError(f"{path}: expected {_EXPECTED[tp]}, got {_kind(value)}")
        return value
    if origin is Literal:
        if value not in get_args(tp):
            choices = ", ".join(repr(a) for a in get_args(tp))
            raise ProtocolError(f"{path}: {value!r} is not one of {choices}")
        return value
    if origin is list:
        if not isinstance(value, list):
            raise ProtocolError(f"{path}: expected a list, got {_kind(value)}")
        length = meta.get("length")
        if length is not None and len(value) != length:
            raise ProtocolError(f"{path}: expected {length} items, got {len(value)}")
        (item,) = get_args(tp)
        return [convert(x, item, f"{path}[{i}]") for i, x in enumerate(value)]
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ProtocolError(f"{path}: expected a list, got {_kind(value)}")
        items = get_args(tp)
        if len(items) == 2 and items[1] is Ellipsis:
            items = (items[0],) * len(value)
        elif len(value) != len(items):
            raise ProtocolError(f"{path}: expected {len(items)} values, got {len(value)}")
        return tuple(
            convert(x, item, f"{path}[{i}]")
            for i, (x, item) in enumerate(zip(value, items, strict=True))
        )
    if origin is dict:
        if not isinstance(value, dict):
            raise ProtocolError(f"{path}: expected a map, got {_kind(value)}")
        key_type, item = get_args(tp)
        if key_type is not str:  # pragma: no cover - a bug in a declaration
            raise TypeError(f"map keys must be str at {path}")
        out = {}
        for key, x in value.items():
            if not isinstance(key, str):
                raise ProtocolError(f"{path}: expected string keys, got {_kind(key)}")
            out[key] = convert(x, item, f"{path}.{key}")
        return out
    if isinstance(tp, type) and issubclass(tp, Record):
        return tp.from_dict(value, path)
    raise TypeError(f"unsupported annotation {tp!r} at {path}")  # a bug in a declaration


def _schema_of(tp: Any, meta: typing.Mapping[str, Any]) -> dict[str, Any]:
    optional, tp = _is_optional(tp)
    origin = get_origin(tp)
    if tp is float:
        out: dict[str, Any] = {"type": "number"}
    elif tp is int:
        out = {"type": "integer"}
    elif tp is str:
        out = {"type": "string"}
    elif tp is bool:
        out = {"type": "boolean"}
    elif tp is bytes:
        out = {"type": "string", "contentEncoding": "msgpack-bin"}
    elif origin is Literal:
        out = {"enum": list(get_args(tp))}
    elif origin is list:
        out = {"type": "array", "items": _schema_of(get_args(tp)[0], {})}
        if meta.get("length") is not None:
            out["minItems"] = out["maxItems"] = meta["length"]
    elif origin is dict:
        out = {"type": "object", "additionalProperties": _schema_of(get_args(tp)[1], {})}
    elif isinstance(tp, type) and issubclass(tp, Record):
        out = tp.json_schema()
    else:  # pragma: no cover
        raise TypeError(f"unsupported annotation {tp!r}")
    if "unit" in meta:
        out["description"] = f"unit: {meta['unit']}"
    return {"anyOf": [out, {"type": "null"}]} if optional else out
