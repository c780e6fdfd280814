"""Counting the configurations a planner checks, for any collision checker (issue #13: "collision checks
counted" for every planner alike).

Both concrete checkers keep an ``n_checks`` counter (one per configuration, batched or not); a checker
without one is wrapped in :class:`CountingChecker`, which counts the same way and keeps the inner
checker's batching behaviour (see :func:`batches_natively`), so wrapping changes no path.
"""
from __future__ import annotations

import numpy as np

from harvest.planning.collision import CollisionChecker, CollisionReport

__all__ = ["batches_natively", "CountingChecker", "counted", "check_count"]


def batches_natively(checker: CollisionChecker) -> bool:
    """True when ``checker.check_batch`` is cheaper per configuration than ``is_free`` in a loop (it
    overrides the base class's loop); a wrapper answers for the checker it wraps."""
    native = getattr(checker, "native_batch", None)
    if native is not None:
        return bool(native)
    return type(checker).check_batch is not CollisionChecker.check_batch


class CountingChecker(CollisionChecker):
    """``inner`` with an ``n_checks`` counter of the configurations checked (``is_free``, ``check``, each
    row of ``check_batch``); segments and paths go through the base class, so they are counted too."""

    def __init__(self, inner: CollisionChecker):
        if not isinstance(inner, CollisionChecker):
            raise TypeError(f"CountingChecker.inner: a CollisionChecker, got {type(inner).__name__}")
        self.inner = inner
        self.native_batch = batches_natively(inner)
        self.n_checks = 0

    @property
    def rail_position(self) -> float:       # type: ignore[override]
        return float(getattr(self.inner, "rail_position", 0.0))

    def is_free(self, q: np.ndarray) -> bool:
        self.n_checks += 1
        return self.inner.is_free(q)

    def check(self, q: np.ndarray) -> CollisionReport:
        self.n_checks += 1
        return self.inner.check(q)

    def check_batch(self, qs: np.ndarray) -> np.ndarray:
        qs = np.atleast_2d(np.asarray(qs, dtype=float))
        self.n_checks += len(qs)
        return self.inner.check_batch(qs)


def counted(checker: CollisionChecker) -> CollisionChecker:
    """``checker`` itself when it counts its checks (has ``n_checks``), else a :class:`CountingChecker`."""
    return checker if hasattr(checker, "n_checks") else CountingChecker(checker)


def check_count(checker: CollisionChecker) -> int:
    """The checker's running count of configurations checked (0 for a checker that does not count)."""
    return int(getattr(checker, "n_checks", 0))
