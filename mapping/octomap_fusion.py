"""Fuse labelled clouds into an OctoMap by ray casting from each cloud's sensor origin."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import octomap

from harvest.perception.types import LabelledCloud


@dataclass(frozen=True, slots=True)
class OctomapConfig:
    resolution_m: float = 0.01   # 1 cm voxels: finer than a stem's diameter, coarse enough to insert fast
    max_range_m: float = 2.5     # beams longer than this are truncated (−1 = full beam)
    prefilter_voxel: bool = True  # one endpoint per voxel before ray casting (same map, fewer rays)


class OctomapFusion:
    """An OcTree that accumulates clouds; ``to_bytes`` gives the ``.bt`` body for ObstacleMap."""

    def __init__(self, config: OctomapConfig = OctomapConfig()):
        self.config = config
        self.tree = octomap.OcTree(config.resolution_m)

    def insert(self, cloud: LabelledCloud) -> int:
        """Insert the cloud's points as beam endpoints from its sensor origin; returns rays cast."""
        pts = cloud.points.astype(np.float64)
        if len(pts) == 0:
            return 0
        if self.config.prefilter_voxel:
            # Clipped before the cast: a point absurdly far away (finite, so valid) must not overflow int64.
            keys = np.clip(np.floor(pts / self.config.resolution_m), -2.0**52, 2.0**52).astype(np.int64)
            _, first = np.unique(keys, axis=0, return_index=True)
            pts = pts[np.sort(first)]
        self.tree.insertPointCloud(np.ascontiguousarray(pts), cloud.sensor_origin.astype(np.float64),
                                   maxrange=self.config.max_range_m)
        return len(pts)

    def occupied_centres(self) -> np.ndarray:
        """Centres (M, 3) of occupied leaves."""
        occupied, _ = self.tree.extractPointCloud()
        return np.asarray(occupied, np.float64).reshape(-1, 3)

    def to_bytes(self) -> bytes:
        """The tree as OctoMap binary (``.bt``), leaving the tree as it was.

        OctoMap's ``writeBinary`` converts the tree it writes to maximum likelihood and prunes it, which
        would change what later insertions make of it (a map built mid-scan would then differ from one
        built at the end): it writes a copy (the full ``.ot`` form, log-odds kept) instead.
        """
        copy = octomap.OcTree.read(self.tree.write())
        copy.setOccupancyThres(self.tree.getOccupancyThres())
        copy.setClampingThresMin(self.tree.getClampingThresMin())
        copy.setClampingThresMax(self.tree.getClampingThresMax())
        return bytes(copy.writeBinary())
