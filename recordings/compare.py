"""Comparing stage messages across runs: equal field by field once wall-clock measurements are set aside."""
from __future__ import annotations

import dataclasses
from typing import Any

from harvest.bridge.codec import message_diff
from harvest.core.header import Header

#: How far apart two runs' floats may be, relative to the largest magnitude in their array, and still count
#: as the same result. A rebuilt environment or another CPU rounds some operations differently in the last
#: bits (seen here after a numpy/OpenBLAS upgrade: a fitted stem's end point moved by 1e-16 m, a fruit's
#: width by 1e-15 m, 75 units in its last place); that is not a different result. A nanometre per metre is
#: far below anything a decision turns on, and a different decision changes counts, shapes or far more.
#: float32 fields get at least 4 units in their last place (``message_diff``): about 0.5 µm per metre.
REPLAY_FLOAT_RTOL = 1e-9

#: Fields that hold wall-clock measurements, not stage results (a planner's time varies run to run).
TIMING_FIELDS = frozenset({"planning_time_s", "solve_time_s", "smoothing_time_s", "check_time_s"})


def without_times(msg: Any) -> Any:
    """The message with every header stamp and wall-clock field zeroed, so that two runs compare."""
    if isinstance(msg, Header):
        return Header(0, msg.frame_id)
    if isinstance(msg, tuple):
        return tuple(without_times(m) for m in msg)
    if dataclasses.is_dataclass(msg) and not isinstance(msg, type):
        return dataclasses.replace(msg, **{f.name: 0.0 if f.name in TIMING_FIELDS else without_times(getattr(msg, f.name))
                                           for f in dataclasses.fields(msg) if f.init})
    return msg


def stage_diff(expected: Any, actual: Any) -> str | None:
    """None when the two messages are equal apart from stamps and timings (floats to ``REPLAY_FLOAT_RTOL``),
    else the first differing field."""
    return message_diff(without_times(expected), without_times(actual), rtol=REPLAY_FLOAT_RTOL)
