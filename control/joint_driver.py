"""The hardware interface a joint controller drives: read state, write a setpoint, wait one cycle.

Real drivers (the arm's motor bus, the rail-lift PLC) and the simulated ones in ``sim`` implement it.
The driver owns the control clock: ``wait_cycle`` returns at the next control period, in wall time
for hardware, in simulated time for the simulation.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


class DriverFault(RuntimeError):
    """The hardware reported a fault (over-current, limit switch, communication loss)."""


@runtime_checkable
class JointDriver(Protocol):
    joint_names: tuple[str, ...]
    period_s: float

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured (position, velocity), each (n,) float64."""
        ...

    def write(self, position: np.ndarray, velocity: np.ndarray) -> None:
        """Position setpoint with velocity feed-forward, each (n,) float64."""
        ...

    def wait_cycle(self) -> None:
        """Block until the next control period; raises DriverFault if the hardware faulted."""
        ...

    def now_ns(self) -> int:
        """The driver's clock (ns) used to stamp states."""
        ...
