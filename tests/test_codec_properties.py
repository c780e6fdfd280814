"""Property tests (hypothesis) of the codec and the message validators.

Round trips hold for any valid message; any payload at all either decodes into a fully valid message or
raises one of the codec's typed errors (``DECODE_ERRORS``), never anything else; and a non-finite value
anywhere in a float array is refused naming its field.
"""
import dataclasses

import hypothesis
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harvest.bridge import codec
from harvest.bridge.codec import DECODE_ERRORS, message_diff, registered_types
from harvest.core.header import Header, InvalidMessage

from message_examples import BUILDERS, example, mutate, nested, varint

TYPES = registered_types()
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

stamps = st.integers(0, 2**63 - 1)
frame_ids = st.text(min_size=1, max_size=20)
seeds = st.integers(0, 2**32 - 1)


def _with_header(msg, stamp_ns: int, frame_id: str):
    return dataclasses.replace(msg, header=Header(stamp_ns, frame_id))


@SETTINGS
@given(cls=st.sampled_from(TYPES), seed=seeds, stamp_ns=stamps, frame_id=frame_ids)
def test_every_valid_message_round_trips_exactly(cls, seed, stamp_ns, frame_id):
    msg = _with_header(BUILDERS[cls](np.random.default_rng(seed)), stamp_ns, frame_id)
    back = codec.decode(codec.codec_for(cls).schema_name, codec.encode(msg))
    assert message_diff(msg, back) is None


@SETTINGS
@given(cls=st.sampled_from(TYPES), seed=seeds)
def test_the_fast_builder_gives_what_the_full_converter_gives(cls, seed):
    """The fast builders (generated per type, or closure per field) and the path-naming full converter agree."""
    c = codec.codec_for(cls)
    msg = BUILDERS[cls](np.random.default_rng(seed))
    parsed = c.message_class()
    parsed.ParseFromString(codec.encode(msg))
    assert message_diff(c._struct.build_fast(parsed), c._struct.build(parsed, "")) is None


@SETTINGS
@given(cls=st.sampled_from(TYPES), data=st.binary(max_size=200))
def test_arbitrary_bytes_decode_or_raise_a_typed_error(cls, data):
    try:
        codec.decode(codec.codec_for(cls).schema_name, data)
    except DECODE_ERRORS:
        pass


@SETTINGS
@given(cls=st.sampled_from(TYPES), seed=seeds, edits=st.lists(
    st.tuples(st.integers(0, 10**9), st.integers(0, 255), st.sampled_from(["flip", "cut", "insert"])),
    min_size=1, max_size=4))
def test_an_almost_right_payload_decodes_valid_or_raises_typed(cls, seed, edits):
    """A payload with a few bytes flipped, cut or inserted never yields a half-valid message."""
    name = codec.codec_for(cls).schema_name
    data = mutate(codec.encode(BUILDERS[cls](np.random.default_rng(seed))), edits)
    try:
        msg = codec.decode(name, data)
    except DECODE_ERRORS:
        return
    # Whatever decoded is a complete, valid message of the type: it re-encodes and decodes to the same thing.
    assert type(msg) is cls
    assert message_diff(msg, codec.decode(name, codec.encode(msg))) is None


@pytest.mark.parametrize("payload", [nested(100_000)[:200_000],
                                     nested(5_000),
                                     bytes([(15 << 3) | 3]) * 100_000,                 # 100k open groups
                                     bytes([(1 << 3) | 0]) + b"\xff" * 20,             # an over-long varint
                                     bytes([(3 << 3) | 2]) + varint(2**62) + b"x",     # a length beyond the data
                                     bytes([(1 << 3) | 0]) + varint(2**64 - 1)],      # major = 2^64 - 1
                         ids=["deep nesting cut", "deep nesting", "open groups", "long varint", "huge length",
                              "huge major"])
def test_hostile_payloads_are_typed_errors(payload):
    with pytest.raises(DECODE_ERRORS):
        codec.decode("harvest.control.ControllerCancel", payload)


FLOAT_FIELDS = [(cls, f.name) for cls in TYPES for f in dataclasses.fields(cls)
                if isinstance(getattr(example(cls), f.name), np.ndarray)
                and getattr(example(cls), f.name).dtype.kind == "f" and getattr(example(cls), f.name).size]


@SETTINGS
@given(case=st.sampled_from(FLOAT_FIELDS), where=st.integers(0, 10**6),
       bad=st.sampled_from([np.nan, np.inf, -np.inf]))
def test_a_non_finite_value_anywhere_is_refused_naming_the_field(case, where, bad):
    cls, name = case
    msg = example(cls)
    arr = np.array(getattr(msg, name), copy=True)
    arr.reshape(-1)[where % arr.size] = bad
    with pytest.raises(InvalidMessage) as info:
        dataclasses.replace(msg, **{name: arr})
    assert info.value.field == name and "non-finite" in info.value.problem


@SETTINGS
@given(stamp_ns=st.integers(-(2**70), 2**70), frame_id=st.text(max_size=5))
@hypothesis.example(stamp_ns=2**63, frame_id="world")          # the first stamp beyond int64
@hypothesis.example(stamp_ns=2**63 - 1, frame_id="world")      # the last int64 stamp
@hypothesis.example(stamp_ns=-1, frame_id="world")
def test_header_accepts_exactly_non_negative_int64_stamps_and_named_frames(stamp_ns, frame_id):
    valid = 0 <= stamp_ns < 2**63 and frame_id != ""
    if valid:
        assert Header(stamp_ns, frame_id).stamp_ns == stamp_ns
    else:
        with pytest.raises(InvalidMessage, match="Header"):
            Header(stamp_ns, frame_id)
