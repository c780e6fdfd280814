"""The harvest pose of Bac 2015 §2.3.2: the pre-grasp tool pose in front of a fruit at an end-effector azimuth.

End-effector poses lie in the horizontal plane, parameterised by the azimuth φ_EE (0 = straight into
the row); the tool's 110 mm box height stays vertical, as at q = 0.
"""
from __future__ import annotations

import numpy as np

from harvest.mapping.types import FruitPrimitive

__all__ = ["approach_axis", "harvest_pose", "harvest_poses"]


def approach_axis(phi_ee: float) -> np.ndarray:
    """a(φ_EE) = (−sin φ_EE, cos φ_EE, 0): the horizontal world direction the end effector points along."""
    return np.array([-np.sin(phi_ee), np.cos(phi_ee), 0.0])


def harvest_pose(fruit: FruitPrimitive, phi_ee: float, standoff: float = 0.02) -> np.ndarray:
    """world_T_tcp of the pre-grasp pose in front of ``fruit`` at azimuth ``phi_ee`` (rad).

    The tool z axis (approach) is a(φ_EE), horizontal; the tool y axis (the 110 mm box height) points
    straight down, as it does at q = 0; the TCP sits ``standoff`` (m) before the fruit surface:
    centre − a·(radius + standoff).
    """
    return harvest_poses(fruit, np.array([phi_ee], float), standoff)[0]


def harvest_poses(fruit: FruitPrimitive, phi_ee: np.ndarray, standoff: float = 0.02) -> np.ndarray:
    """(A, 4, 4) :func:`harvest_pose` for A azimuths at once (the goal search's 13 or 36)."""
    phi = np.asarray(phi_ee, float).reshape(-1)
    s, c = np.sin(phi), np.cos(phi)
    t = np.zeros((len(phi), 4, 4))
    # columns x = y × a = (cos φ, sin φ, 0), y = (0, 0, −1), a = (−sin φ, cos φ, 0)
    t[:, 0, 0], t[:, 1, 0] = c, s
    t[:, 2, 1] = -1.0
    t[:, 0, 2], t[:, 1, 2] = -s, c
    reach = fruit.radius + standoff
    t[:, 0, 3] = fruit.centre[0] + s * reach
    t[:, 1, 3] = fruit.centre[1] - c * reach
    t[:, 2, 3] = fruit.centre[2]
    t[:, 3, 3] = 1.0
    return t
