"""Edits of a built ObstacleMap that the world makes without a new scan: a harvested fruit leaves the map."""
from __future__ import annotations

import dataclasses

import numpy as np

from harvest.mapping.octomap_fusion import read_octree
from harvest.mapping.types import ObstacleMap, OccupiedCells
from harvest.perception.types import Label

#: Log-odds update that drives any cell to OctoMap's lower clamping bound (free) in one step.
_CLEAR = -1.0e3


def remove_fruit(omap: ObstacleMap, instance: int) -> ObstacleMap:
    """The map without fruit ``instance``: its primitive dropped, and its cells — FRUIT-labelled occupied
    cells whose centre lies in the fruit's vertical cylinder grown by one cell (radius and half-height) —
    removed from ``cells`` and marked free in ``octree_bt``. Raises KeyError for an unknown instance and
    MappingError for a corrupt octree blob; ``omap`` itself is not changed (a new map is returned).
    """
    fruit = omap.fruit_by_instance(instance)
    cells = omap.cells
    grow = omap.resolution
    d = cells.centres - fruit.centre[None]
    inside = ((np.hypot(d[:, 0], d[:, 1]) <= fruit.radius + grow)
              & (np.abs(d[:, 2]) <= 0.5 * fruit.height + grow)
              & (cells.labels == Label.FRUIT))
    bt = omap.octree_bt
    if inside.any() and bt:
        tree = read_octree(bt)
        res = tree.getResolution()
        for centre, size in zip(cells.centres[inside], cells.sizes[inside]):
            # A pruned leaf spans (size / res)³ cells: free each, so OctoMap expands and re-prunes it.
            m = max(int(round(size / res)), 1)
            offs = (np.arange(m) - 0.5 * (m - 1)) * res
            grid = np.stack(np.meshgrid(offs, offs, offs, indexing="ij"), axis=-1).reshape(-1, 3)
            tree.updateNodes(np.ascontiguousarray(centre[None] + grid), _CLEAR, False)
        tree.updateInnerOccupancy()
        bt = bytes(tree.writeBinary())
    keep = ~inside
    kept = OccupiedCells(cells.centres[keep], cells.sizes[keep], cells.labels[keep])
    return dataclasses.replace(omap, octree_bt=bt, fruit=tuple(f for f in omap.fruit if f.instance != instance),
                               cells=kept)
