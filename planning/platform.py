"""The platform the arm rides on: its axes, their limits, and where it puts the arm base.

CROPS (Bac 2015 §2.1) rides a trolley on the greenhouse heating pipes: one rail axis along the row; its
lift is the arm's own prismatic joint 1. Chen 2023 §3.1's tomato robot stands on a rail-lifting chassis
that also lifts the whole arm: rail and lift axes. The paper gives neither's limits; ours are ASSUMPTIONS
for a 10 m row. Shared by the planner (the goal search's robot positions), the deployment pipeline and
the simulated robot, so none needs another's module for it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["PlatformAxis", "PlatformConfig", "world_T_base"]


@dataclass(frozen=True, slots=True)
class PlatformAxis:
    """One prismatic platform axis (m, m/s, m/s²)."""

    name: str
    lower_m: float
    upper_m: float
    velocity_m_s: float
    acceleration_m_s2: float
    initial_m: float = 0.0

    def __post_init__(self):
        if not self.lower_m < self.upper_m:
            raise ValueError(f"PlatformAxis {self.name}: lower_m must be below upper_m")
        if not (self.velocity_m_s > 0 and self.acceleration_m_s2 > 0):
            raise ValueError(f"PlatformAxis {self.name}: velocity and acceleration must be > 0")
        if not self.lower_m <= self.initial_m <= self.upper_m:
            raise ValueError(f"PlatformAxis {self.name}: initial_m {self.initial_m} outside its limits")


#: ASSUMPTION: the heating-pipe rail of a 10 m row section, at walking pace.
RAIL_AXIS = PlatformAxis("rail", -2.0, 10.0, 0.3, 0.5)
#: ASSUMPTION: a scissor lift raising the arm base by up to 1 m (Chen 2023 §3.1 gives no numbers).
LIFT_AXIS = PlatformAxis("lift", 0.0, 1.0, 0.15, 0.3)


@dataclass(frozen=True, slots=True)
class PlatformConfig:
    """The platform's axes: the first is always the rail (world x); an optional second, ``lift``, raises
    the arm base along world z. ``PlatformConfig()`` is CROPS's rail; ``rail_lift()`` is Chen 2023's chassis."""

    axes: tuple[PlatformAxis, ...] = field(default_factory=lambda: (RAIL_AXIS,))

    def __post_init__(self):
        names = tuple(a.name for a in self.axes)
        if names not in (("rail",), ("rail", "lift")):
            raise ValueError(f"PlatformConfig.axes: ('rail',) or ('rail', 'lift'), got {names}")

    @classmethod
    def rail_lift(cls) -> "PlatformConfig":
        return cls((RAIL_AXIS, LIFT_AXIS))

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    def array(self, attr: str) -> np.ndarray:
        """(axes,) of one axis attribute, e.g. ``array("velocity_m_s")``."""
        return np.array([getattr(a, attr) for a in self.axes], float)


def world_T_base(rail_position: float, lift_m: float = 0.0) -> np.ndarray:
    """Pose of the arm base (DH frame 0) in the world for a platform at ``rail_position`` (m, world x),
    raised by ``lift_m`` (m, world z; 0 for a platform without a lift).

    Bac 2015 Fig. 1: the stretched arm (q = 0) lies along the rail, i.e. base +y = world +x, so
    world_T_base = Trans(rail_x, 0, lift) · RotZ(−90°) (base +x → world −y, towards the aisle).
    """
    c, s = np.cos(-np.pi / 2), np.sin(-np.pi / 2)   # as computed (c ≈ 6e-17, not 0): poses stay bit-identical
    return np.array([[c, -s, 0.0, float(rail_position)], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, float(lift_m)],
                     [0.0, 0.0, 0.0, 1.0]])
