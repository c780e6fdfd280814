"""Conventions relating fruit to stems: azimuth φ_Fruit and the side groups of Bac 2015 §4."""
from __future__ import annotations

import numpy as np

from harvest.mapping.types import FruitSide

# Bac 2015 §4 side ranges of φ_Fruit (deg): front (300, 60], right (60, 120], back (120, 240], left (240, 300].
SIDE_AZIMUTH_DEG = {FruitSide.FRONT: (-60.0, 60.0), FruitSide.RIGHT: (60.0, 120.0),
                    FruitSide.BACK: (120.0, 240.0), FruitSide.LEFT: (240.0, 300.0)}


def side_of_azimuth(azimuth: float) -> FruitSide:
    """Bac 2015 §4 grouping of φ_Fruit (rad) into a side."""
    deg = float(np.degrees(azimuth)) % 360.0
    if deg > 300.0 or deg <= 60.0:
        return FruitSide.FRONT
    if deg <= 120.0:
        return FruitSide.RIGHT
    if deg <= 240.0:
        return FruitSide.BACK
    return FruitSide.LEFT


def azimuth_direction(azimuth: float) -> np.ndarray:
    """Horizontal unit vector from the stem axis towards a fruit at φ_Fruit: (sin φ, −cos φ, 0)."""
    return np.array([np.sin(azimuth), -np.cos(azimuth), 0.0])


def azimuth_of(direction_xy: np.ndarray) -> float:
    """Inverse of azimuth_direction for a horizontal direction (x, y); in [0, 2π)."""
    return float(np.arctan2(direction_xy[0], -direction_xy[1]) % (2 * np.pi))


def stem_offset(axis_distance: float, fruit_radius: float, stem_radius: float) -> float:
    """Bac 2015 §2.2.1 offset fruit surface – stem surface (m): axis gap minus both radii, clipped at 0.

    ``stem_radius`` is the stem's collision radius (the wire twisted round it included, as in the map's
    chains and the simulator's placement), so a fruit resting on the wire has offset 0.
    """
    return float(max(axis_distance - fruit_radius - stem_radius, 0.0))
