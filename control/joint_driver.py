"""The hardware interface a joint controller drives; implement it to run the stack on a real arm or rail.

The controller's servo loop calls, once per period (100 Hz by default, on the wall clock):

1. ``update(now_s)``: exchange with the hardware up to ``now_s`` (send the last setpoint, read the
   encoders; the simulation integrates its servos up to that time). Raises :class:`DriverFault` when the
   hardware reports one (over-current, limit switch, lost communication).
2. ``read()``: the measured (position, velocity).
3. ``write(position, velocity)``: the next position setpoint with its velocity feed-forward.

and, when it must:

* ``hold()``: hold the current position by the hardware's own means (position lock, brakes), e.g. when
  the controller stops running its loop in an orderly way;
* ``stop()``: the drive's own quick stop (its category-1 ramp to standstill, then hold), used when the
  controller cannot run its controlled stop (a driver fault, a close() that timed out).

A driver must also keep a **watchdog**: if no ``write`` arrives for ``watchdog_s``, it stops by itself
(as ``stop()``), so that a dead controller process cannot leave the arm moving. Units: rad or m, /s.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["DriverFault", "JointDriver"]


class DriverFault(RuntimeError):
    """The hardware reported a fault (over-current, limit switch, communication loss)."""


@runtime_checkable
class JointDriver(Protocol):
    joint_names: tuple[str, ...]
    period_s: float      # the servo period the hardware expects setpoints at (s)
    watchdog_s: float    # without a write for this long the hardware stops by itself (s)

    def update(self, now_s: float) -> None:
        """Exchange with the hardware up to ``now_s`` (monotonic s); raises DriverFault."""
        ...

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured (position, velocity), each (n,) float64."""
        ...

    def write(self, position: np.ndarray, velocity: np.ndarray) -> None:
        """Position setpoint with velocity feed-forward, each (n,) float64."""
        ...

    def hold(self) -> None:
        """Hold the current position by the hardware's own means."""
        ...

    def stop(self) -> None:
        """The drive's own quick stop to standstill, then hold."""
        ...
