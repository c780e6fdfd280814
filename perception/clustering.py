"""Density clustering of points, shared by segmentation (per frame) and mapping (on the fused cloud)."""
from __future__ import annotations

import numpy as np

from harvest.perception.open3d_loader import o3d


def voxel_keys(points: np.ndarray, cell: float) -> np.ndarray:
    """One int64 key per point for its voxel of edge ``cell`` (packs the three indices, 21 bits each)."""
    idx = np.floor(points / cell).astype(np.int64)
    idx -= idx.min(axis=0)
    return (idx[:, 0] << 42) | (idx[:, 1] << 21) | idx[:, 2]


def voxel_dbscan(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """Cluster ids (N,) int32 with -1 for noise, ordered by cluster size (largest = 0).

    DBSCAN runs on occupied voxels of edge eps/2 rather than on raw points: a dense stem seen
    edge-on would otherwise make every neighbourhood hold thousands of points (quadratic time).
    A voxel cluster survives when it holds at least ``min_points`` raw points.
    """
    n = len(points)
    if n < min_points or n == 0:
        return np.full(n, -1, np.int32)
    cell = 0.5 * eps
    keys = voxel_keys(points, cell)
    _, first, inverse, counts = np.unique(keys, return_index=True, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    centres = (np.floor(points[first] / cell) + 0.5) * cell
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centres.astype(np.float64)))
    cell_ids = np.asarray(pcd.cluster_dbscan(eps=eps, min_points=1, print_progress=False), np.int32)
    valid = cell_ids >= 0
    if not valid.any():
        return np.full(n, -1, np.int32)
    sizes = np.bincount(cell_ids[valid], weights=counts[valid]).astype(np.int64)
    order = np.argsort(-sizes, kind="stable")
    remap = np.full(len(sizes), -1, np.int32)
    big = sizes[order] >= min_points
    remap[order[big]] = np.arange(int(big.sum()), dtype=np.int32)
    cell_ids = np.where(valid, remap[np.maximum(cell_ids, 0)], -1)
    return cell_ids[inverse].astype(np.int32)
