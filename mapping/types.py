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
    """

    instance: int
    centre: np.ndarray    # (3,) float64 m
    width: float          # m, diameter
    height: float         # m
    azimuth: float        # rad, φ_Fruit about the stem
    side: FruitSide
    stem_instance: int    # -1 = unknown

    def __post_init__(self):
        check_array(self, "centre", np.float64, (3,))
        check_finite_scalar(self, "width", positive=True)
        check_finite_scalar(self, "height", positive=True)
        check_finite_scalar(self, "azimuth")
        check_type(self, "side", FruitSide)
        object.__setattr__(self, "instance", int(self.instance))
        object.__setattr__(self, "stem_instance", int(self.stem_instance))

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
    """The fused map: OctoMap body (``.bt`` bytes) plus the hard-obstacle primitives fitted to it."""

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
