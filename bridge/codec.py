"""One codec registry for every stage message, shared by the Zenoh bus and the MCAP recorder.

Why one registry: the bytes a node publishes on Zenoh are the bytes the recorder writes into the MCAP
file, and replay decodes them with the same code (mcap's ``DecoderFactory`` idea), so a recording can be
republished unchanged and a replayed message is the exact dataclass a stage produced.

Wire format (message encoding ``"json"``, schema encoding ``"jsonschema"``): one JSON object per message
with one member per dataclass field, built generically from ``dataclasses.fields`` and the type hints:

* ``np.ndarray`` -> ``{"dtype": "float32", "shape": [480, 640], "data": <base64 of raw little-endian bytes>}``
  (one C-level base64 call per array: no per-element Python work, so 640×480 images stay cheap);
* ``bytes`` -> base64 string; ``IntEnum``/``Enum`` -> its value; ``int``/``float``/``str``/``bool`` as JSON;
* ``tuple[X, ...]`` -> JSON list of X; nested dataclasses -> nested objects.

Decoding rebuilds the dataclass through its constructor, so every ``__post_init__`` validation runs again:
a corrupted payload raises the stage's ``InvalidMessage`` or a :class:`CodecError` naming the schema and
the field path (``"harvest.perception.RgbdFrame: camera.world_T_camera: ..."``), never a half-built object.
"""
from __future__ import annotations

import binascii
import dataclasses
import enum
import json
import math
import sys
import types
import typing
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from harvest.control import types as control_types
from harvest.core.header import InvalidMessage
from harvest.mapping import types as mapping_types
from harvest.perception import types as perception_types
from harvest.planning import types as planning_types

__all__ = [
    "MESSAGE_ENCODING", "SCHEMA_ENCODING", "CodecError", "UnknownSchema", "DECODE_ERRORS", "Codec",
    "register", "codec_for", "encode", "decode", "registered_types", "schema_name_for", "message_diff",
]


MESSAGE_ENCODING = "json"          # MCAP channel message_encoding
SCHEMA_ENCODING = "jsonschema"     # MCAP schema encoding
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

# Only plain numeric dtypes travel: an object dtype from an untrusted payload must never reach numpy.
_ALLOWED_DTYPE_KINDS = frozenset("biufc")
# Integers travel as signed 64-bit values (stamps in ns, ids, counts): what MCAP and numpy can hold.
_INT_MIN, _INT_MAX = -(2**63), 2**63 - 1
_LITTLE_ENDIAN = sys.byteorder == "little"


class CodecError(ValueError):
    """A message could not be encoded or decoded; names the schema, the field path and the problem."""

    def __init__(self, schema: str, field: str, problem: str):
        self.schema = schema
        self.field = field
        self.problem = problem
        where = f"{schema}: {field}" if field else schema
        super().__init__(f"{where}: {problem}")


class UnknownSchema(CodecError, KeyError):
    """No codec is registered for this type or schema name."""

    def __str__(self) -> str:  # KeyError would otherwise quote the whole message
        return ValueError.__str__(self)


# What ``decode`` may raise for a bad payload: the codec's own error, or the stage's validation error.
DECODE_ERRORS: tuple[type[Exception], ...] = (CodecError, InvalidMessage)


class _Bad(Exception):
    """Internal: a problem at a field path, turned into CodecError with the schema name at the top."""

    def __init__(self, path: str, problem: str):
        self.path = path
        self.problem = problem


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


class _Blob:
    """Base64 text (ASCII bytes) to splice into the JSON output verbatim.

    ``json.dumps`` scans every character of a multi-megabyte base64 string for escaping; base64 never needs
    escaping, so the encoder writes a short placeholder and splices the bytes in afterwards (halves the
    encode time of a 640×480 RGB-D frame).
    """

    __slots__ = ("data",)

    def __init__(self, data: bytes):
        self.data = data


def _dumps(obj: Any) -> bytes:
    """Compact ASCII JSON of ``obj``, with each _Blob spliced in as a JSON string."""
    blobs: list[bytes] = []

    def placeholder(o: Any) -> str:
        if isinstance(o, _Blob):
            blobs.append(o.data)
            return f"\x00{len(blobs) - 1}\x00"
        raise TypeError(f"{type(o).__name__} is not JSON serialisable")

    text = json.dumps(obj, separators=(",", ":"), allow_nan=False, default=placeholder)
    if not blobs:
        return text.encode("ascii")
    if text.count("\\u0000") != 2 * len(blobs):
        # A message string itself holds NUL, so placeholders would be ambiguous: take the slow, plain path.
        return json.dumps(obj, separators=(",", ":"), allow_nan=False,
                          default=lambda o: o.data.decode("ascii")).encode("ascii")
    out: list[bytes] = []
    pos = 0
    for i, blob in enumerate(blobs):
        marker = f'"\\u0000{i}\\u0000"'
        j = text.index(marker, pos)
        out += (text[pos:j].encode("ascii"), b'"', blob, b'"')
        pos = j + len(marker)
    out.append(text[pos:].encode("ascii"))
    return b"".join(out)


# --------------------------------------------------------------------------------------------------
# Field converters. Each type hint compiles once to (to_json, from_json, json_schema); messages then
# run through closures, with no type-hint inspection per message.
# --------------------------------------------------------------------------------------------------

_ToJson = Callable[[Any, str], Any]
_FromJson = Callable[[Any, str], Any]


@dataclass(frozen=True, slots=True)
class _Converter:
    to_json: _ToJson
    from_json: _FromJson
    schema: dict


def _array_converter() -> _Converter:
    def to_json(value: Any, path: str) -> dict:
        if not isinstance(value, np.ndarray):
            raise _Bad(path, f"must be a numpy array, got {type(value).__name__}")
        if value.dtype.kind not in _ALLOWED_DTYPE_KINDS:
            raise _Bad(path, f"dtype {value.dtype} cannot be encoded (numeric dtypes only)")
        little = value.dtype.newbyteorder("<")
        # No copy when the array is already C-contiguous and little-endian (the usual case).
        contiguous = np.ascontiguousarray(value, dtype=little)
        data = binascii.b2a_base64(contiguous.reshape(-1).view(np.uint8), newline=False)
        return {"dtype": value.dtype.name, "shape": list(value.shape), "data": _Blob(data)}

    def from_json(obj: Any, path: str) -> np.ndarray:
        if not isinstance(obj, dict):
            raise _Bad(path, f"an array must be an object with dtype, shape and data, got {type(obj).__name__}")
        missing = {"dtype", "shape", "data"} - obj.keys()
        if missing:
            raise _Bad(path, f"array object lacks {sorted(missing)}")
        extra = obj.keys() - {"dtype", "shape", "data"}
        if extra:
            raise _Bad(path, f"array object has unexpected members {sorted(extra)}")
        name, shape, data = obj["dtype"], obj["shape"], obj["data"]
        if not isinstance(name, str):
            raise _Bad(_join(path, "dtype"), "must be a string")
        try:
            dtype = np.dtype(name)
        except TypeError:
            raise _Bad(_join(path, "dtype"), f"unknown dtype {name!r}") from None
        if dtype.kind not in _ALLOWED_DTYPE_KINDS or dtype.fields is not None or dtype.subdtype is not None:
            raise _Bad(_join(path, "dtype"), f"dtype {name!r} is not a plain numeric dtype")
        if (not isinstance(shape, list)
                or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)):
            raise _Bad(_join(path, "shape"), f"must be a list of non-negative integers, got {shape!r}")
        if not isinstance(data, str):
            raise _Bad(_join(path, "data"), "must be a base64 string")
        try:
            raw = binascii.a2b_base64(data, strict_mode=True)
        except (binascii.Error, ValueError) as exc:
            raise _Bad(_join(path, "data"), f"invalid base64: {exc}") from None
        count = math.prod(shape)
        if len(raw) != count * dtype.itemsize:
            raise _Bad(_join(path, "data"), f"{len(raw)} bytes do not fill shape {tuple(shape)} of {dtype} "
                                           f"({count * dtype.itemsize} bytes)")
        if _LITTLE_ENDIAN:
            # The native dtype, not an explicit '<' one: some consumers (Open3D) refuse the '<d' buffer format.
            array = np.frombuffer(raw, dtype=dtype).reshape(shape)
        else:
            array = np.frombuffer(raw, dtype=dtype.newbyteorder("<")).reshape(shape).astype(dtype)
        return array

    schema = {
        "type": "object",
        "description": "numpy array: raw little-endian bytes in C order, base64",
        "properties": {
            "dtype": {"type": "string", "description": "numpy dtype name, e.g. float32, uint8"},
            "shape": {"type": "array", "items": {"type": "integer", "minimum": 0}},
            "data": {"type": "string", "contentEncoding": "base64"},
        },
        "required": ["dtype", "shape", "data"],
        "additionalProperties": False,
    }
    return _Converter(to_json, from_json, schema)


def _bytes_converter() -> _Converter:
    def to_json(value: Any, path: str) -> str:
        if not isinstance(value, (bytes, bytearray, memoryview)):
            raise _Bad(path, f"must be bytes, got {type(value).__name__}")
        return _Blob(binascii.b2a_base64(value, newline=False))

    def from_json(obj: Any, path: str) -> bytes:
        if not isinstance(obj, str):
            raise _Bad(path, f"must be a base64 string, got {type(obj).__name__}")
        try:
            return binascii.a2b_base64(obj, strict_mode=True)
        except (binascii.Error, ValueError) as exc:
            raise _Bad(path, f"invalid base64: {exc}") from None

    return _Converter(to_json, from_json, {"type": "string", "contentEncoding": "base64"})


def _scalar_converter(kind: type) -> _Converter:
    if kind is bool:
        def to_json(value, path):
            if not isinstance(value, (bool, np.bool_)):
                raise _Bad(path, f"must be a bool, got {type(value).__name__}")
            return bool(value)

        def from_json(obj, path):
            if not isinstance(obj, bool):
                raise _Bad(path, f"must be a JSON boolean, got {type(obj).__name__}")
            return obj
        return _Converter(to_json, from_json, {"type": "boolean"})

    if kind is int:
        def to_json(value, path):
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
                raise _Bad(path, f"must be an integer, got {type(value).__name__}")
            if not _INT_MIN <= int(value) <= _INT_MAX:
                raise _Bad(path, f"must fit a signed 64-bit integer, got {value}")
            return int(value)

        def from_json(obj, path):
            if isinstance(obj, bool) or not isinstance(obj, int):
                raise _Bad(path, f"must be a JSON integer, got {type(obj).__name__}")
            if not _INT_MIN <= obj <= _INT_MAX:
                raise _Bad(path, "must fit a signed 64-bit integer")
            return obj
        return _Converter(to_json, from_json, {"type": "integer", "minimum": _INT_MIN, "maximum": _INT_MAX})

    if kind is float:
        def to_json(value, path):
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise _Bad(path, f"must be a number, got {type(value).__name__}")
            value = float(value)
            if not math.isfinite(value):  # JSON has no NaN/inf; the messages forbid them anyway
                raise _Bad(path, f"must be finite to encode, got {value}")
            return value

        def from_json(obj, path):
            if isinstance(obj, bool) or not isinstance(obj, (int, float)):
                raise _Bad(path, f"must be a JSON number, got {type(obj).__name__}")
            try:
                value = float(obj)
            except OverflowError:
                raise _Bad(path, "number too large for a float") from None
            if not math.isfinite(value):   # 1e400 parses as inf
                raise _Bad(path, f"must be finite, got {value}")
            return value
        return _Converter(to_json, from_json, {"type": "number"})

    if kind is str:
        def to_json(value, path):
            if not isinstance(value, str):
                raise _Bad(path, f"must be a string, got {type(value).__name__}")
            return value

        def from_json(obj, path):
            if not isinstance(obj, str):
                raise _Bad(path, f"must be a JSON string, got {type(obj).__name__}")
            return obj
        return _Converter(to_json, from_json, {"type": "string"})

    raise TypeError(f"no scalar converter for {kind!r}")


def _enum_converter(kind: type[enum.Enum]) -> _Converter:
    values = [member.value for member in kind]
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        json_type = "integer"
    elif all(isinstance(v, str) for v in values):
        json_type = "string"
    else:
        raise TypeError(f"enum {kind.__name__} mixes value types; only all-int or all-str enums are encodable")
    by_value = {member.value: member for member in kind}

    def to_json(value, path):
        if not isinstance(value, kind):
            raise _Bad(path, f"must be {kind.__name__}, got {type(value).__name__}")
        return value.value

    def from_json(obj, path):
        if isinstance(obj, bool) or not isinstance(obj, (int, str)):
            raise _Bad(path, f"must be a {kind.__name__} value, got {type(obj).__name__}")
        try:
            return by_value[obj]
        except (KeyError, TypeError):
            raise _Bad(path, f"{obj!r} is not a {kind.__name__} value ({values})") from None

    names = ", ".join(f"{m.name}={m.value!r}" for m in kind)
    return _Converter(to_json, from_json, {"type": json_type, "enum": values, "description": f"{kind.__name__}: {names}"})


def _tuple_converter(item: _Converter) -> _Converter:
    def to_json(value, path):
        if not isinstance(value, (tuple, list)):
            raise _Bad(path, f"must be a tuple, got {type(value).__name__}")
        return [item.to_json(v, f"{path}[{i}]") for i, v in enumerate(value)]

    def from_json(obj, path):
        if not isinstance(obj, list):
            raise _Bad(path, f"must be a JSON list, got {type(obj).__name__}")
        return tuple(item.from_json(v, f"{path}[{i}]") for i, v in enumerate(obj))

    return _Converter(to_json, from_json, {"type": "array", "items": item.schema})


_STRUCTS: dict[type, _Converter] = {}


def _struct_converter(cls: type) -> _Converter:
    """Converter for a dataclass: one member per field, rebuilt through the constructor (validation reruns)."""
    cached = _STRUCTS.get(cls)
    if cached is not None:
        return cached
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.init]
    converters = [(f.name, _converter_for(hints[f.name], f"{cls.__name__}.{f.name}")) for f in fields]
    names = frozenset(name for name, _ in converters)

    def to_json(value, path):
        if type(value) is not cls:
            raise _Bad(path, f"must be {cls.__name__}, got {type(value).__name__}")
        return {name: conv.to_json(getattr(value, name), _join(path, name)) for name, conv in converters}

    def from_json(obj, path):
        if not isinstance(obj, dict):
            raise _Bad(path, f"must be a JSON object for {cls.__name__}, got {type(obj).__name__}")
        if obj.keys() != names:
            missing = sorted(names - obj.keys())
            extra = sorted(obj.keys() - names)
            problem = "; ".join(p for p in (missing and f"missing fields {missing}",
                                            extra and f"unexpected fields {extra}") if p)
            raise _Bad(_join(path, (missing or extra)[0]), f"{cls.__name__}: {problem}")
        kwargs = {name: conv.from_json(obj[name], _join(path, name)) for name, conv in converters}
        try:
            return cls(**kwargs)
        except InvalidMessage:
            raise  # the stage's own typed error already names the type and field
        except Exception as exc:  # a validator tripped over a value it did not expect: still typed
            raise _Bad(path or cls.__name__, f"{cls.__name__} rejected the payload: {type(exc).__name__}: {exc}") from exc

    schema = {
        "type": "object",
        "title": cls.__name__,
        "description": (cls.__doc__ or "").strip().split("\n\n")[0],
        "properties": {name: conv.schema for name, conv in converters},
        "required": [name for name, _ in converters],
        "additionalProperties": False,
    }
    converter = _Converter(to_json, from_json, schema)
    _STRUCTS[cls] = converter
    return converter


def _converter_for(hint: Any, where: str) -> _Converter:
    if hint is np.ndarray or typing.get_origin(hint) is np.ndarray:
        return _array_converter()
    if hint is bytes:
        return _bytes_converter()
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        return _enum_converter(hint)
    if hint in (bool, int, float, str):
        return _scalar_converter(hint)
    origin = typing.get_origin(hint)
    if origin is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return _tuple_converter(_converter_for(args[0], f"{where}[]"))
        raise TypeError(f"{where}: only homogeneous tuple[X, ...] is encodable, got {hint!r}")
    if origin in (typing.Union, types.UnionType):
        raise TypeError(f"{where}: optional/union fields are not encodable ({hint!r}); use a separate type")
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _struct_converter(hint)
    raise TypeError(f"{where}: no codec for field type {hint!r}")


# --------------------------------------------------------------------------------------------------
# Registry
# --------------------------------------------------------------------------------------------------


def schema_name_for(cls: type) -> str:
    """``harvest.<stage>.<Class>``, the stage being the room (``harvest.<stage>...``) that owns the type.

    A public interface: recordings name their schemas so, and a rename would orphan every recording.
    """
    parts = cls.__module__.split(".")
    stage = parts[1] if parts[0] == "harvest" and len(parts) > 1 else parts[0]
    return f"harvest.{stage}.{cls.__name__}"


class Codec:
    """Encode/decode one message type; also carries its MCAP schema (JSON Schema bytes)."""

    __slots__ = ("type", "schema_name", "json_schema", "schema_data", "_converter")

    message_encoding = MESSAGE_ENCODING
    schema_encoding = SCHEMA_ENCODING

    def __init__(self, cls: type):
        self.type = cls
        self.schema_name = schema_name_for(cls)
        self._converter = _struct_converter(cls)
        self.json_schema = {"$schema": JSON_SCHEMA_DIALECT, "$id": self.schema_name,
                            **self._converter.schema, "title": self.schema_name}
        self.schema_data = json.dumps(self.json_schema, indent=1, sort_keys=False).encode("utf-8")

    def __repr__(self) -> str:
        return f"Codec({self.schema_name})"

    def encode(self, msg: Any) -> bytes:
        """JSON bytes of ``msg``; raises CodecError if ``msg`` is not this codec's type."""
        try:
            obj = self._converter.to_json(msg, "")
        except _Bad as bad:
            raise CodecError(self.schema_name, bad.path, bad.problem) from None
        return _dumps(obj)

    def decode(self, data: bytes | bytearray | memoryview) -> Any:
        """The message ``data`` encodes, fully validated; raises CodecError or InvalidMessage."""
        try:
            obj = json.loads(bytes(data) if isinstance(data, memoryview) else data)
        except RecursionError:
            raise CodecError(self.schema_name, "", "payload nested too deeply") from None
        except ValueError as exc:   # not JSON, not UTF-8, or an integer of more digits than Python parses
            raise CodecError(self.schema_name, "", f"payload is not JSON: {exc}") from None
        try:
            return self._converter.from_json(obj, "")
        except _Bad as bad:
            raise CodecError(self.schema_name, bad.path, bad.problem) from bad.__cause__
        except RecursionError:
            raise CodecError(self.schema_name, "", "payload nested too deeply") from None


_BY_TYPE: dict[type, Codec] = {}
_BY_NAME: dict[str, Codec] = {}


def register(cls: type) -> Codec:
    """Register a message dataclass (idempotent) and return its codec. Raises TypeError if not encodable."""
    existing = _BY_TYPE.get(cls)
    if existing is not None:
        return existing
    codec = Codec(cls)
    clash = _BY_NAME.get(codec.schema_name)
    if clash is not None:
        raise TypeError(f"schema name {codec.schema_name} already used by {clash.type!r}")
    _BY_TYPE[cls] = codec
    _BY_NAME[codec.schema_name] = codec
    return codec


def codec_for(type_or_schema_name: type | str) -> Codec:
    """The codec for a registered message type or its schema name; raises UnknownSchema otherwise."""
    if isinstance(type_or_schema_name, str):
        codec = _BY_NAME.get(type_or_schema_name)
        if codec is None:
            raise UnknownSchema(type_or_schema_name, "", f"no codec registered (known: {sorted(_BY_NAME)})")
        return codec
    codec = _BY_TYPE.get(type_or_schema_name)
    if codec is None:
        name = getattr(type_or_schema_name, "__qualname__", repr(type_or_schema_name))
        raise UnknownSchema(name, "", "not a registered message type")
    return codec


def encode(msg: Any) -> bytes:
    """Encode a registered message with its type's codec."""
    return codec_for(type(msg)).encode(msg)


def decode(schema_name: str, data: bytes | bytearray | memoryview) -> Any:
    """Decode ``data`` with the codec registered under ``schema_name``."""
    return codec_for(schema_name).decode(data)


def registered_types() -> tuple[type, ...]:
    """Every registered message type, in registration order."""
    return tuple(_BY_TYPE)


def message_diff(a: Any, b: Any, path: str = "") -> str | None:
    """None if ``a`` and ``b`` are equal field by field (arrays: same dtype, shape and values), else where not.

    Dataclass ``==`` cannot compare ndarray fields, so replay checks and tests use this.
    """
    where = path or type(a).__name__
    if type(a) is not type(b):
        return f"{where}: type {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, np.ndarray):
        if a.dtype != b.dtype:
            return f"{where}: dtype {a.dtype} != {b.dtype}"
        if a.shape != b.shape:
            return f"{where}: shape {a.shape} != {b.shape}"
        if not np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"):
            return f"{where}: values differ"
        return None
    if dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            diff = message_diff(getattr(a, f.name), getattr(b, f.name), _join(path, f.name))
            if diff:
                return diff
        return None
    if isinstance(a, (tuple, list)):
        if len(a) != len(b):
            return f"{where}: length {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            diff = message_diff(x, y, f"{path}[{i}]")
            if diff:
                return diff
        return None
    return None if a == b else f"{where}: {a!r} != {b!r}"


MESSAGE_TYPES: tuple[type, ...] = (
    perception_types.CameraModel,
    perception_types.RgbdFrame,
    perception_types.StereoFrame,
    perception_types.LabelledCloud,
    mapping_types.ObstacleMap,
    planning_types.HarvestTarget,
    planning_types.GoalConfiguration,
    planning_types.PlanResult,
    control_types.JointTrajectory,
    control_types.JointState,
    control_types.ControllerGoal,
    control_types.ControllerCancel,
    control_types.ControllerFeedback,
    control_types.ControllerResult,
    control_types.Heartbeat,
    control_types.EStop,
    control_types.ControllerHealth,
)
for _cls in MESSAGE_TYPES:
    register(_cls)
del _cls
