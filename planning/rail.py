"""The rail platform the arm rides on (Bac 2015 §2.1: a trolley on the greenhouse heating pipes): its joint,
its limits and where it puts the arm base.

Shared by the planner (goal search over robot positions), the deployment pipeline (rail moves) and the
simulated robot, so none of them needs another's module for it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["RAIL_JOINTS", "RailConfig", "world_T_base"]

RAIL_JOINTS: tuple[str, ...] = ("rail",)


@dataclass(frozen=True, slots=True)
class RailConfig:
    """The platform on the heating-pipe rail (Bac 2015 §2.1). Limits are assumptions for a 10 m row."""

    lower_m: float = -2.0
    upper_m: float = 10.0
    velocity_m_s: float = 0.3
    acceleration_m_s2: float = 0.5
    initial_m: float = 0.0


def world_T_base(rail_position: float) -> np.ndarray:
    """Pose of the arm base (DH frame 0) in the world for a platform at ``rail_position`` (m, world x).

    Bac 2015 Fig. 1: the stretched arm (q = 0) lies along the rail, i.e. base +y = world +x, so
    world_T_base = Trans(rail_x, 0, 0) · RotZ(−90°) (base +x → world −y, towards the aisle).
    """
    c, s = np.cos(-np.pi / 2), np.sin(-np.pi / 2)   # as computed (c ≈ 6e-17, not 0): poses stay bit-identical
    return np.array([[c, -s, 0.0, float(rail_position)], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0],
                     [0.0, 0.0, 0.0, 1.0]])
