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
from collections.abc import Callable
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
        """The record as msgpack data: a map by wire name, nested records as maps (its lists
        are the record's own, not copies)."""
        data = {}
        for wire, name, encode, omit in _layout(type(self)):
            value = getattr(self, name)
            if not (omit and value is None):
                data[wire] = encode(value)
        return data

    @classmethod
    def from_dict(cls: type[M], data: Any, where: str = "") -> M:
        """Validate a decoded map into an instance; raises ProtocolError."""
        return _record_decoder(cls)(data, where)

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
        data: dict[str, Any] = {"v": self.version}
        for wire, name, encode, omit in _layout(type(self)):
            value = getattr(self, name)
            if not (omit and value is None):
                data[wire] = encode(value)
        return msgpack.packb(data, use_bin_type=True)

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


#: What a value must be, as said in an error (``got`` follows).
_EXPECTED = {bool: "true or false", int: "an integer", str: "a string", bytes: "bytes"}

#: The check of one annotation, compiled: (value, path) → the checked value, or ProtocolError
#: naming ``path``. Built once per annotation, so that decoding walks no type hints.
Decoder = Callable[[Any, str], Any]
_DECODERS: dict[tuple[Any, int | None], Decoder] = {}
_RECORD_DECODERS: dict[type, Decoder] = {}
#: Per record type: (wire name, attribute, how its value becomes msgpack data) of each field.
_LAYOUTS: dict[type, tuple[tuple[str, str, Callable[[Any], Any], bool], ...]] = {}


def convert(value: Any, tp: Any, path: str, meta: typing.Mapping[str, Any] | None = None) -> Any:
    """``value`` checked against the annotation ``tp``; raises ProtocolError naming ``path``.

    The one validation of decoded data, for messages, rpc requests, controller parameters and
    deployment files alike: ``float`` (finite, ints accepted), ``int``, ``str``, ``bytes``,
    ``bool``, ``Literal[...]``, ``list[X]`` (``meta["length"]`` fixes its length),
    ``tuple[X, ...]`` and ``tuple[A, B, …]`` (from lists), ``dict[str, X]``, a :class:`Record`,
    and ``X | None``.
    """
    return decoder(tp, meta)(value, path)


def decoder(tp: Any, meta: typing.Mapping[str, Any] | None = None) -> Decoder:
    """The compiled check of ``tp`` with ``meta``'s ``length`` (see :func:`convert`)."""
    length = meta.get("length") if meta else None
    found = _DECODERS.get((tp, length))
    if found is None:
        found = _DECODERS[tp, length] = _compile(tp, length)
    return found


def _compile(tp: Any, length: int | None) -> Decoder:
    optional, tp = _is_optional(tp)
    check = _compile_value(tp, length)
    if optional:

        def maybe(value: Any, path: str) -> Any:
            return None if value is None else check(value, path)

        return maybe

    def required(value: Any, path: str) -> Any:
        if value is None:
            raise ProtocolError(f"{path}: must not be null")
        return check(value, path)

    return required


def _compile_value(tp: Any, length: int | None) -> Decoder:
    """The check of a value that is not None."""
    origin = get_origin(tp)
    if tp is float:
        return _number
    if tp in _EXPECTED:
        return _exactly(tp)
    if origin is Literal:
        return _one_of(get_args(tp))
    if origin is list:
        return _list_of(get_args(tp)[0], length)
    if origin is tuple:
        return _tuple_of(get_args(tp))
    if origin is dict:
        key_type, item = get_args(tp)
        if key_type is not str:  # pragma: no cover - a bug in a declaration
            raise TypeError(f"map keys must be str in {tp!r}")
        return _map_of(decoder(item))
    if isinstance(tp, type) and issubclass(tp, Record):
        # Looked up when used, not now: a record may contain itself.
        return lambda value, path: tp.from_dict(value, path)
    raise TypeError(f"unsupported annotation {tp!r}")  # a bug in a declaration


def _number(value: Any, path: str) -> float:
    if type(value) is float and math.isfinite(value):
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProtocolError(f"{path}: expected a number, got {_kind(value)}")
    x = float(value)
    if not math.isfinite(x):
        raise ProtocolError(f"{path}: not finite ({value})")
    return x


def _exactly(tp: type) -> Decoder:
    def check(value: Any, path: str) -> Any:
        if isinstance(value, tp) and not (tp is int and isinstance(value, bool)):
            return value
        raise ProtocolError(f"{path}: expected {_EXPECTED[tp]}, got {_kind(value)}")

    return check


def _one_of(choices: tuple[Any, ...]) -> Decoder:
    def check(value: Any, path: str) -> Any:
        if value not in choices:
            listed = ", ".join(repr(a) for a in choices)
            raise ProtocolError(f"{path}: {value!r} is not one of {listed}")
        return value

    return check


def _each(check: Decoder, values: Any, path: str) -> list[Any]:
    """Every item checked; an item's path (``path[i]``) is only spelt out for the one that
    fails (the check runs again on it)."""
    try:
        return [check(x, "") for x in values]
    except ProtocolError:
        for i, x in enumerate(values):
            check(x, f"{path}[{i}]")
        raise


#: Per item type, whether a decoded list needs no conversion: every item already of that
#: exact type (and finite, for floats), the common case, checked at C speed.
_GOOD_AS_IS: dict[Any, Callable[[list[Any]], bool]] = {
    float: lambda v: all(type(x) is float for x in v) and all(map(math.isfinite, v)),
    str: lambda v: all(type(x) is str for x in v),
    int: lambda v: all(type(x) is int for x in v),
}


def _list_of(item: Any, length: int | None) -> Decoder:
    check = decoder(item)
    good_as_is = _GOOD_AS_IS.get(item)

    def check_list(value: Any, path: str) -> list[Any]:
        if not isinstance(value, list):
            raise ProtocolError(f"{path}: expected a list, got {_kind(value)}")
        if length is not None and len(value) != length:
            raise ProtocolError(f"{path}: expected {length} items, got {len(value)}")
        if good_as_is is not None and good_as_is(value):
            return list(value)  # the record's own list, as the item-by-item way gives
        return _each(check, value, path)

    return check_list


def _tuple_of(items: tuple[Any, ...]) -> Decoder:
    repeated = len(items) == 2 and items[1] is Ellipsis
    checks = [decoder(item) for item in items[: 1 if repeated else len(items)]]

    def check_tuple(value: Any, path: str) -> tuple[Any, ...]:
        if not isinstance(value, (list, tuple)):
            raise ProtocolError(f"{path}: expected a list, got {_kind(value)}")
        if repeated:
            return tuple(_each(checks[0], value, path))
        if len(value) != len(checks):
            raise ProtocolError(f"{path}: expected {len(checks)} values, got {len(value)}")
        pairs = enumerate(zip(value, checks, strict=True))
        return tuple(check(x, f"{path}[{i}]") for i, (x, check) in pairs)

    return check_tuple


def _map_of(check: Decoder) -> Decoder:
    def check_map(value: Any, path: str) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise ProtocolError(f"{path}: expected a map, got {_kind(value)}")
        out = {}
        for key, x in value.items():
            if not isinstance(key, str):
                raise ProtocolError(f"{path}: expected string keys, got {_kind(key)}")
            out[key] = check(x, f"{path}.{key}")
        return out

    return check_map


def _record_decoder(cls: type[M]) -> Callable[[Any, str], M]:
    found = _RECORD_DECODERS.get(cls)
    if found is None:
        found = _RECORD_DECODERS[cls] = _compile_record(cls)
    return found


def _compile_record(cls: type[M]) -> Callable[[Any, str], M]:
    hints = _hints(cls)
    fields = [
        (_wire_name(f), f.name, f.default, decoder(hints[f.name], f.metadata))
        for f in dataclasses.fields(cls)
    ]

    def decode(data: Any, where: str) -> M:
        if not isinstance(data, dict):
            raise ProtocolError(f"{where or cls.__name__}: expected a map, got {_kind(data)}")
        values: dict[str, Any] = {}
        for wire, name, default, check in fields:
            path = f"{where}.{wire}" if where else wire
            if wire in data:
                values[name] = check(data[wire], path)
            elif default is not dataclasses.MISSING:
                values[name] = default
            else:
                raise ProtocolError(f"{path}: missing field")
        try:
            obj = cls(**values)
        except TypeError as exc:  # pragma: no cover - dataclass signature mismatch
            raise ProtocolError(f"{where or cls.__name__}: {exc}") from exc
        try:
            obj._check()
        except ProtocolError as exc:
            raise ProtocolError(f"{where}: {exc}" if where else str(exc)) from None
        return obj

    return decode


def _layout(cls: type) -> tuple[tuple[str, str, Callable[[Any], Any], bool], ...]:
    """Per field: wire name, attribute, its encoder, and whether a None is left off the wire
    (``metadata["omit_none"]``: an optional field added later, so that messages without it
    encode as before and records keep their bytes)."""
    found = _LAYOUTS.get(cls)
    if found is None:
        hints = _hints(cls)
        found = _LAYOUTS[cls] = tuple(
            (
                _wire_name(f),
                f.name,
                _as_data if _may_hold_record(hints[f.name]) else _as_is,
                bool(f.metadata.get("omit_none")),
            )
            for f in dataclasses.fields(cls)
        )
    return found


def _may_hold_record(tp: Any) -> bool:
    """Whether a value of annotation ``tp`` may contain a record (then it needs converting)."""
    if isinstance(tp, type) and issubclass(tp, Record):
        return True
    return any(_may_hold_record(arg) for arg in get_args(tp))


def _as_is(value: Any) -> Any:
    return value


def _as_data(value: Any) -> Any:
    """A value as msgpack data: records (also in lists) as maps."""
    if isinstance(value, Record):
        return value.to_dict()
    if isinstance(value, list):
        return [_as_data(x) for x in value]
    return value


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
