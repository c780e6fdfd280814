"""One codec registry for every stage message, shared by the Zenoh bus and the MCAP recorder.

Why one registry: the bytes a node publishes on Zenoh are the bytes the recorder writes into the MCAP
file, and replay decodes them with the same code (mcap's ``DecoderFactory`` idea), so a recording can be
republished unchanged and a replayed message is the exact dataclass a stage produced.

The wire format is protobuf with descriptors generated from the dataclasses
(:mod:`harvest.bridge.protobuf_codec`: arrays as raw little-endian bytes behind a dtype/shape header,
a schema version in every message). Recordings made before it hold the JSON format
(:mod:`harvest.bridge.json_codec`); :func:`codec_for_channel` picks the decoder a recorded channel needs.

Decoding rebuilds the dataclass through its constructor, so every ``__post_init__`` validation runs again:
a corrupted payload raises the stage's ``InvalidMessage`` or a :class:`CodecError` naming the schema and
the field path (``"harvest.perception.RgbdFrame: camera.world_T_camera: ..."``), never a half-built object.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from harvest.bridge import json_codec
from harvest.bridge.codec_errors import DECODE_ERRORS, CodecError, UnknownSchema, UnsupportedVersion
from harvest.bridge.json_codec import JsonCodec
from harvest.bridge.protobuf_codec import MESSAGE_ENCODING, SCHEMA_ENCODING, ProtobufCodec
from harvest.control import types as control_types
from harvest.core import types as core_types
from harvest.mapping import types as mapping_types
from harvest.perception import types as perception_types
from harvest.planning import types as planning_types

__all__ = [
    "MESSAGE_ENCODING", "SCHEMA_ENCODING", "CodecError", "UnknownSchema", "UnsupportedVersion", "DECODE_ERRORS",
    "Codec", "register", "codec_for", "codec_for_channel", "legacy_codec_for", "encode", "decode",
    "registered_types", "schema_name_for", "message_diff",
]


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def schema_name_for(cls: type) -> str:
    """``harvest.<stage>.<Class>``, the stage being the room (``harvest.<stage>...``) that owns the type.

    A public interface: recordings name their schemas so, and a rename would orphan every recording.
    """
    parts = cls.__module__.split(".")
    stage = parts[1] if parts[0] == "harvest" and len(parts) > 1 else parts[0]
    return f"harvest.{stage}.{cls.__name__}"


Codec = ProtobufCodec   # the one wire format of the stack (Zenoh payloads and MCAP messages)


_BY_TYPE: dict[type, Codec] = {}
_BY_NAME: dict[str, Codec] = {}


def register(cls: type) -> Codec:
    """Register a message dataclass (idempotent) and return its codec. Raises TypeError if not encodable."""
    existing = _BY_TYPE.get(cls)
    if existing is not None:
        return existing
    codec = ProtobufCodec(cls, schema_name_for)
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


_LEGACY: dict[str, JsonCodec] = {}


def legacy_codec_for(schema_name: str) -> JsonCodec:
    """The pre-1.0 JSON codec of a registered schema, for recordings written before the protobuf codec."""
    codec = _LEGACY.get(schema_name)
    if codec is None:
        codec = _LEGACY[schema_name] = JsonCodec(codec_for(schema_name).type, schema_name)
    return codec


def codec_for_channel(schema_name: str, message_encoding: str, schema_encoding: str) -> ProtobufCodec | JsonCodec:
    """The decoder of a recorded channel: protobuf (current) or the legacy JSON; UnknownSchema otherwise."""
    if message_encoding == MESSAGE_ENCODING and schema_encoding == SCHEMA_ENCODING:
        return codec_for(schema_name)
    if message_encoding == json_codec.MESSAGE_ENCODING and schema_encoding == json_codec.SCHEMA_ENCODING:
        return legacy_codec_for(schema_name)
    raise UnknownSchema(schema_name, "", f"encoding {message_encoding}/{schema_encoding} is neither "
                                         f"{MESSAGE_ENCODING}/{SCHEMA_ENCODING} nor the legacy "
                                         f"{json_codec.MESSAGE_ENCODING}/{json_codec.SCHEMA_ENCODING}")


def registered_types() -> tuple[type, ...]:
    """Every registered message type, in registration order."""
    return tuple(_BY_TYPE)


def message_diff(a: Any, b: Any, path: str = "", *, rtol: float = 0.0) -> str | None:
    """None if ``a`` and ``b`` are equal field by field (arrays: same dtype, shape and values), else where not.

    Dataclass ``==`` cannot compare ndarray fields, so replay checks and tests use this. ``rtol``: finite
    floats may differ by ``rtol`` times the largest magnitude in their array (or of the two scalars), or by
    ``MIN_TOLERANCE_ULPS`` units in the last place of their type if that is more (float32: about 5e-7 of
    that magnitude); 0 = exactly equal.
    """
    where = path or type(a).__name__
    if type(a) is not type(b):
        return f"{where}: type {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, np.ndarray):
        if a.dtype != b.dtype:
            return f"{where}: dtype {a.dtype} != {b.dtype}"
        if a.shape != b.shape:
            return f"{where}: shape {a.shape} != {b.shape}"
        if a.dtype.kind in "fc" and rtol and not np.array_equal(a, b, equal_nan=True):
            return None if _within(a, b, rtol) else f"{where}: values differ"
        if not np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"):
            return f"{where}: values differ"
        return None
    if dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            diff = message_diff(getattr(a, f.name), getattr(b, f.name), _join(path, f.name), rtol=rtol)
            if diff:
                return diff
        return None
    if isinstance(a, (tuple, list)):
        if len(a) != len(b):
            return f"{where}: length {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            diff = message_diff(x, y, f"{path}[{i}]", rtol=rtol)
            if diff:
                return diff
        return None
    if isinstance(a, (float, np.floating)) and rtol and a != b and np.isfinite(a) and np.isfinite(b):
        # (a NaN or an infinity is compared exactly, as without rtol)
        return None if _within(np.array([a]), np.array([b]), rtol) else f"{where}: {a!r} != {b!r}"
    return None if a == b else f"{where}: {a!r} != {b!r}"


#: The least tolerance ``message_diff`` gives a float type asked for one: this many of its units in the last place.
MIN_TOLERANCE_ULPS = 4


def _within(a: np.ndarray, b: np.ndarray, rtol: float) -> bool:
    """Every pair within ``rtol`` of the largest magnitude in either array (at least ``MIN_TOLERANCE_ULPS`` of
    the type's epsilon); NaN only with NaN."""
    if a.dtype.kind == "c":
        return _within(a.real, b.real, rtol) and _within(a.imag, b.imag, rtol)
    nan_a, nan_b = np.isnan(a), np.isnan(b)
    if not np.array_equal(nan_a, nan_b):
        return False
    eps = float(np.finfo(a.dtype).eps)
    a, b = a[~nan_a].astype(np.float64), b[~nan_b].astype(np.float64)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        return bool(np.array_equal(a, b))
    scale = max(float(np.max(np.abs(a), initial=0.0)), float(np.max(np.abs(b), initial=0.0)))
    tolerance = max(rtol, MIN_TOLERANCE_ULPS * eps)
    return bool(np.all(np.abs(a - b) <= tolerance * scale))


MESSAGE_TYPES: tuple[type, ...] = (
    perception_types.CameraModel,
    perception_types.CaptureRequest,
    perception_types.CaptureReply,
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
    core_types.RecorderStatus,
)
for _cls in MESSAGE_TYPES:
    register(_cls)
del _cls
