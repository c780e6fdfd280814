"""Codec registry: every message type round-trips exactly; bad payloads raise typed errors naming the field."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from harvest.bridge import codec
from harvest.bridge.codec import CodecError, UnknownSchema, message_diff
from harvest.core.header import Header, InvalidMessage
from harvest.perception.types import LabelledCloud, RgbdFrame

from message_examples import BUILDERS, example, labelled_cloud, rgbd_frame

ALL_TYPES = codec.registered_types()


def test_every_registered_type_has_an_example_and_vice_versa():
    assert set(ALL_TYPES) == set(BUILDERS)
    assert len(ALL_TYPES) == 17


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.__name__)
def test_round_trip_is_exact(cls):
    msg = example(cls, seed=1)
    c = codec.codec_for(cls)
    data = codec.encode(msg)
    assert isinstance(data, bytes)
    json.loads(data)  # plain JSON, readable by any MCAP tool
    back = codec.decode(c.schema_name, data)
    assert type(back) is cls
    assert message_diff(msg, back) is None
    assert c is codec.codec_for(c.schema_name)
    assert c.schema_name == f"{cls.__module__.removesuffix('.types')}.{cls.__name__}"  # harvest.<stage>.<Class>


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.__name__)
def test_json_schema_describes_every_field(cls):
    c = codec.codec_for(cls)
    schema = json.loads(c.schema_data)
    names = [f.name for f in dataclasses.fields(cls)]
    assert schema["type"] == "object" and schema["title"] == c.schema_name
    assert list(schema["properties"]) == names and schema["required"] == names
    assert schema["additionalProperties"] is False
    assert c.message_encoding == "json" and c.schema_encoding == "jsonschema"


def test_arrays_keep_dtype_and_layout_independent():
    cloud = labelled_cloud(np.random.default_rng(2), n=7)
    fortran = LabelledCloud(cloud.header, np.asfortranarray(cloud.points), cloud.colours, cloud.labels,
                            cloud.instances, cloud.sensor_origin)
    back = codec.decode("harvest.perception.LabelledCloud", codec.encode(fortran))
    assert message_diff(fortran, back) is None
    assert back.points.dtype == np.float32 and back.instances.dtype == np.int32
    obj = json.loads(codec.encode(fortran))
    assert obj["points"]["dtype"] == "float32" and obj["points"]["shape"] == [7, 3]


def test_full_size_frame_round_trip():
    frame = rgbd_frame(np.random.default_rng(3), 640, 480)
    assert message_diff(frame, codec.decode("harvest.perception.RgbdFrame", codec.encode(frame))) is None


def test_strings_with_nul_and_unicode_survive():
    frame = rgbd_frame(np.random.default_rng(4))
    odd = dataclasses.replace(frame, header=Header(5, "cam\x00era \u00e9"))
    assert message_diff(odd, codec.decode("harvest.perception.RgbdFrame", codec.encode(odd))) is None


def test_empty_arrays_round_trip():
    cloud = labelled_cloud(np.random.default_rng(5), n=0)
    back = codec.decode("harvest.perception.LabelledCloud", codec.encode(cloud))
    assert back.points.shape == (0, 3) and message_diff(cloud, back) is None


# ---- bad payloads -------------------------------------------------------------------------------

def _frame_obj() -> dict:
    return json.loads(codec.encode(rgbd_frame(np.random.default_rng(6))))


def _decode_frame(obj) -> RgbdFrame:
    return codec.decode("harvest.perception.RgbdFrame", json.dumps(obj).encode())


def test_wrong_shape_raises_invalid_message_naming_the_field():
    obj = _frame_obj()
    obj["depth"]["shape"] = [obj["depth"]["shape"][1], obj["depth"]["shape"][0]]  # same bytes, transposed
    with pytest.raises(InvalidMessage) as info:
        _decode_frame(obj)
    assert info.value.field == "depth" and "shape" in info.value.problem


def test_wrong_dtype_raises_typed_error():
    obj = _frame_obj()
    obj["depth"]["dtype"] = "int32"  # same byte count, wrong type
    with pytest.raises(InvalidMessage) as info:
        _decode_frame(obj)
    assert info.value.field == "depth" and "dtype" in info.value.problem


def test_missing_field_raises_codec_error_naming_schema_and_field():
    obj = _frame_obj()
    del obj["camera"]["fx"]
    with pytest.raises(CodecError) as info:
        _decode_frame(obj)
    assert info.value.schema == "harvest.perception.RgbdFrame" and info.value.field == "camera.fx"


@pytest.mark.parametrize("mutate, field", [
    (lambda o: o.__setitem__("extra", 1), "extra"),
    (lambda o: o["depth"].__setitem__("data", o["depth"]["data"][:-8]), "depth.data"),
    (lambda o: o["depth"].__setitem__("data", "!!!" + o["depth"]["data"][3:]), "depth.data"),
    (lambda o: o["colour"].__setitem__("dtype", "object"), "colour.dtype"),
    (lambda o: o["colour"].__setitem__("dtype", "not-a-dtype"), "colour.dtype"),
    (lambda o: o["colour"].__setitem__("shape", [-1, 3]), "colour.shape"),
    (lambda o: o["header"].__setitem__("stamp_ns", "12"), "header.stamp_ns"),
    (lambda o: o["header"].__setitem__("stamp_ns", 1.5), "header.stamp_ns"),
    (lambda o: o["camera"].__setitem__("width", True), "camera.width"),
    (lambda o: o.__setitem__("colour", [1, 2, 3]), "colour"),
])
def test_corrupted_payloads_raise_codec_error(mutate, field):
    obj = _frame_obj()
    mutate(obj)
    with pytest.raises(CodecError) as info:
        _decode_frame(obj)
    assert info.value.field == field
    assert info.value.schema in str(info.value)


def test_bad_enum_value_and_bad_bytes():
    obj = json.loads(codec.encode(example(codec.planning_types.PlanResult)))
    obj["status"] = "exploded"
    with pytest.raises(CodecError, match="status"):
        codec.decode("harvest.planning.PlanResult", json.dumps(obj).encode())
    om = json.loads(codec.encode(example(codec.mapping_types.ObstacleMap)))
    om["octree_bt"] = "not base64!"
    with pytest.raises(CodecError, match="octree_bt"):
        codec.decode("harvest.mapping.ObstacleMap", json.dumps(om).encode())
    om = json.loads(codec.encode(example(codec.mapping_types.ObstacleMap)))
    om["stems"][0]["label"] = 1  # FRUIT: a valid Label but not a stem -> the dataclass refuses
    with pytest.raises(InvalidMessage):
        codec.decode("harvest.mapping.ObstacleMap", json.dumps(om).encode())


def test_not_json_and_unknown_schema():
    with pytest.raises(CodecError, match="not JSON"):
        codec.decode("harvest.perception.RgbdFrame", b"\xff\x00garbage")
    with pytest.raises(UnknownSchema):
        codec.decode("harvest.nowhere.Thing", b"{}")
    with pytest.raises(UnknownSchema):
        codec.encode(Header(1, "world"))  # nested only, not a topic message
    with pytest.raises(CodecError, match="must be RgbdFrame"):
        codec.codec_for(RgbdFrame).encode(example(LabelledCloud))
