"""The header every stage message carries, the typed validation error, and array checks.

Lives in ``perception`` because it is the most upstream stage: every other stage may import it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Stamps are signed 64-bit nanoseconds on the wire and in MCAP (until the year 2262).
_STAMP_MAX_NS = 2**63 - 1
#: dtype -> np.dtype of check_array's ``dtype`` arguments (a handful of types).
_DTYPES: dict = {}


class InvalidMessage(ValueError):
    """A message failed validation; the text names the message type, the field and the problem."""

    def __init__(self, message_type: str, field: str, problem: str):
        self.message_type = message_type
        self.field = field
        self.problem = problem
        super().__init__(f"{message_type}.{field}: {problem}")


@dataclass(frozen=True, slots=True)
class Header:
    """Stamp in integer nanoseconds (wire and file convention) and the frame the data is expressed in."""

    stamp_ns: int
    frame_id: str

    def __post_init__(self):
        if isinstance(self.stamp_ns, bool) or not isinstance(self.stamp_ns, (int, np.integer)):
            raise InvalidMessage("Header", "stamp_ns", f"must be an integer of nanoseconds, got {type(self.stamp_ns).__name__}")
        if not 0 <= self.stamp_ns <= _STAMP_MAX_NS:
            raise InvalidMessage("Header", "stamp_ns", f"must be in [0, 2**63) ns, got {self.stamp_ns}")
        if not isinstance(self.frame_id, str) or not self.frame_id:
            raise InvalidMessage("Header", "frame_id", "must be a non-empty string")
        object.__setattr__(self, "stamp_ns", int(self.stamp_ns))

    @property
    def stamp_s(self) -> float:
        return self.stamp_ns * 1e-9


#: 1-D arrays up to this many elements (joint vectors) are checked for NaN/inf in Python, larger by isfinite.
_SMALL_CHECK_MAX_SIZE = 64


def _all_finite(value: np.ndarray) -> bool:
    """No NaN or inf in float ``value``. A joint vector's items checked one by one cost about a third less
    than isfinite's temporary array and reduction, which is faster from a few dozen items on."""
    if value.ndim == 1 and value.size <= _SMALL_CHECK_MAX_SIZE:
        return all(map(math.isfinite, value.tolist()))
    return bool(np.isfinite(value).all())


def check_array(
    owner: object,
    field: str,
    dtype: np.dtype | type,
    shape: tuple[int | None, ...],
    *,
    finite: bool = True,
) -> np.ndarray:
    """Check ``owner.field`` is an ndarray of ``dtype`` and ``shape`` (None = any length), all finite.

    The array is made read-only so a frozen message stays frozen. Raises InvalidMessage naming the field.
    Every received message runs this per array, so the common case is kept to a few C calls.
    """
    value = getattr(owner, field)
    if not isinstance(value, np.ndarray):
        raise InvalidMessage(type(owner).__name__, field, f"must be a numpy array, got {type(value).__name__}")
    want = _DTYPES.get(dtype)
    if want is None:
        want = np.dtype(dtype)
        if len(_DTYPES) < 64:
            _DTYPES[dtype] = want
    kind = value.dtype
    if kind != want:
        raise InvalidMessage(type(owner).__name__, field, f"dtype must be {want}, got {kind}")
    got = value.shape
    if got != shape and (len(got) != len(shape) or any(s is not None and s != v for s, v in zip(shape, got))):
        text = "×".join("N" if s is None else str(s) for s in shape)
        raise InvalidMessage(type(owner).__name__, field, f"shape must be ({text}), got {got}")
    if finite and kind.kind == "f" and not _all_finite(value):
        bad = int(np.count_nonzero(~np.isfinite(value)))
        if bad:   # (a float type wider than Python's can look non-finite as Python floats)
            raise InvalidMessage(type(owner).__name__, field, f"{bad} non-finite values (NaN or inf)")
    if value.flags.writeable:
        # A read-only view: cheap (no copy of images), and the frozen message cannot be edited through it.
        value = value.view()
        value.flags.writeable = False
        object.__setattr__(owner, field, value)
    return value


def check_pose(owner: object, field: str) -> np.ndarray:
    """Check ``owner.field`` is a 4×4 float64 homogeneous rigid transform."""
    pose = check_array(owner, field, np.float64, (4, 4))
    name = type(owner).__name__
    if not np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise InvalidMessage(name, field, "last row must be [0, 0, 0, 1]")
    rot = pose[:3, :3]
    with np.errstate(all="ignore"):   # absurd entries overflow to inf/nan, which fail the check below
        proper = np.allclose(rot.T @ rot, np.eye(3), atol=1e-6) and np.linalg.det(rot) >= 0
    if not proper:
        raise InvalidMessage(name, field, "rotation part is not a proper rotation matrix")
    return pose


def check_same_length(owner: object, *fields: str) -> int:
    """Check the named array fields have the same first dimension; return it."""
    lengths = {f: len(getattr(owner, f)) for f in fields}
    if len(set(lengths.values())) > 1:
        raise InvalidMessage(type(owner).__name__, fields[1], f"lengths differ: {lengths}")
    return next(iter(lengths.values()))


def check_finite_scalar(owner: object, field: str, *, minimum: float | None = None, positive: bool = False) -> float:
    """Check ``owner.field`` is a finite real number (optionally > 0 or >= minimum); store it as float."""
    name = type(owner).__name__
    value = getattr(owner, field)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InvalidMessage(name, field, f"must be a number, got {type(value).__name__}")
    value = float(value)
    if not np.isfinite(value):
        raise InvalidMessage(name, field, f"must be finite, got {value}")
    if positive and value <= 0:
        raise InvalidMessage(name, field, f"must be > 0, got {value}")
    if minimum is not None and value < minimum:
        raise InvalidMessage(name, field, f"must be >= {minimum}, got {value}")
    object.__setattr__(owner, field, value)
    return value


def check_type(owner: object, field: str, kind: type | tuple[type, ...]) -> object:
    value = getattr(owner, field)
    if not isinstance(value, kind):
        kinds = kind if isinstance(kind, tuple) else (kind,)
        raise InvalidMessage(type(owner).__name__, field,
                             f"must be {' or '.join(k.__name__ for k in kinds)}, got {type(value).__name__}")
    return value
