"""Labelled clouds in, one ObstacleMap out: OctoMap fusion plus primitives fitted to the fused points."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harvest.core.header import Header
from harvest.mapping.fruit_fusion import FruitCluster, FruitFusionConfig, fuse_fruit, mapped_fruit
from harvest.mapping.octomap_fusion import OctomapConfig, OctomapFusion
from harvest.mapping.primitive_fitting import PrimitiveFitConfig, fit_stem, fit_wire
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
    fruit_fusion: FruitFusionConfig = field(default_factory=FruitFusionConfig)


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
        self.fruit_clusters: list[FruitCluster] = []   # the last build's fruit evidence, accepted or not

    def insert(self, cloud: LabelledCloud) -> None:
        """Fuse one cloud. The octree gets every point; the primitive fits only the non-OTHER ones. A cloud the
        fusion refuses (InvalidMessage / MappingError, see ``octomap_fusion``) leaves the builder as it was; an
        empty cloud is a no-op."""
        self.fusion.insert(cloud)   # checks first and raises before anything changes
        if len(cloud) == 0:
            return
        hard = cloud.labels != Label.OTHER
        self._points.append(cloud.points[hard].astype(np.float64))
        self._labels.append(cloud.labels[hard])
        self._origins.append(np.repeat(cloud.sensor_origin[None], int(hard.sum()), axis=0))

    def build(self, stamp_ns: int) -> ObstacleMap:
        """Fit the primitives to the points the map still holds: a point whose cell later views have
        cleared (a stem that moved, a fruit taken away) no longer counts, so the primitives follow the
        octree in a changing scene."""
        c = self.config
        held = [self.fusion.log_odds_at(p) >= 0.0 for p in self._points]   # NaN (unknown) is not held
        view_points = [p[h] for p, h in zip(self._points, held)]
        view_labels = [lab[h] for lab, h in zip(self._labels, held)]
        view_origins = [o[h] for o, h in zip(self._origins, held)]
        pts = np.concatenate(view_points) if view_points else np.zeros((0, 3))
        labels = np.concatenate(view_labels) if view_labels else np.zeros(0, np.uint8)
        origins = np.concatenate(view_origins) if view_origins else np.zeros((0, 3))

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

        # Fruit: associated over views, fragments rejected, fused with a confidence (mapping/fruit_fusion.py).
        views = [(p, lab, o[0] if len(o) else np.zeros(3)) for p, lab, o in zip(view_points, view_labels,
                                                                                 view_origins)]
        self.fruit_clusters = fuse_fruit(views, stems, c.fit, c.fruit_cluster_eps_m, c.fruit_fusion)
        fruit = mapped_fruit(self.fruit_clusters)
        return ObstacleMap(Header(stamp_ns, "world"), self.fusion.to_bytes(), c.octomap.resolution_m,
                           tuple(stems), tuple(wires), tuple(fruit), cells=self.fusion.occupied_cells())


def _distance_to_chain_xy(points: np.ndarray, chain) -> np.ndarray:
    """Horizontal distance of each point to a (straight, near-vertical) chain's axis at the point's height."""
    p0, p1 = chain.points[0], chain.points[-1]
    t = (points[:, 2] - p0[2]) / (p1[2] - p0[2])
    axis = p0[None] + t[:, None] * (p1 - p0)[None]
    return np.linalg.norm(points[:, :2] - axis[:, :2], axis=1)
