"""Density clustering of points, shared by segmentation (per frame) and mapping (on the fused cloud)."""
from __future__ import annotations

import numba
import numpy as np


def voxel_keys(points: np.ndarray, cell: float) -> np.ndarray:
    """One int64 key per point for its voxel of edge ``cell`` (packs the three indices, 21 bits each)."""
    idx = np.floor(points / cell).astype(np.int64)
    idx -= idx.min(axis=0)
    return (idx[:, 0] << 42) | (idx[:, 1] << 21) | idx[:, 2]


def voxel_index(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Voxels of the points with these keys (N,) int64, numbered in the order of their first point:
    (each point's voxel (N,) int64, each voxel's first point (M,) int64, points per voxel (M,) int64).

    One pass with a hash table of the keys (no sort: consecutive points of a frame, in pixel order, mostly
    share a voxel, which costs one comparison). Key order, where it matters (the cluster numbers of
    ``voxel_dbscan``), is restored on the few clusters instead of the many voxels.
    """
    return _hash_voxels(np.ascontiguousarray(keys, np.int64))


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)     # Fibonacci hashing's multiplier (2⁶⁴ / φ)


@numba.njit(cache=True)
def _table(n):
    """(slots, mask, shift) of an open-addressing table for n keys: a power of two, at most half full."""
    bits = 4
    while (1 << bits) < 2 * n:
        bits += 1
    return 1 << bits, (1 << bits) - 1, np.uint64(64 - bits)


@numba.njit(cache=True)
def _home(key, shift):
    """The key's first slot (Fibonacci hashing: the top bits of key × 2⁶⁴/φ)."""
    return np.int64((np.uint64(key) * _GOLDEN) >> shift)


@numba.njit(cache=True)
def _hash_voxels(keys):
    n = keys.shape[0]
    slots, mask, shift = _table(n)
    table = np.full(slots, -1, np.int64)       # slot → voxel
    first = np.empty(n, np.int64)
    inverse = np.empty(n, np.int64)
    counts = np.zeros(n, np.int64)
    m = 0
    for i in range(n):
        k = keys[i]
        if i > 0 and k == keys[i - 1]:
            v = inverse[i - 1]
        else:
            h = _home(k, shift)
            while table[h] >= 0 and keys[first[table[h]]] != k:
                h = (h + 1) & mask
            if table[h] < 0:
                table[h] = m
                first[m] = i
                m += 1
            v = table[h]
        inverse[i] = v
        counts[v] += 1
    return inverse, first[:m].copy(), counts[:m].copy()


@numba.njit(cache=True)
def packed_voxel_keys(points, cell):
    """``voxel_keys(points, cell)`` (the same integers) in two passes without temporaries."""
    n = points.shape[0]
    idx = np.empty((n, 3), np.int64)
    low = np.empty(3, np.int64)
    for j in range(3):
        low[j] = np.iinfo(np.int64).max
    for i in range(n):
        for j in range(3):
            idx[i, j] = np.int64(np.floor(points[i, j] / cell))
            low[j] = min(low[j], idx[i, j])
    keys = np.empty(n, np.int64)
    for i in range(n):
        keys[i] = ((idx[i, 0] - low[0]) << 42) | ((idx[i, 1] - low[1]) << 21) | (idx[i, 2] - low[2])
    return keys


def voxel_dbscan(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """Cluster ids (N,) int32 with -1 for noise, ordered by cluster size (largest = 0).

    DBSCAN runs on occupied voxels of edge eps/2 rather than on raw points: a dense stem seen
    edge-on would otherwise make every neighbourhood hold thousands of points (quadratic time).
    A voxel cluster survives when it holds at least ``min_points`` raw points.

    The voxel DBSCAN has every voxel a core point (one point is enough, itself), so its clusters are
    the connected components of "voxel centres closer than eps", found here on the grid
    (``_components``: union-find, neighbours from a hash table of the voxel keys) with the very
    numbers and cluster order of Open3D's ``cluster_dbscan`` on the centres, which this replaces (several
    times faster: no k-d tree, no per-point neighbour sets).
    """
    n = len(points)
    if n < min_points or n == 0:
        return np.full(n, -1, np.int32)
    cell = 0.5 * eps
    # float32 points: floor(points / cell) in their own precision, as numpy computes it
    keys = packed_voxel_keys(points, cell) if points.dtype == np.float64 else voxel_keys(points, cell)
    inverse, first, counts = voxel_index(keys)
    centres = np.ascontiguousarray(((np.floor(points[first] / cell) + 0.5) * cell).astype(np.float64))
    cell_ids = _components(keys[first] + _PAD_KEY, centres, float(eps), _DELTAS, _EXACT_AXIS)
    sizes = np.bincount(cell_ids, weights=counts).astype(np.int64)
    order = np.argsort(-sizes, kind="stable")
    remap = np.full(len(sizes), -1, np.int32)
    big = sizes[order] >= min_points
    remap[order[big]] = np.arange(int(big.sum()), dtype=np.int32)
    return remap[cell_ids][inverse].astype(np.int32)


#: Grid offsets (in voxels of edge eps/2) between voxels whose centres may lie within eps: |offset|² ≤ 4,
#: one of each ± pair. |offset|² ≤ 3 is always within (≤ 0.87 eps), ≥ 5 never (≥ 1.12 eps); the six
#: axis offsets of 2 voxels are exactly eps apart and decided on the centres as Open3D does.
_HALF_OFFSETS = tuple(o for o in ((a, b, c) for a in range(-2, 3) for b in range(-2, 3) for c in range(-2, 3))
                      if 0 < o[0] ** 2 + o[1] ** 2 + o[2] ** 2 <= 4 and o > (0, 0, 0))
_PAD = 2   # grid indices shifted by this, so that no offset borrows from the next packed field
_PAD_KEY = (_PAD << 42) | (_PAD << 21) | _PAD   # the same shift on packed keys


_DELTAS = np.array([(o[0] << 42) + (o[1] << 21) + o[2] for o in _HALF_OFFSETS], np.int64)
#: for each offset, the axis of a 2-voxel step (its pairs are exactly eps apart), else -1
_EXACT_AXIS = np.array([int(np.flatnonzero(o)[0]) if 2 in o or -2 in o else -1 for o in _HALF_OFFSETS], np.int64)


@numba.njit(cache=True)
def _components(keys, centres, eps, deltas, exact_axis):
    """Union-find over the voxels (a hash table of their keys, each padded by ``_PAD_KEY``, finds each
    neighbour), then each component numbered in the order of its smallest key (as Open3D numbers clusters
    of voxels given in key order). Borderline pairs are decided as Open3D's k-d tree (nanoflann) does:
    squared distance strictly below eps², the one non-zero coordinate difference squared in float64."""
    m = len(keys)
    slots, mask, shift = _table(m)
    slot_key = np.full(slots, -1, np.int64)    # keys are ≥ 0: -1 marks an empty slot
    slot_voxel = np.empty(slots, np.int64)
    for i in range(m):
        h = _home(keys[i], shift)
        while slot_key[h] >= 0:
            h = (h + 1) & mask
        slot_key[h] = keys[i]
        slot_voxel[h] = i
    parent = np.arange(m)
    limit = eps * eps
    for i in range(m):
        for o in range(len(deltas)):
            q = keys[i] + deltas[o]
            h = _home(q, shift)
            j = -1
            while slot_key[h] >= 0:
                if slot_key[h] == q:
                    j = slot_voxel[h]
                    break
                h = (h + 1) & mask
            if j < 0:
                continue
            axis = exact_axis[o]
            if axis >= 0:
                d = centres[i, axis] - centres[j, axis]
                if not d * d < limit:
                    continue
            a, b = i, j                             # union, path halving
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            while parent[b] != b:
                parent[b] = parent[parent[b]]
                b = parent[b]
            if a != b:
                parent[max(a, b)] = min(a, b)
    smallest = np.full(m, np.iinfo(np.int64).max)   # per root: its component's smallest key
    root = np.empty(m, np.int64)
    for i in range(m):
        r = i
        while parent[r] != r:
            r = parent[r]
        root[i] = r
        smallest[r] = min(smallest[r], keys[i])
    roots = np.flatnonzero(parent == np.arange(m))
    number = np.empty(m, np.int32)
    order = np.argsort(smallest[roots])
    for k in range(len(order)):
        number[roots[order[k]]] = k
    labels = np.empty(m, np.int32)
    for i in range(m):
        labels[i] = number[root[i]]
    return labels
