"""Labelled clouds in, one ObstacleMap out: OctoMap fusion plus primitives fitted to the fused points."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harvest.core.header import Header, InvalidMessage
from harvest.mapping.octomap_fusion import OctomapConfig, OctomapFusion
from harvest.mapping.primitive_fitting import PrimitiveFitConfig, fit_fruit, fit_stem, fit_wire
from harvest.mapping.types import ObstacleMap
from harvest.perception.clustering import voxel_dbscan
from harvest.perception.types import Label, LabelledCloud


@dataclass(frozen=True, slots=True)
class MapBuilderConfig:
    octomap: OctomapConfig = field(default_factory=OctomapConfig)
    fit: PrimitiveFitConfig = field(default_factory=PrimitiveFitConfig)
    fruit_cluster_eps_m: float = 0.012
    stem_cluster_eps_m: float = 0.02
    wire_to_stem_max_m: float = 0.03


class ObstacleMapBuilder:
    """Accumulates clouds from several views (fused in world), then fits primitives once on ``build``.

    Instances are re-derived on the fused cloud, since per-frame instance ids do not match across views.
    """

    def __init__(self, config: MapBuilderConfig = MapBuilderConfig()):
        self.config = config
        self.fusion = OctomapFusion(config.octomap)
        self._points: list[np.ndarray] = []
        self._labels: list[np.ndarray] = []
        self._origins: list[np.ndarray] = []

    def insert(self, cloud: LabelledCloud) -> None:
        if cloud.header.frame_id != "world":
            raise InvalidMessage("LabelledCloud", "header.frame_id",
                                 f"mapping fuses clouds in 'world', got '{cloud.header.frame_id}'")
        self.fusion.insert(cloud)
        hard = cloud.labels != Label.OTHER
        self._points.append(cloud.points[hard].astype(np.float64))
        self._labels.append(cloud.labels[hard])
        self._origins.append(np.repeat(cloud.sensor_origin[None], int(hard.sum()), axis=0))

    def build(self, stamp_ns: int) -> ObstacleMap:
        c = self.config
        pts = np.concatenate(self._points) if self._points else np.zeros((0, 3))
        labels = np.concatenate(self._labels) if self._labels else np.zeros(0, np.uint8)
        origins = np.concatenate(self._origins) if self._origins else np.zeros((0, 3))

        stem_pts, stem_org = pts[labels == Label.STEM], origins[labels == Label.STEM]
        flat = stem_pts.copy()
        flat[:, 2] = 0.0
        stem_ids = voxel_dbscan(flat, c.stem_cluster_eps_m, c.fit.stem_min_points)
        wire_pts = pts[labels == Label.WIRE]
        stems, wires = [], []
        for sid in range(int(stem_ids.max()) + 1 if len(stem_ids) else 0):
            sel = stem_ids == sid
            # The wire twists round the stem: the stem's collision radius takes it in.
            stem = fit_stem(stem_pts[sel], len(stems), stem_org[sel].mean(axis=0), 2 * c.fit.wire_radius_m, c.fit)
            if stem is None:
                continue
            stems.append(stem)
        if len(wire_pts) and stems:
            dist = np.stack([_distance_to_chain_xy(wire_pts, s) for s in stems], axis=1)
            nearest = np.argmin(dist, axis=1)
            close = dist[np.arange(len(wire_pts)), nearest] <= c.wire_to_stem_max_m
            for k, stem in enumerate(stems):
                wire = fit_wire(wire_pts[close & (nearest == k)], stem.instance, c.fit)
                if wire is not None:
                    wires.append(wire)

        fruit_pts, fruit_org = pts[labels == Label.FRUIT], origins[labels == Label.FRUIT]
        fruit_ids = voxel_dbscan(fruit_pts, c.fruit_cluster_eps_m, c.fit.fruit_min_points)
        fruit = []
        for fid in range(int(fruit_ids.max()) + 1 if len(fruit_ids) else 0):
            sel = fruit_ids == fid
            f = fit_fruit(fruit_pts[sel], len(fruit), fruit_org[sel].mean(axis=0), stems, c.fit)
            if f is not None:
                fruit.append(f)
        return ObstacleMap(Header(stamp_ns, "world"), self.fusion.to_bytes(), c.octomap.resolution_m,
                           tuple(stems), tuple(wires), tuple(fruit))


def _distance_to_chain_xy(points: np.ndarray, chain) -> np.ndarray:
    """Horizontal distance of each point to a (straight, near-vertical) chain's axis at the point's height."""
    p0, p1 = chain.points[0], chain.points[-1]
    t = (points[:, 2] - p0[2]) / (p1[2] - p0[2])
    axis = p0[None] + t[:, None] * (p1 - p0)[None]
    return np.linalg.norm(points[:, :2] - axis[:, :2], axis=1)
