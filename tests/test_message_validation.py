"""Every stage message rejects bad input on construction with InvalidMessage naming the field."""
import dataclasses

import numpy as np
import pytest

from harvest.bridge.codec import registered_types
from harvest.core.header import Header, InvalidMessage

from message_examples import example


def _array_fields(msg):
    return [f.name for f in dataclasses.fields(msg) if isinstance(getattr(msg, f.name), np.ndarray)]


def _typed_fields(msg):
    """Fields holding a nested message (Header, CameraModel, JointTrajectory, ...)."""
    return [f.name for f in dataclasses.fields(msg) if dataclasses.is_dataclass(getattr(msg, f.name))]


TYPES = registered_types()
ARRAY_CASES = [(cls, name) for cls in TYPES for name in _array_fields(example(cls))]
NESTED_CASES = [(cls, name) for cls in TYPES for name in _typed_fields(example(cls))]


def _case_id(case):
    return f"{case[0].__name__}.{case[1]}" if isinstance(case, tuple) else str(case)


def test_every_type_is_covered_by_some_case():
    covered = {cls for cls, _ in ARRAY_CASES + NESTED_CASES}
    assert covered == set(TYPES)


@pytest.mark.parametrize("case", ARRAY_CASES, ids=_case_id)
def test_wrong_dtype_is_rejected_naming_the_field(case):
    cls, name = case
    msg = example(cls)
    bad = np.asarray(getattr(msg, name)).astype(np.complex64)
    with pytest.raises(InvalidMessage, match=rf"{cls.__name__}\.{name}: dtype"):
        dataclasses.replace(msg, **{name: bad})


@pytest.mark.parametrize("case", ARRAY_CASES, ids=_case_id)
def test_wrong_shape_is_rejected_naming_the_field(case):
    cls, name = case
    msg = example(cls)
    value = np.asarray(getattr(msg, name))
    bad = value.reshape(-1)[:, None, None] if value.size else np.zeros((1, 1, 1, 1), value.dtype)
    with pytest.raises(InvalidMessage, match=rf"{cls.__name__}\.{name}"):
        dataclasses.replace(msg, **{name: bad})


@pytest.mark.parametrize("case", [c for c in ARRAY_CASES if getattr(example(c[0]), c[1]).dtype.kind == "f"
                                  and getattr(example(c[0]), c[1]).size], ids=_case_id)
def test_non_finite_floats_are_rejected(case):
    cls, name = case
    msg = example(cls)
    bad = np.array(getattr(msg, name), copy=True)
    bad.reshape(-1)[0] = np.nan
    with pytest.raises(InvalidMessage, match=rf"{name}: .*non-finite"):
        dataclasses.replace(msg, **{name: bad})


@pytest.mark.parametrize("case", NESTED_CASES, ids=_case_id)
def test_nested_message_of_the_wrong_type_is_rejected(case):
    cls, name = case
    msg = example(cls)
    with pytest.raises(InvalidMessage, match=rf"{cls.__name__}\.{name}"):
        dataclasses.replace(msg, **{name: "not a message"})


def test_header_rules():
    with pytest.raises(InvalidMessage, match="Header.stamp_ns"):
        Header(1.5, "world")
    with pytest.raises(InvalidMessage, match="Header.stamp_ns"):
        Header(-1, "world")
    with pytest.raises(InvalidMessage, match="Header.frame_id"):
        Header(0, "")


def test_messages_are_frozen_and_arrays_read_only():
    msg = example(registered_types()[0])
    with pytest.raises(dataclasses.FrozenInstanceError):
        msg.header = Header(0, "x")
    arr = getattr(msg, _array_fields(msg)[0])
    with pytest.raises(ValueError):
        arr.reshape(-1)[0] = 0


def test_joint_names_checked_again_after_a_valid_set_is_remembered():
    from harvest.control.types import JointState

    head = Header(1, "base")
    first = JointState(head, ("shoulder", "elbow"), np.zeros(2), np.zeros(2))
    again = JointState(head, ["shoulder", "elbow"], np.ones(2), np.ones(2))   # a list, equal to the cached set
    assert again.joint_names == ("shoulder", "elbow") and type(again.joint_names) is tuple
    assert again.joint_names is first.joint_names       # the remembered tuple, shared
    for bad in (("shoulder", "shoulder"), ("shoulder", ""), ("shoulder", 3), ("shoulder", ["elbow"]), ()):
        with pytest.raises(InvalidMessage, match="joint_names"):
            JointState(head, bad, np.zeros(len(bad)), np.zeros(len(bad)))


@pytest.mark.parametrize("shape", [(1,), (37,), (64,), (65,), (3, 4), (2000,)])
def test_finite_check_finds_every_nan_and_inf_whatever_the_size(shape):
    from harvest.core.header import _all_finite

    rng = np.random.default_rng(sum(shape))
    for dtype in (np.float64, np.float32):
        clean = rng.normal(scale=1e30, size=shape).astype(dtype)
        assert _all_finite(clean)
        for bad in (np.nan, np.inf, -np.inf):
            v = clean.copy()
            v.flat[rng.integers(v.size)] = bad
            assert not _all_finite(v)
