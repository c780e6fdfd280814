"""Per-point features for the learned segmenter: colour that survives the light, and local shape.

Colour: each channel over the cloud's median of that channel. A per-frame exposure gain and a
per-channel white balance multiply every pixel alike, so the ratio to the frame's own median cancels
both (the grey-world idea, Buchsbaum 1980, with the median instead of the mean to resist highlights);
what remains is the surface's colour relative to the scene's. Hue (as a unit vector), saturation and
brightness are kept as well: a highlight is bright and unsaturated whatever the frame. The same again
for the mean colour of the point's voxel at two scales: averaged over tens of points, the sensor's
noise (σ up to 12 grey levels on a surface that may be 20 levels bright at low exposure) is gone.

Shape: each voxel's covariance at the two scales gives the eigenvalue features of Weinmann et al.
(2015, "Semantic point cloud interpretation based on optimal neighborhoods"): linearity, planarity
and scattering, plus the verticality of the main axis and of the normal. At the fine scale
(``fine_cell_m``) a stem or a wire is a line, a blade a plane; at the coarse one (``coarse_cell_m``,
about a fruit's radius) a fruit is a ball, a cucumber a thick vertical rod, a leaf a sheet: this is
what separates green fruit from leaves when colour cannot. Binning is one sort per scale (no
neighbour search), so a frame's 40k near points cost about 20 ms.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from harvest.perception.clustering import voxel_keys

#: Column names of ``point_features``' output, in order (the model file records them and is refused
#: when they differ). Colour columns: each channel over the frame's median of that channel, hue (unit
#: vector), saturation and value; the same of the mean colour of the point's fine and coarse voxel (the
#: mean of 20–200 points: sensor noise averaged out, which matters at low exposure).
COLOUR_FEATURES = ("r", "g", "b", "hue_cos", "hue_sin", "sat", "val")
SHAPE_FEATURES = ("linearity", "planarity", "scattering", "axis_vertical", "normal_vertical", "normal_view",
                  "log_count")


def feature_names(config: "PointFeatureConfig") -> tuple[str, ...]:
    names = ["stereo"] + list(COLOUR_FEATURES)
    for scale in ("fine", "coarse"):
        names += [f"{scale}_{n}" for n in COLOUR_FEATURES]
        names += [f"{scale}_{n}" for n in SHAPE_FEATURES]
    return tuple(names)


@dataclass(frozen=True, slots=True)
class PointFeatureConfig:
    """Voxel scales of the shape features (m). ASSUMPTION, chosen for the crops here: the fine cell
    spans a stem's width (12 mm), the coarse one a pepper's radius (35–50 mm)."""

    fine_cell_m: float = 0.015
    coarse_cell_m: float = 0.04
    min_voxel_points: int = 3       # fewer points give no covariance: shape features 0

    def __post_init__(self):
        for name in ("fine_cell_m", "coarse_cell_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PointFeatureConfig.{name}: must be > 0 m, got {getattr(self, name)}")


def point_features(points: np.ndarray, colours: np.ndarray, origin: np.ndarray,
                   config: PointFeatureConfig = PointFeatureConfig(), stereo: bool = False) -> np.ndarray:
    """(N, F) float32 features of ``feature_names(config)`` for points (N, 3) with colours (N, 3) uint8 RGB
    seen from ``origin`` (3,); ``stereo`` says which sensor made them (stereo depth is noisier and has
    halos at depth edges, so the shape columns mean less: the network learns how much less)."""
    return point_features_and_voxels(points, colours, origin, config, stereo)[0]


def point_features_and_voxels(points: np.ndarray, colours: np.ndarray, origin: np.ndarray,
                              config: PointFeatureConfig = PointFeatureConfig(),
                              stereo: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``point_features`` and each point's fine voxel index (N,) int64, for smoothing per voxel after."""
    n = len(points)
    names = feature_names(config)
    if n == 0:
        return np.zeros((0, len(names)), np.float32), np.zeros(0, np.int64)
    pts = np.asarray(points, np.float64)
    rgb = np.asarray(colours, np.float32)
    median = np.maximum(np.median(rgb, axis=0), 1.0)
    view = pts - np.asarray(origin, np.float64)
    view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-9)
    columns = [np.full((n, 1), 1.0 if stereo else 0.0, np.float32), _colour_features(rgb, median)]
    fine = None
    for cell in (config.fine_cell_m, config.coarse_cell_m):
        shape, inverse, counts = _shape_features(pts, view, cell, config.min_voxel_points)
        mean_rgb = np.stack([np.bincount(inverse, weights=rgb[:, j]) for j in range(3)], axis=1) / counts[:, None]
        columns += [_colour_features(mean_rgb.astype(np.float32), median)[inverse], shape]
        fine = inverse if fine is None else fine
    out = np.concatenate(columns, axis=1).astype(np.float32)
    assert out.shape[1] == len(names)
    return out, fine


def _colour_features(rgb: np.ndarray, median: np.ndarray) -> np.ndarray:
    """(N, 7): RGB over the frame's channel medians, hue as a unit vector, saturation and value in [0, 1]."""
    hsv = cv2.cvtColor(np.clip(rgb, 0, 255).astype(np.uint8).reshape(-1, 1, 3), cv2.COLOR_RGB2HSV)
    hsv = hsv.reshape(-1, 3).astype(np.float32)
    angle = hsv[:, 0] * (np.pi / 90.0)        # OpenCV hue is 0..180
    return np.column_stack([rgb / median, np.cos(angle), np.sin(angle), hsv[:, 1] / 255.0, hsv[:, 2] / 255.0])


def _shape_features(pts: np.ndarray, view: np.ndarray, cell: float, min_points: int):
    """Eigenvalue features of each point's voxel (N, 7), the voxel index per point (N,), points per voxel."""
    keys = voxel_keys(pts, cell)
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    m = len(counts)
    local = pts - np.floor(pts / cell) * cell     # within-voxel coordinates: small numbers, no cancellation
    sums = np.stack([np.bincount(inverse, weights=local[:, j], minlength=m) for j in range(3)], axis=1)
    mean = sums / counts[:, None]
    cov = np.empty((m, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            s = np.bincount(inverse, weights=local[:, a] * local[:, b], minlength=m) / counts
            cov[:, a, b] = cov[:, b, a] = s - mean[:, a] * mean[:, b]
    evals, evecs = np.linalg.eigh(cov)            # ascending
    evals = np.maximum(evals, 0.0)
    l3, l2, l1 = evals[:, 0], evals[:, 1], evals[:, 2]
    denom = np.maximum(l1, 1e-12)
    feats = np.zeros((m, len(SHAPE_FEATURES)))
    ok = counts >= min_points
    feats[:, 0] = (l1 - l2) / denom
    feats[:, 1] = (l2 - l3) / denom
    feats[:, 2] = l3 / denom
    feats[:, 3] = np.abs(evecs[:, 2, 2])          # main axis · z
    feats[:, 4] = np.abs(evecs[:, 2, 0])          # normal · z
    feats[~ok, :5] = 0.0
    feats[:, 6] = np.log(counts)
    out = feats[inverse]
    normal = evecs[:, :, 0][inverse]
    out[:, 5] = np.where(ok[inverse], np.abs(np.sum(normal * view, axis=1)), 0.0)
    return out.astype(np.float32), inverse, counts.astype(np.float64)
