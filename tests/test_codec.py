"""Codec registry: every message type round-trips exactly; bad payloads raise typed errors naming the field;
schema versions are carried and an unknown major is refused; the legacy JSON format still decodes."""
from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
from google.protobuf import descriptor_pb2

from harvest.bridge import codec
from harvest.bridge.codec import CodecError, UnknownSchema, UnsupportedVersion, message_diff
from harvest.control.types import ControllerCancel
from harvest.core.header import Header, InvalidMessage
from harvest.perception.types import LabelledCloud, RgbdFrame

from message_examples import BUILDERS, example, labelled_cloud, rgbd_frame

ALL_TYPES = codec.registered_types()


def test_every_registered_type_has_an_example_and_vice_versa():
    assert set(ALL_TYPES) == set(BUILDERS)
    assert len(ALL_TYPES) == 20


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.__name__)
def test_round_trip_is_exact(cls):
    msg = example(cls, seed=1)
    c = codec.codec_for(cls)
    data = codec.encode(msg)
    assert isinstance(data, bytes)
    back = codec.decode(c.schema_name, data)
    assert type(back) is cls
    assert message_diff(msg, back) is None
    assert c is codec.codec_for(c.schema_name)
    assert c.schema_name == f"{cls.__module__.removesuffix('.types')}.{cls.__name__}"  # harvest.<stage>.<Class>


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.__name__)
def test_schema_is_a_self_contained_descriptor_set_with_a_version_and_every_field(cls):
    c = codec.codec_for(cls)
    assert c.message_encoding == "protobuf" and c.schema_encoding == "protobuf"
    fds = descriptor_pb2.FileDescriptorSet.FromString(c.schema_data)
    files = {f.name for f in fds.file}
    for f in fds.file:                                  # dependencies come first and are all present
        assert set(f.dependency) <= files
    top = fds.file[-1]
    assert f"{top.package}.{top.message_type[0].name}" == c.schema_name
    names = [f.name for f in top.message_type[0].field]
    assert names == ["schema_major", "schema_minor", *(f.name for f in dataclasses.fields(cls))]
    assert c.version == getattr(cls, "SCHEMA_VERSION", (1, 0)) and c.version[0] == 1


def test_arrays_keep_dtype_and_layout_independent():
    cloud = labelled_cloud(np.random.default_rng(2), n=7)
    fortran = LabelledCloud(cloud.header, np.asfortranarray(cloud.points), cloud.colours, cloud.labels,
                            cloud.instances, cloud.sensor_origin)
    c = codec.codec_for(LabelledCloud)
    data = c.encode(fortran)
    back = c.decode(data)
    assert message_diff(fortran, back) is None
    assert back.points.dtype == np.float32 and back.instances.dtype == np.int32
    pb = c.message_class.FromString(data)
    assert pb.points.dtype == "float32" and list(pb.points.shape) == [7, 3]
    # Raw little-endian bytes in C order, no text encoding.
    assert pb.points.data == np.ascontiguousarray(cloud.points, dtype="<f4").tobytes()


def test_full_size_frame_round_trip_costs_about_its_raw_bytes():
    frame = rgbd_frame(np.random.default_rng(3), 640, 480)
    data = codec.encode(frame)
    assert message_diff(frame, codec.decode("harvest.perception.RgbdFrame", data)) is None
    raw = frame.colour.nbytes + frame.depth.nbytes
    assert raw < len(data) < raw + 1024


def test_strings_with_nul_and_unicode_survive():
    frame = rgbd_frame(np.random.default_rng(4))
    odd = dataclasses.replace(frame, header=Header(5, "cam\x00era \u00e9"))
    assert message_diff(odd, codec.decode("harvest.perception.RgbdFrame", codec.encode(odd))) is None


def test_empty_arrays_round_trip():
    cloud = labelled_cloud(np.random.default_rng(5), n=0)
    back = codec.decode("harvest.perception.LabelledCloud", codec.encode(cloud))
    assert back.points.shape == (0, 3) and message_diff(cloud, back) is None


# ---- versions -----------------------------------------------------------------------------------

def _pb(cls, seed=6):
    c = codec.codec_for(cls)
    return c, c.message_class.FromString(c.encode(example(cls, seed=seed)))


def test_an_unknown_major_version_is_refused_naming_both_versions():
    c, pb = _pb(RgbdFrame)
    pb.schema_major = 2
    with pytest.raises(UnsupportedVersion, match=r"version 2\.0; this build reads 1\.x") as info:
        c.decode(pb.SerializeToString())
    assert info.value.schema == "harvest.perception.RgbdFrame"
    c, pb = _pb(RgbdFrame)
    pb.camera.schema_major = 3                  # a nested message of another major is refused too
    with pytest.raises(UnsupportedVersion) as info:
        c.decode(pb.SerializeToString())
    assert info.value.field == "camera"
    c, pb = _pb(ControllerCancel)
    pb.schema_major = 0                         # no version at all: not one of our messages
    with pytest.raises(UnsupportedVersion, match="carries no schema version"):
        c.decode(pb.SerializeToString())


def test_a_newer_minor_with_an_appended_field_still_decodes():
    c, pb = _pb(ControllerCancel)
    pb.schema_minor = 7
    extra = pb.SerializeToString() + bytes([(15 << 3) | 0, 1])   # field 15, varint 1: unknown to this build
    back = c.decode(extra)
    assert back.goal_id == pb.goal_id


# ---- bad payloads -------------------------------------------------------------------------------

def _decode_frame(pb) -> RgbdFrame:
    return codec.decode("harvest.perception.RgbdFrame", pb.SerializeToString())


def test_wrong_shape_raises_invalid_message_naming_the_field():
    _, pb = _pb(RgbdFrame)
    h, w = pb.depth.shape
    pb.depth.shape[:] = [w, h]  # same bytes, transposed
    with pytest.raises(InvalidMessage) as info:
        _decode_frame(pb)
    assert info.value.field == "depth" and "shape" in info.value.problem


def test_wrong_dtype_raises_typed_error():
    _, pb = _pb(RgbdFrame)
    pb.depth.dtype = "int32"  # same byte count, wrong type
    with pytest.raises(InvalidMessage) as info:
        _decode_frame(pb)
    assert info.value.field == "depth" and "dtype" in info.value.problem


@pytest.mark.parametrize("mutate, field", [
    (lambda pb: setattr(pb.depth, "data", pb.depth.data[:-8]), "depth.data"),
    (lambda pb: setattr(pb.colour, "dtype", "object"), "colour.dtype"),
    (lambda pb: setattr(pb.colour, "dtype", "not-a-dtype"), "colour.dtype"),
    (lambda pb: setattr(pb.colour, "dtype", ""), "colour.dtype"),               # absent
    (lambda pb: pb.colour.shape.extend([1] * 70), "colour.shape"),              # more dimensions than numpy has
    (lambda pb: pb.camera.ClearField("world_T_camera"), "camera.world_T_camera.dtype"),
    (lambda pb: setattr(pb.camera, "fx", float("nan")), "camera.fx"),
])
def test_corrupted_payloads_raise_codec_error(mutate, field):
    _, pb = _pb(RgbdFrame)
    mutate(pb)
    with pytest.raises(CodecError) as info:
        _decode_frame(pb)
    assert info.value.field == field
    assert info.value.schema in str(info.value)


def test_bad_enum_value_and_a_validator_refusal():
    c, pb = _pb(codec.planning_types.PlanResult)
    pb.status = "exploded"
    with pytest.raises(CodecError, match="status"):
        c.decode(pb.SerializeToString())
    c, pb = _pb(codec.mapping_types.ObstacleMap)
    pb.stems[0].label = 1  # FRUIT: a valid Label but not a stem -> the dataclass refuses
    with pytest.raises(InvalidMessage):
        c.decode(pb.SerializeToString())


def test_not_protobuf_and_unknown_schema():
    with pytest.raises(CodecError, match="is not a harvest.perception.RgbdFrame protobuf"):
        codec.decode("harvest.perception.RgbdFrame", b"\xff\x00garbage")
    with pytest.raises(UnknownSchema):
        codec.decode("harvest.nowhere.Thing", b"")
    with pytest.raises(UnknownSchema):
        codec.encode(Header(1, "world"))  # nested only, not a topic message
    with pytest.raises(CodecError, match="must be RgbdFrame"):
        codec.codec_for(RgbdFrame).encode(example(LabelledCloud))
    with pytest.raises(CodecError, match="UTF-8"):
        codec.encode(dataclasses.replace(example(ControllerCancel), goal_id="g\udc80"))


# ---- the legacy JSON format (recordings made before the protobuf codec) --------------------------

@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.__name__)
def test_legacy_json_still_round_trips(cls):
    legacy = codec.legacy_codec_for(codec.codec_for(cls).schema_name)
    assert legacy.message_encoding == "json" and legacy.schema_encoding == "jsonschema"
    msg = example(cls, seed=2)
    assert message_diff(msg, legacy.decode(legacy.encode(msg))) is None
    assert codec.codec_for_channel(legacy.schema_name, "json", "jsonschema") is legacy
    assert codec.codec_for_channel(legacy.schema_name, "protobuf", "protobuf") is codec.codec_for(cls)
    with pytest.raises(UnknownSchema, match="cdr/ros2msg"):
        codec.codec_for_channel(legacy.schema_name, "cdr", "ros2msg")


def test_large_arrays_are_spliced_past_the_serialiser_and_parse_to_the_same_message():
    """Clouds and images (arrays of 64 KiB and more) are written without protobuf's two extra copies; any
    protobuf reader sees the very message protobuf's own serialiser writes."""
    from harvest.bridge.protobuf_codec import SPLICE_MIN_BYTES

    rng = np.random.default_rng(5)
    n = 40_000
    cloud = LabelledCloud(Header(7, "world"), rng.normal(size=(n, 3)).astype(np.float32),
                          rng.integers(0, 255, (n, 3), dtype=np.uint8), rng.integers(0, 5, n, dtype=np.uint8),
                          rng.integers(-1, 9, n).astype(np.int32), np.zeros(3))
    assert cloud.points.nbytes >= SPLICE_MIN_BYTES
    frame = example(RgbdFrame)
    big_frame = dataclasses.replace(
        frame, camera=dataclasses.replace(frame.camera, width=320, height=240),
        colour=rng.integers(0, 255, (240, 320, 3), dtype=np.uint8), depth=rng.uniform(0, 2, (240, 320)).astype(np.float32))
    for msg in (cloud, big_frame):
        c = codec.codec_for(type(msg))
        spliced, plain = c.encode(msg), c.encode(msg, splice=False)
        assert c.message_class.FromString(spliced) == c.message_class.FromString(plain)
        assert message_diff(c.decode(spliced), msg) is None
    with pytest.raises(CodecError, match="points"):
        codec.codec_for(LabelledCloud).encode(_with_object_points(cloud))


def _with_object_points(cloud):
    """The cloud with its points swapped for an object array behind the validator's back."""
    bad = copy.copy(cloud)
    object.__setattr__(bad, "points", np.empty((len(cloud), 3), dtype=object))
    return bad


def test_a_payload_of_an_older_minor_version_decodes_with_the_appended_fields_defaults():
    """LabelledCloud 1.1 appended ``free_beam_ends`` and 1.2 ``pixels``, ObstacleMap 1.1 ``cells``: a 1.0
    payload, which has none of them, still decodes, with their defaults (empty)."""
    from harvest.mapping.types import ObstacleMap
    cloud = example(LabelledCloud)
    assert cloud.has_pixels
    c = codec.codec_for(LabelledCloud)
    message = c.message_class.FromString(c.encode(cloud))
    message.ClearField("free_beam_ends")
    message.ClearField("pixels")
    message.schema_minor = 0
    old = c.decode(message.SerializeToString())
    assert old.free_beam_ends.shape == (0, 3) and np.array_equal(old.points, cloud.points)
    assert old.pixels.shape == (0, 2) and old.pixels.dtype == np.uint16 and not old.has_pixels
    omap = example(ObstacleMap)
    m = codec.codec_for(ObstacleMap)
    message = m.message_class.FromString(m.encode(omap))
    message.ClearField("cells")
    message.schema_minor = 0
    assert len(m.decode(message.SerializeToString()).cells) == 0


def test_message_diff_allows_last_bit_rounding_only_when_asked_and_only_that_much():
    cloud = labelled_cloud(np.random.default_rng(3))
    points = cloud.points.copy()
    points[5, 1] = np.nextafter(points[5, 1], np.float32(np.inf))          # one unit in the last place (float32)
    nudged = dataclasses.replace(cloud, points=points)
    assert message_diff(cloud, nudged) == "points: values differ"          # exact by default
    assert message_diff(cloud, nudged, rtol=1e-9) is None
    points = cloud.points.copy()
    points[5, 1] += np.float32(1e-4)                                          # a tenth of a millimetre
    assert message_diff(cloud, dataclasses.replace(cloud, points=points), rtol=1e-9) == "points: values differ"
    # Float fields of nested messages and list items too; strings stay exact.
    frame = rgbd_frame(np.random.default_rng(4))
    nudged = dataclasses.replace(frame, camera=dataclasses.replace(frame.camera, fx=float(np.nextafter(frame.camera.fx, 1e9))))
    assert message_diff(frame, nudged) == "camera.fx: " + f"{frame.camera.fx!r} != {nudged.camera.fx!r}"
    assert message_diff(frame, nudged, rtol=1e-9) is None
    assert message_diff([1.0, 2.0], [1.0, 2.0 + 1e-8], rtol=1e-9) == "[1]: 2.0 != 2.00000001"
    assert message_diff([1.0, 2.0], [1.0, float(np.nextafter(2.0, 3.0))], rtol=1e-9) is None
    header = Header(5, "world")
    assert message_diff(ControllerCancel(header, "g", "a"), ControllerCancel(header, "g", "b"), rtol=1e-9) is not None
    # NaN and infinities as without rtol: scalars exactly (NaN is never equal), arrays NaN with NaN only.
    for x, y in ((float("nan"), float("nan")), (float("inf"), 1e308), (np.float32(np.nan), np.float32(np.nan))):
        assert message_diff(x, y) is not None and message_diff(x, y, rtol=1e-9) is not None
    assert message_diff(float("inf"), float("inf"), rtol=1e-9) is None
    assert message_diff(np.float32(1.0), np.float32(np.nextafter(np.float32(1.0), np.float32(2.0))), rtol=1e-9) is None
    assert message_diff(np.array([np.nan, 1.0]), np.array([np.nan, 1.0]), rtol=1e-9) is None
    assert message_diff(np.array([np.nan, 1.0]), np.array([1.0, np.nan]), rtol=1e-9) == "ndarray: values differ"
