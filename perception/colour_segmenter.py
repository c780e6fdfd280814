"""Colour-and-geometry segmenter: HSV classes per point, then 3-D clustering into instances.

Fruit are saturated red/orange/yellow, stems saturated green, support wire unsaturated grey; points in
none of these classes stay OTHER. Instances: fruit by DBSCAN in 3-D (Open3D); stems by DBSCAN on their
horizontal position, since stems stand near-vertical and fruit occlusion splits them in the image;
wire points take the instance of the nearest stem they twist round.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from perception.clustering import voxel_dbscan
from perception.types import Label, LabelledCloud


@dataclass(frozen=True, slots=True)
class ColourSegmenterConfig:
    """HSV thresholds in OpenCV units (H 0..180, S and V 0..255) and clustering radii (m)."""

    fruit_hue_ranges: tuple[tuple[int, int], ...] = ((0, 30), (160, 180))  # red, orange, yellow
    fruit_sat_min: int = 110
    stem_hue_range: tuple[int, int] = (33, 90)
    stem_sat_min: int = 80
    wire_sat_max: int = 45
    wire_val_min: int = 60
    fruit_cluster_eps_m: float = 0.012
    fruit_min_points: int = 30
    stem_cluster_eps_m: float = 0.02
    stem_min_points: int = 20
    wire_to_stem_max_m: float = 0.03


class ColourSegmenter:
    """Segmenter after colour thresholds and clustering; never reads ground truth."""

    def __init__(self, config: ColourSegmenterConfig = ColourSegmenterConfig()):
        self.config = config

    def classify(self, colours: np.ndarray) -> np.ndarray:
        """Per-point Label from colour alone (N×3 uint8 RGB → N uint8)."""
        c = self.config
        labels = np.full(len(colours), int(Label.OTHER), np.uint8)
        if len(colours) == 0:
            return labels
        hsv = cv2.cvtColor(colours.reshape(-1, 1, 3), cv2.COLOR_RGB2HSV).reshape(-1, 3).astype(np.int32)
        h, s, v = hsv[:, 0], hsv[:, 1], hsv[:, 2]
        fruit = np.zeros(len(colours), bool)
        for lo, hi in c.fruit_hue_ranges:
            fruit |= (h >= lo) & (h <= hi)
        fruit &= s >= c.fruit_sat_min
        stem = (h >= c.stem_hue_range[0]) & (h <= c.stem_hue_range[1]) & (s >= c.stem_sat_min)
        wire = (s <= c.wire_sat_max) & (v >= c.wire_val_min)
        labels[wire] = Label.WIRE
        labels[stem] = Label.STEM
        labels[fruit] = Label.FRUIT
        return labels

    def segment(self, cloud: LabelledCloud) -> LabelledCloud:
        c = self.config
        labels = self.classify(cloud.colours)
        instances = np.full(len(cloud), -1, np.int32)
        pts = cloud.points.astype(np.float64)

        fruit_idx = np.flatnonzero(labels == Label.FRUIT)
        fruit_ids = voxel_dbscan(pts[fruit_idx], c.fruit_cluster_eps_m, c.fruit_min_points)
        instances[fruit_idx] = fruit_ids
        labels[fruit_idx[fruit_ids < 0]] = Label.OTHER   # specks too small to be fruit

        stem_idx = np.flatnonzero(labels == Label.STEM)
        flat = pts[stem_idx].copy()
        flat[:, 2] = 0.0   # cluster on horizontal position: stems are near-vertical
        stem_ids = voxel_dbscan(flat, c.stem_cluster_eps_m, c.stem_min_points)
        instances[stem_idx] = stem_ids
        labels[stem_idx[stem_ids < 0]] = Label.OTHER

        wire_idx = np.flatnonzero(labels == Label.WIRE)
        kept_stems = stem_idx[stem_ids >= 0]
        if len(wire_idx) and len(kept_stems):
            dist, nearest = cKDTree(pts[kept_stems]).query(pts[wire_idx], k=1)
            near = dist <= c.wire_to_stem_max_m
            instances[wire_idx[near]] = instances[kept_stems[nearest[near]]]
            labels[wire_idx[~near]] = Label.OTHER
        elif len(wire_idx):
            labels[wire_idx] = Label.OTHER
        return LabelledCloud(cloud.header, cloud.points, cloud.colours, labels, instances, cloud.sensor_origin)
