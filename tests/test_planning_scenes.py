"""Small synthetic crop rows built directly from mapping.types (no dependency on ``sim``).

Imported by the other planning tests (the root conftest puts tests/ on sys.path)."""
from __future__ import annotations

import numpy as np

from harvest.core.header import Header
from harvest.mapping.types import CylinderChain, FruitPrimitive, FruitSide, ObstacleMap
from harvest.perception.types import Label

STEM_Y = 0.65       # m, world y of the stem row
STEM_RADIUS = 0.008
FRUIT_WIDTH = 0.08
FRUIT_HEIGHT = 0.10


def make_row(stem_xs=(0.0, 0.25, 0.5), fruit_z=0.9, fruit_on=(1,), stem_y=STEM_Y) -> ObstacleMap:
    """Vertical stems at ``stem_xs`` with a support wire beside each, and one front fruit per listed stem.

    Fruit instance k hangs in front of stem k (towards the aisle, smaller y) at height ``fruit_z``.
    """
    stems, wires, fruit = [], [], []
    for k, x in enumerate(stem_xs):
        zs = np.linspace(0.0, 2.0, 5)
        pts = np.column_stack((np.full_like(zs, x), np.full_like(zs, stem_y), zs))
        stems.append(CylinderChain(Label.STEM, k, pts, STEM_RADIUS))
        wires.append(CylinderChain(Label.WIRE, 100 + k, pts + np.array([0.0, 0.012, 0.0]), 0.0015))
    for k in fruit_on:
        x = stem_xs[k]
        centre = np.array([x, stem_y - STEM_RADIUS - 0.5 * FRUIT_WIDTH - 0.005, fruit_z])
        fruit.append(FruitPrimitive(k, centre, FRUIT_WIDTH, FRUIT_HEIGHT, 0.0, FruitSide.FRONT, k))
    return ObstacleMap(Header(0, "world"), b"", 0.01, tuple(stems), tuple(wires), tuple(fruit))


def empty_map() -> ObstacleMap:
    return ObstacleMap(Header(0, "world"), b"", 0.01, (), (), ())


def test_make_row_geometry():
    m = make_row(stem_xs=(0.0, 0.3), fruit_on=(0, 1))
    assert [s.instance for s in m.stems] == [0, 1]
    assert len(m.wires) == 2 and len(m.fruit) == 2
    for f in m.fruit:
        assert f.centre[1] + f.radius < STEM_Y - STEM_RADIUS   # in front of its stem, not touching it
