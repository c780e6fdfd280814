"""The clocks a servo loop runs on: the wall clock (every node, every robot), or a virtual clock that runs
faster than real time, for in-process tests only.

A loop asks ``now()`` (monotonic seconds) and ``sleep_until(t)``; message stamps come from ``time_ns()``.
"""
from __future__ import annotations

import time
from typing import Protocol

__all__ = ["Clock", "WallClock", "ScaledClock"]


class Clock(Protocol):
    def now(self) -> float:
        """Monotonic seconds."""
        ...

    def sleep_until(self, t: float) -> None:
        """Return once ``now() >= t`` (at once if it already is)."""
        ...

    def time_ns(self) -> int:
        """Wall-clock nanoseconds for message stamps."""
        ...


class WallClock:
    """Real time: ``time.monotonic`` and ``time.sleep``."""

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        dt = t - time.monotonic()
        if dt > 0:
            time.sleep(dt)

    def time_ns(self) -> int:
        return time.time_ns()


class ScaledClock:
    """Virtual time running ``speed`` times faster than the wall clock (tests only: a servo loop on it
    covers an 8 s motion in 1 s of wall time). Message stamps stay wall-clock time: every other process
    (and every staleness check) lives on the wall."""

    def __init__(self, speed: float = 8.0):
        if not speed >= 1.0:
            raise ValueError(f"ScaledClock.speed: must be >= 1, got {speed}")
        self.speed = float(speed)
        self._wall0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._wall0) * self.speed

    def sleep_until(self, t: float) -> None:
        dt = (t - self.now()) / self.speed
        if dt > 0:
            time.sleep(dt)

    def time_ns(self) -> int:
        return time.time_ns()
