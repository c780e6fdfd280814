"""Messages at the mapping boundary: primitive obstacles and the fused obstacle map.

Bac 2015 §2.3.1 represents wires, stem segments and fruit as cylinders; so do we. World frame, metres.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from harvest.core.header import Header, InvalidMessage, check_array, check_finite_scalar, check_type
from harvest.perception.types import Label

__all__ = ["FruitSide", "CylinderChain", "FruitPrimitive", "OccupiedCells", "ObstacleMap"]


class FruitSide(IntEnum):
    """Side of its stem a fruit hangs on, seen from the aisle (Bac 2015 §4, Fig. 3)."""

    FRONT = 0
    RIGHT = 1
    BACK = 2
    LEFT = 3
    UNKNOWN = 4


@dataclass(frozen=True, slots=True)
class CylinderChain:
    """A polyline of cylinder segments of one radius: a stem or a support wire."""

    label: Label          # STEM or WIRE
    instance: int
    points: np.ndarray    # (K, 3) float64 m, K >= 2 segment end points in order
    radius: float         # m

    def __post_init__(self):
        if not isinstance(self.label, Label) or self.label not in (Label.STEM, Label.WIRE):
            raise InvalidMessage("CylinderChain", "label", f"must be Label.STEM or Label.WIRE, got {self.label!r}")
        pts = check_array(self, "points", np.float64, (None, 3))
        if len(pts) < 2:
            raise InvalidMessage("CylinderChain", "points", f"needs at least 2 points, got {len(pts)}")
        check_finite_scalar(self, "radius", positive=True)
        object.__setattr__(self, "instance", int(self.instance))

    @property
    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        """(start points (K-1, 3), end points (K-1, 3))."""
        return self.points[:-1], self.points[1:]


@dataclass(frozen=True, slots=True)
class FruitPrimitive:
    """A fruit as a vertical cylinder (Bac 2015 §2.3.1) with its place relative to its stem.

    ``azimuth`` is φ_Fruit (Bac 2015 Fig. 3): the horizontal direction from the stem axis to the fruit
    centre, d(φ) = (sin φ, −cos φ, 0) in the world frame: 0 = towards the aisle (front), π/2 = +x (right,
    seen from the aisle), π = into the crop (back). An end effector at azimuth φ_EE approaches along
    a(φ_EE) = −d(φ_EE), so φ_EE = φ_Fruit puts the fruit between the end effector and the stem.

    Fields after ``stem_instance`` were added for fused maps (issue #11) and default to a fruit known
    exactly (ground truth, a hand-built scene):

    - ``stem_offset_m``: Bac 2015 §2.2.1's "offset between the fruit surface and stem": the horizontal gap
      between the fruit cylinder and its stem's collision cylinder (stem plus the wire twisted round it),
      i.e. axis distance − fruit radius − stem chain radius, clipped at 0; −1 = unknown (no stem).
    - ``confidence``: belief in [0, 1] that this is one real fruit with this geometry (mapping/fruit_fusion.py
      defines it from supporting views, agreement between views and the circle-fit residual); 1 = certain.
    - ``views``: how many views supported it (0 = not observed: truth or a hand-built fruit).

    Schema 1.1 appended these three; a 1.0 payload reads them as 0 (proto3 has no presence): offset 0,
    confidence 0, views 0.
    """

    SCHEMA_VERSION = (1, 1)

    instance: int
    centre: np.ndarray    # (3,) float64 m
    width: float          # m, diameter
    height: float         # m
    azimuth: float        # rad, φ_Fruit about the stem
    side: FruitSide
    stem_instance: int    # -1 = unknown
    stem_offset_m: float = -1.0   # m, fruit surface to stem collision surface; -1 = unknown
    confidence: float = 1.0       # [0, 1]
    views: int = 0                # supporting views; 0 = not observed

    def __post_init__(self):
        check_array(self, "centre", np.float64, (3,))
        check_finite_scalar(self, "width", positive=True)
        check_finite_scalar(self, "height", positive=True)
        check_finite_scalar(self, "azimuth")
        check_type(self, "side", FruitSide)
        object.__setattr__(self, "instance", int(self.instance))
        object.__setattr__(self, "stem_instance", int(self.stem_instance))
        if check_finite_scalar(self, "stem_offset_m") != -1.0 and self.stem_offset_m < 0:
            raise InvalidMessage("FruitPrimitive", "stem_offset_m",
                                 f"must be >= 0 or -1 (unknown), got {self.stem_offset_m}")
        if not 0.0 <= check_finite_scalar(self, "confidence") <= 1.0:
            raise InvalidMessage("FruitPrimitive", "confidence", f"must be in [0, 1], got {self.confidence}")
        if isinstance(self.views, bool) or not isinstance(self.views, (int, np.integer)) or self.views < 0:
            raise InvalidMessage("FruitPrimitive", "views", f"must be an int >= 0, got {self.views!r}")
        object.__setattr__(self, "views", int(self.views))

    @property
    def radius(self) -> float:
        return 0.5 * self.width


@dataclass(frozen=True, slots=True)
class OccupiedCells:
    """The occupied leaves of the map's octree, each with the class seen most often in it: what the collision
    world needs to keep leaves soft and to find the cells no primitive explains."""

    centres: np.ndarray   # (M, 3) float64 m, world
    sizes: np.ndarray     # (M,) float64 m, edge of each leaf cube (the resolution; larger for pruned leaves)
    labels: np.ndarray    # (M,) uint8 Label values

    def __post_init__(self):
        c = check_array(self, "centres", np.float64, (None, 3))
        s = check_array(self, "sizes", np.float64, (len(c),))
        lab = check_array(self, "labels", np.uint8, (len(c),))
        if len(s) and not np.all(s > 0):
            raise InvalidMessage("OccupiedCells", "sizes", "must be > 0")
        if len(lab) and int(lab.max()) > max(Label):
            raise InvalidMessage("OccupiedCells", "labels", f"unknown label value {int(lab.max())}")

    @classmethod
    def empty(cls) -> "OccupiedCells":
        return cls(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.uint8))

    def __len__(self) -> int:
        return len(self.sizes)


@dataclass(frozen=True, slots=True)
class ObstacleMap:
    """The fused map: OctoMap body (``.bt`` bytes) plus the hard-obstacle primitives fitted to it, and the
    occupied cells with their class (schema 1.1 added ``cells``)."""

    SCHEMA_VERSION = (1, 1)

    header: Header
    octree_bt: bytes            # OctoMap binary tree, as written by OcTree.writeBinary
    resolution: float           # m
    stems: tuple[CylinderChain, ...]
    wires: tuple[CylinderChain, ...]
    fruit: tuple[FruitPrimitive, ...]
    cells: OccupiedCells = field(default_factory=OccupiedCells.empty)   # the octree's occupied leaves, classed

    def __post_init__(self):
        check_type(self, "header", Header)
        check_type(self, "cells", OccupiedCells)
        check_type(self, "octree_bt", bytes)
        check_finite_scalar(self, "resolution", positive=True)
        for f, kind in (("stems", CylinderChain), ("wires", CylinderChain), ("fruit", FruitPrimitive)):
            items = tuple(getattr(self, f))
            for i, item in enumerate(items):
                if not isinstance(item, kind):
                    raise InvalidMessage("ObstacleMap", f"{f}[{i}]", f"must be {kind.__name__}, got {type(item).__name__}")
            object.__setattr__(self, f, items)
        if any(s.label != Label.STEM for s in self.stems):
            raise InvalidMessage("ObstacleMap", "stems", "every chain must be labelled STEM")
        if any(w.label != Label.WIRE for w in self.wires):
            raise InvalidMessage("ObstacleMap", "wires", "every chain must be labelled WIRE")

    def fruit_by_instance(self, instance: int) -> FruitPrimitive:
        for f in self.fruit:
            if f.instance == instance:
                return f
        raise KeyError(f"no fruit with instance {instance}")
