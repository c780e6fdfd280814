"""Fuse labelled clouds into an OctoMap by ray casting from each cloud's sensor origin, with a class per cell.

The update of a cloud is computed here, not by OctoMap's ``insertPointCloud`` (about 2 s for 200k points at
1 cm, and ``updateNode`` alone costs ~0.6 µs a cell, ~40 ms for the 60k free cells of one sim frame): a numba
3-D DDA (Amanatides & Woo 1987, the traversal of OctoMap's ``computeRayKeys``) from the sensor origin to each
endpoint updates OctoMap's log-odds (hit/miss, clamping, threshold of the OcTree's defaults) in a voxel-block
store; each cell is updated once per cloud, occupied endpoints winning over free, rays longer than
``max_range_m`` truncated to free-only beams, as OctoMap's ``computeUpdate`` (Hornung 2013 §5.1). The rays
only mark the cells they pass in a byte grid over the cloud's bounding box (deduplication without a look-up
per step); the marked cells are then updated block by block (a full 640×480 frame at 1 cm: ~8 M steps,
~1.6 M free cells, ~35 ms on one core). The OcTree
itself is built from the store when asked for (``tree``, ``to_bytes``, ``occupied_cells``), one
``updateNodes`` batch per log-odds value, pruned as OctoMap prunes; it equals ``insertPointCloud`` of the
prefiltered points cell for cell, bar float ties at cell faces (the twin test bounds them).

Per occupied cell the points' labels are counted over all clouds; a free update that leaves a cell free
clears its votes, so a cell's class is that of the points seen in it while it was an obstacle.

Refused inputs raise (the tree and the votes are left as they were): a cloud not in ``world``
(``InvalidMessage``), a point absurdly far from the sensor or a sensor outside the tree's key range, and a
sensor origin inside an occupied cell (``MappingError``). A cloud with no points is a no-op: it carries
no evidence (a frame without any return is a blind sensor; ``rgbd_to_cloud`` gives it no free beams).
A cloud's ``free_beam_ends`` (pixels without a return, see ``RgbdCloudConfig.no_return_free_m``) are cast
as free-only beams, like truncated ones.
NaN points never get here: ``LabelledCloud`` refuses non-finite values.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import octomap

from harvest.core.header import InvalidMessage
from harvest.mapping.octree_binary import write_binary
from harvest.mapping.types import OccupiedCells
from harvest.perception.types import Label, LabelledCloud

#: OctoMap's key of a coordinate: floor(x / resolution) + 2**15 (tree_max_val of the 16-level tree).
_KEY_OFFSET = 32768
_N_LABELS = int(max(Label)) + 1
_BT_MAGIC = b"# Octomap OcTree binary file"


class MappingError(ValueError):
    """Mapping refused an input; ``reason`` says why. The map that existed is left as it was."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason)


@dataclass(frozen=True, slots=True)
class OctomapConfig:
    resolution_m: float = 0.01   # 1 cm voxels: finer than a stem's diameter, coarse enough to insert fast
    max_range_m: float = 2.5     # beams longer than this are truncated to free-only beams (−1 = full beam)
    prefilter_voxel: bool = True  # one endpoint per voxel before ray casting (same map, fewer rays)
    # A point farther than this from its sensor means a broken pose or wrong units (mm read as m): the whole
    # cloud is refused. ASSUMPTION: 4× the depth range of the RGB-D cameras we use (≤ 2.5 m).
    absurd_range_m: float = 10.0


# ---------------------------------------------------------------------------------------- numba kernels
# The log-odds live in voxel blocks (Nießner 2013 voxel hashing): 8×8×8 cells per block, blocks found by
# their packed key (kx << 32 | ky << 16 | kz of the 16-bit OctoMap key shifted by 3) in an open-addressing
# hash table (linear probing, −1 = empty, kept under half load). Steps along a ray mostly stay in one block,
# so most steps need no hash look-up. NaN log-odds = unknown cell. A cloud is deduplicated in a dense byte
# grid over its box (``_integrate_grid``); a box too large for that falls back to ``stamp``, the last cloud
# that updated a cell (``_integrate_stamped``): each cell is updated once per cloud, occupied endpoints first
# (occupied wins over free). Both give the same log-odds and votes, bit for bit.

_BLOCK = 8
_BLOCK_CELLS = _BLOCK ** 3


@numba.njit(cache=True, inline="always")
def _slot(key, mask):
    h = np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)   # Fibonacci hashing
    return np.int64((h >> np.uint64(29)) & np.uint64(mask))


@numba.njit(cache=True, inline="always")
def _probe(table, key):
    """Linear probing: the slot holding ``key``, or the empty slot where it would go."""
    mask = len(table) - 1
    i = _slot(key, mask)
    while table[i] != key and table[i] != -1:
        i = (i + 1) & mask
    return i


@numba.njit(cache=True)
def _find_or_insert(table, key):
    """(slot of key, whether it was new) — inserts it when absent."""
    i = _probe(table, key)
    if table[i] == key:
        return i, False
    table[i] = key
    return i, True


@numba.njit(cache=True)
def _find(table, key):
    """Slot of key, −1 when absent."""
    i = _probe(table, key)
    return i if table[i] == key else -1


@numba.njit(cache=True, inline="always")
def _key(x, inv_res):
    return np.int64(np.floor(x * inv_res)) + _KEY_OFFSET


@numba.njit(cache=True, inline="always")
def _pack(kx, ky, kz):
    return (kx << 32) | (ky << 16) | kz


@numba.njit(cache=True)
def _grow_table(btab, bidx):
    new = np.full(2 * len(btab), -1, np.int64)
    new_idx = np.empty(len(new), np.int64)
    for i in range(len(btab)):
        if btab[i] != -1:
            j, _ = _find_or_insert(new, btab[i])
            new_idx[j] = bidx[i]
    return new, new_idx


@numba.njit(cache=True, inline="always")
def _cell(kx, ky, kz):
    return (kx & 7) | ((ky & 7) << 3) | ((kz & 7) << 6)


@numba.njit(cache=True, inline="always")
def _first_border(k, step, d, o, res):
    """Ray parameter at which the ray leaves cell k along one axis (OctoMap's tMax initialisation)."""
    if step == 0:
        return np.inf
    return ((k - _KEY_OFFSET + 0.5) * res + step * res * 0.5 - o) / d


@numba.njit(cache=True)
def _alloc_many(s, keys, n):
    """Store ``s`` with the blocks ``keys[:n]`` added where absent (all cells unknown), grown once."""
    btab, bidx, bkeys, lo, stamp, votes, nb = s
    need = nb
    for i in range(n):   # sized by the blocks really new (keys are distinct): no growth for the blocks it has
        need += _find(btab, keys[i]) < 0
    while 2 * need > len(btab):
        btab, bidx = _grow_table(btab, bidx)
    if need > len(bkeys):
        cap = len(bkeys)
        while cap < 2 * need:   # room for as many again: each growth copies the whole store
            cap *= 2
        bkeys2 = np.empty(cap, np.int64)
        bkeys2[:nb] = bkeys[:nb]
        lo2 = np.empty((cap, _BLOCK_CELLS), np.float32)
        lo2[:nb] = lo[:nb]
        # Not zeroed: a block is initialised when allocated (below), and untouched pages cost nothing.
        stamp2 = np.empty((cap, _BLOCK_CELLS), np.int32)
        stamp2[:nb] = stamp[:nb]
        votes2 = np.empty((cap, _BLOCK_CELLS, votes.shape[2]), np.uint8)
        votes2[:nb] = votes[:nb]
        bkeys, lo, stamp, votes = bkeys2, lo2, stamp2, votes2
    for i in range(n):
        j, new = _find_or_insert(btab, keys[i])
        if new:
            bidx[j] = nb
            bkeys[nb] = keys[i]
            lo[nb] = np.nan
            stamp[nb] = 0
            votes[nb] = 0
            nb += 1
    return (btab, bidx, bkeys, lo, stamp, votes, nb)


@numba.njit(cache=True, inline="always")
def _add_key(table, count, key):
    """Insert into a growing hash set: (table, count)."""
    _, new = _find_or_insert(table, key)
    if new:
        count += 1
        if 2 * count > len(table):
            grown = np.full(2 * len(table), -1, np.int64)
            for q in range(len(table)):
                if table[q] != -1:
                    _find_or_insert(grown, table[q])
            table = grown
    return table, count


@numba.njit(cache=True)
def _set_keys(table, count):
    out = np.empty(count, np.int64)
    n = 0
    for q in range(len(table)):
        if table[q] != -1:
            out[n] = table[q]
            n += 1
    return out


@numba.njit(cache=True, inline="always")
def _dda_step(kx, ky, kz, tx, ty, tz, sx, sy, sz, ddx, ddy, ddz):
    """One step of the 3-D DDA (Amanatides & Woo 1987): into the neighbour across the nearest cell face."""
    if tx < ty:
        if tx < tz:
            return kx + sx, ky, kz, tx + ddx, ty, tz
        return kx, ky, kz + sz, tx, ty, tz + ddz
    if ty < tz:
        return kx, ky + sy, kz, tx, ty + ddy, tz
    return kx, ky, kz + sz, tx, ty, tz + ddz


@numba.njit(cache=True)
def _ray_blocks(table, count, ox, oy, oz, ex, ey, ez, bres):
    """The blocks (cells of edge ``bres``) the segment passes through, into a hash set (a coarse DDA)."""
    inv = 1.0 / bres
    kx, ky, kz = np.int64(np.floor(ox * inv)), np.int64(np.floor(oy * inv)), np.int64(np.floor(oz * inv))
    ekx, eky, ekz = np.int64(np.floor(ex * inv)), np.int64(np.floor(ey * inv)), np.int64(np.floor(ez * inv))
    off = _KEY_OFFSET // _BLOCK
    table, count = _add_key(table, count, _pack(kx + off, ky + off, kz + off))
    dx, dy, dz = ex - ox, ey - oy, ez - oz
    length = np.sqrt(dx * dx + dy * dy + dz * dz)
    if length == 0.0:
        return table, count
    dx, dy, dz = dx / length, dy / length, dz / length
    sx = 1 if dx > 0.0 else (-1 if dx < 0.0 else 0)
    sy = 1 if dy > 0.0 else (-1 if dy < 0.0 else 0)
    sz = 1 if dz > 0.0 else (-1 if dz < 0.0 else 0)
    tx = ((kx + 0.5) * bres + sx * bres * 0.5 - ox) / dx if sx != 0 else np.inf
    ty = ((ky + 0.5) * bres + sy * bres * 0.5 - oy) / dy if sy != 0 else np.inf
    tz = ((kz + 0.5) * bres + sz * bres * 0.5 - oz) / dz if sz != 0 else np.inf
    ddx = bres / abs(dx) if sx != 0 else np.inf
    ddy = bres / abs(dy) if sy != 0 else np.inf
    ddz = bres / abs(dz) if sz != 0 else np.inf
    while not (kx == ekx and ky == eky and kz == ekz):
        kx, ky, kz, tx, ty, tz = _dda_step(kx, ky, kz, tx, ty, tz, sx, sy, sz, ddx, ddy, ddz)
        if min(tx, min(ty, tz)) > length + bres:
            break
        table, count = _add_key(table, count, _pack(kx + off, ky + off, kz + off))
    return table, count


@numba.njit(cache=True, inline="always")
def _vote(votes, b, c, lab):
    """One label vote for an occupied cell; at 255 every count of the cell halves (uint8, ratios kept)."""
    if votes[b, c, lab] == 255:
        for q in range(votes.shape[2]):
            votes[b, c, q] //= 2
    votes[b, c, lab] += 1


@numba.njit(cache=True, inline="always")
def _ray_start(ox, oy, oz, ex, ey, ez, res, inv_res):
    """The DDA's start for a ray (Amanatides & Woo 1987): the origin's and the end's cells, the length, the
    step signs, the distances to the first borders and between borders per axis. Shared by both casts."""
    kx, ky, kz = _key(ox, inv_res), _key(oy, inv_res), _key(oz, inv_res)
    ekx, eky, ekz = _key(ex, inv_res), _key(ey, inv_res), _key(ez, inv_res)
    dx, dy, dz = ex - ox, ey - oy, ez - oz
    length = np.sqrt(dx * dx + dy * dy + dz * dz)
    if kx == ekx and ky == eky and kz == ekz:   # no cell to cross (and length may be 0)
        return kx, ky, kz, ekx, eky, ekz, length, 0, 0, 0, np.inf, np.inf, np.inf, np.inf, np.inf, np.inf
    dx, dy, dz = dx / length, dy / length, dz / length
    sx = 1 if dx > 0.0 else (-1 if dx < 0.0 else 0)
    sy = 1 if dy > 0.0 else (-1 if dy < 0.0 else 0)
    sz = 1 if dz > 0.0 else (-1 if dz < 0.0 else 0)
    tx = _first_border(kx, sx, dx, ox, res)
    ty = _first_border(ky, sy, dy, oy, res)
    tz = _first_border(kz, sz, dz, oz, res)
    ddx = res / abs(dx) if sx != 0 else np.inf
    ddy = res / abs(dy) if sy != 0 else np.inf
    ddz = res / abs(dz) if sz != 0 else np.inf
    return kx, ky, kz, ekx, eky, ekz, length, sx, sy, sz, tx, ty, tz, ddx, ddy, ddz


@numba.njit(cache=True)
def _cast(btab, bidx, lo, stamp, votes, frame, ox, oy, oz, ex, ey, ez, res, inv_res, miss, lmin, lmax):
    """OctoMap's computeRayKeys (Amanatides & Woo 1987): a free update of the cells from the origin's up to,
    not including, the end's (the origin's included unless it is the end's); each cell once per cloud, and a
    cell this turns free loses its votes. Returns the key of a block missing from the store (the ray stops
    there, to be cast again once it is allocated), or −1."""
    kx, ky, kz, ekx, eky, ekz, length, sx, sy, sz, tx, ty, tz, ddx, ddy, ddz = _ray_start(ox, oy, oz, ex, ey, ez,
                                                                                          res, inv_res)
    if kx == ekx and ky == eky and kz == ekz:
        return np.int64(-1)
    bk = np.int64(-2)
    b = 0
    first = True
    while True:
        if not first:
            kx, ky, kz, tx, ty, tz = _dda_step(kx, ky, kz, tx, ty, tz, sx, sy, sz, ddx, ddy, ddz)
            if kx == ekx and ky == eky and kz == ekz:
                break
            if min(tx, min(ty, tz)) > length:   # numerical error: stepped past the end without meeting its cell
                break
        first = False
        nbk = _pack(kx >> 3, ky >> 3, kz >> 3)
        if nbk != bk:
            bk = nbk
            j = _find(btab, bk)
            if j < 0:
                return bk
            b = bidx[j]
        c = _cell(kx, ky, kz)
        if stamp[b, c] != frame:
            stamp[b, c] = frame
            old = lo[b, c]
            was = 0.0 if np.isnan(old) else old
            new = min(max(was + miss, lmin), lmax)
            lo[b, c] = new
            if was >= 0.0 and new < 0.0:
                for q in range(votes.shape[2]):
                    votes[b, c, q] = 0
    return np.int64(-1)


#: Cells a cloud's bounding box (padded, at map resolution) may have for the cloud to be deduplicated in a
#: dense byte grid over that box (64 MB at most, for the time of an insert; an RGB-D frustum to 2.5 m at
#: 1 cm has ~27 M); a larger box (a far-reaching sensor, a fine resolution) takes the slower path (~3×) that
#: deduplicates by per-cell stamps in the store. Read at each insert (a test lowers it to force that path).
_GRID_MAX_CELLS = 1 << 26

# Bits of a cell of the dense grid: endpoint of this cloud, on some ray of it, a truncated end already cast.
_G_HIT = 1
_G_FREE = 2
_G_TRUNC = 4


@numba.njit(cache=True)
def _integrate(s, frame, points, labels, origin, res, max_range, prefilter, hit, miss, lmin, lmax, n_hits,
               grid_max):
    """OctoMap's computeUpdate and the log-odds update of one cloud into store ``s``: returns (store, rays).

    Endpoints within ``max_range`` get one hit per cell and their labels' votes (while the cell is
    occupied; counts saturate at 255 by halving the cell's counts); rays longer are truncated to free-only
    beams. With ``prefilter`` only the first point of each endpoint cell (or truncated end's cell) is cast.
    Points from index ``n_hits`` on are the ends of beams that returned nothing: free-only beams, like
    truncated ones. Clouds whose bounding box has at most ``grid_max`` cells are deduplicated in a dense
    grid over it (``_integrate_grid``), others by the store's stamps (``_integrate_stamped``): the same update.
    """
    inv_res = 1.0 / res
    ox, oy, oz = origin[0], origin[1], origin[2]
    n = len(points)
    ends = np.empty((n, 3))
    keys = np.empty(n, np.int64)            # per point: the packed key of its end's cell
    truncated = np.empty(n, np.bool_)       # per point: a free-only beam (no endpoint)
    lox = hix = _key(ox, inv_res)
    loy = hiy = _key(oy, inv_res)
    loz = hiz = _key(oz, inv_res)
    for i in range(n):
        px, py, pz = np.float64(points[i, 0]), np.float64(points[i, 1]), np.float64(points[i, 2])
        dx, dy, dz = px - ox, py - oy, pz - oz
        dist = np.sqrt(dx * dx + dy * dy + dz * dz)
        beyond = max_range >= 0.0 and dist > max_range
        truncated[i] = beyond or i >= n_hits
        if beyond:   # beyond max range: a free-only beam to the max-range point, no endpoint
            sc = max_range / dist
            px, py, pz = ox + dx * sc, oy + dy * sc, oz + dz * sc
        kx, ky, kz = _key(px, inv_res), _key(py, inv_res), _key(pz, inv_res)
        keys[i] = _pack(kx, ky, kz)
        ends[i, 0], ends[i, 1], ends[i, 2] = px, py, pz
        lox, hix = min(lox, kx), max(hix, kx)
        loy, hiy = min(loy, ky), max(hiy, ky)
        loz, hiz = min(loz, kz), max(hiz, kz)
    # The box of the origin's and the ends' cells, two cells of margin (a ray stepping past its end's cell
    # by float error stays inside), aligned to the store's blocks.
    x0, y0, z0 = ((lox - 2) >> 3) << 3, ((loy - 2) >> 3) << 3, ((loz - 2) >> 3) << 3
    nx = ((((hix + 2) >> 3) + 1) << 3) - x0
    ny = ((((hiy + 2) >> 3) + 1) << 3) - y0
    nz = ((((hiz + 2) >> 3) + 1) << 3) - z0
    if nx * ny * nz <= grid_max:
        return _integrate_grid(s, ends, keys, truncated, labels, origin, res, prefilter, hit, miss, lmin, lmax,
                               x0, y0, z0, nx, ny, nz)
    return _integrate_stamped(s, frame, ends, keys, truncated, labels, origin, res, prefilter, hit, miss, lmin,
                              lmax)


@numba.njit(cache=True)
def _cast_grid(grid, ox, oy, oz, ex, ey, ez, res, inv_res, x0, y0, z0, ny, nz):
    """``_cast`` into the dense grid (origin ``x0, y0, z0``, ``ny × nz`` cells a plane): marks the cells the
    ray passes (the same traversal, the same stops) with ``_G_FREE``; the update comes later, once per cell."""
    kx, ky, kz, ekx, eky, ekz, length, sx, sy, sz, tx, ty, tz, ddx, ddy, ddz = _ray_start(ox, oy, oz, ex, ey, ez,
                                                                                          res, inv_res)
    if kx == ekx and ky == eky and kz == ekz:
        return
    syz = ny * nz
    g = (kx - x0) * syz + (ky - y0) * nz + (kz - z0)
    end = (ekx - x0) * syz + (eky - y0) * nz + (ekz - z0)
    gx, gy, gz = sx * syz, sy * nz, sz
    grid[g] |= _G_FREE
    # Each step moves one cell along one axis towards the end: its cell is reached in exactly the keys'
    # Manhattan distance of steps; two more bound a ray that float error carries past it (inside the margin).
    for _ in range(abs(ekx - kx) + abs(eky - ky) + abs(ekz - kz) + 2):
        if tx < ty:
            if tx < tz:
                g += gx
                tx += ddx
            else:
                g += gz
                tz += ddz
        elif ty < tz:
            g += gy
            ty += ddy
        else:
            g += gz
            tz += ddz
        if g == end:
            break
        if min(tx, min(ty, tz)) > length:   # numerical error: stepped past the end without meeting its cell
            break
        grid[g] |= _G_FREE


@numba.njit(cache=True)
def _integrate_grid(s, ends, keys, truncated, labels, origin, res, prefilter, hit, miss, lmin, lmax,
                    x0, y0, z0, nx, ny, nz):
    """The update of ``_integrate`` with a byte per cell of the cloud's box (origin ``x0, y0, z0`` in keys,
    ``nx × ny × nz`` cells, block-aligned): rays mark the cells they pass, endpoints theirs, then each marked
    cell is updated once, block by block (an endpoint's cell a hit, occupied winning, any other a miss),
    then the endpoints' votes in point order. Returns (store, rays)."""
    inv_res = 1.0 / res
    ox, oy, oz = origin[0], origin[1], origin[2]
    syz = ny * nz
    grid = np.zeros(nx * syz, np.uint8)
    nrays = 0
    for i in range(len(keys)):
        k = keys[i]
        g = ((k >> 32) - x0) * syz + (((k >> 16) & 0xFFFF) - y0) * nz + ((k & 0xFFFF) - z0)
        bit = _G_TRUNC if truncated[i] else _G_HIT
        seen = grid[g] & bit
        grid[g] |= bit
        if seen and prefilter:   # not the first point of its cell: same map, no ray
            continue
        nrays += 1
        _cast_grid(grid, ox, oy, oz, ends[i, 0], ends[i, 1], ends[i, 2], res, inv_res, x0, y0, z0, ny, nz)
    # The blocks with a marked cell (eight cells along z are one uint64 of the grid).
    bnx, bny, bnz = nx >> 3, ny >> 3, nz >> 3
    words = grid.view(np.uint64)
    marked = np.uint64(0x0303030303030303)   # _G_HIT | _G_FREE in each byte
    bkeys = np.empty(bnx * bny * bnz, np.int64)
    bgrid = np.empty(bnx * bny * bnz, np.int64)   # their index in the grid's blocks
    nb = 0
    for bx in range(bnx):
        for by in range(bny):
            for bz in range(bnz):
                acc = np.uint64(0)
                for cx in range(8):
                    row = ((bx << 3) + cx) * syz + (bz << 3)
                    for cy in range(8):
                        acc |= words[(row + ((by << 3) + cy) * nz) >> 3]
                if acc & marked:
                    bkeys[nb] = _pack((x0 >> 3) + bx, (y0 >> 3) + by, (z0 >> 3) + bz)
                    bgrid[nb] = (bx * bny + by) * bnz + bz
                    nb += 1
    s = _alloc_many(s, bkeys, nb)
    btab, bidx, lo, votes = s[0], s[1], s[3], s[5]
    blocks = np.full(bnx * bny * bnz, -1, np.int64)   # grid block → store block
    for q in range(nb):
        b = bidx[_find(btab, bkeys[q])]
        gb = bgrid[q]
        blocks[gb] = b
        bx, by, bz = gb // (bny * bnz), (gb // bnz) % bny, gb % bnz
        for cx in range(8):
            for cy in range(8):
                row = ((bx << 3) + cx) * syz + ((by << 3) + cy) * nz + (bz << 3)
                if (words[row >> 3] & marked) == 0:   # eight cells untouched by this cloud
                    continue
                for cz in range(8):
                    v = grid[row + cz]
                    if (v & (_G_HIT | _G_FREE)) == 0:
                        continue
                    c = cx | (cy << 3) | (cz << 6)
                    old = lo[b, c]
                    was = 0.0 if np.isnan(old) else old
                    if v & _G_HIT:   # occupied wins over free
                        lo[b, c] = min(max(was + hit, lmin), lmax)
                    else:
                        new = min(max(was + miss, lmin), lmax)
                        lo[b, c] = new
                        if was >= 0.0 and new < 0.0:
                            for lab in range(votes.shape[2]):
                                votes[b, c, lab] = 0
    for i in range(len(keys)):
        if truncated[i]:
            continue
        k = keys[i]
        kx, ky, kz = k >> 32, (k >> 16) & 0xFFFF, k & 0xFFFF
        b = blocks[(((kx - x0) >> 3) * bny + ((ky - y0) >> 3)) * bnz + ((kz - z0) >> 3)]
        c = _cell(kx, ky, kz)
        if lo[b, c] >= 0.0:
            _vote(votes, b, c, labels[i])
    return s, nrays


@numba.njit(cache=True)
def _integrate_stamped(s, frame, ends, keys, truncated, labels, origin, res, prefilter, hit, miss, lmin, lmax):
    """The update of ``_integrate`` for any box: endpoint cells deduplicated in a hash set, blocks allocated
    before the update (endpoints' blocks and a coarse DDA of the rays), so the fine loops run on fixed
    arrays, each cell updated once per cloud by its ``stamp``. Returns (store, rays)."""
    inv_res = 1.0 / res
    ox, oy, oz = origin[0], origin[1], origin[2]
    n = len(keys)
    ctab = np.full(1 << 12, -1, np.int64)   # endpoint cells (and truncated ends' cells) seen in this cloud
    ccount = 0
    hits = np.empty(n, np.int64)             # per point: its endpoint cell key, −1 when truncated
    cast = np.zeros(n, np.bool_)
    first = np.zeros(n, np.bool_)            # the first point of its cell in this cloud
    last = np.int64(-1)
    for i in range(n):
        k = keys[i]
        # Truncated ends are told apart from endpoints by bit 62 (keys are 48 bits).
        tagged = k | (np.int64(1) << 62) if truncated[i] else k
        if tagged != last:   # neighbouring pixels mostly share a cell: no look-up needed
            before = ccount
            ctab, ccount = _add_key(ctab, ccount, tagged)
            first[i] = ccount > before
            last = tagged
        cast[i] = first[i] or not prefilter
        hits[i] = -1 if truncated[i] else k
    btab_new = np.full(1 << 10, -1, np.int64)
    bcount = 0
    bres = res * _BLOCK
    for i in range(n):
        if hits[i] >= 0 and first[i]:
            k = hits[i]
            btab_new, bcount = _add_key(btab_new, bcount, _pack(k >> 35, ((k >> 16) & 0xFFFF) >> 3, (k & 0xFFFF) >> 3))
        if cast[i]:
            btab_new, bcount = _ray_blocks(btab_new, bcount, ox, oy, oz, ends[i, 0], ends[i, 1], ends[i, 2], bres)
    s = _alloc_many(s, _set_keys(btab_new, bcount), bcount)
    btab, bidx, lo, stamp, votes = s[0], s[1], s[3], s[4], s[5]
    # Occupied endpoints first: a cell hit in this cloud is not freed by it (occupied wins).
    bk = np.int64(-1)
    b = 0
    for i in range(n):
        k = hits[i]
        if k < 0:
            continue
        kx, ky, kz = k >> 32, (k >> 16) & 0xFFFF, k & 0xFFFF
        nbk = _pack(kx >> 3, ky >> 3, kz >> 3)
        if nbk != bk:
            bk = nbk
            b = bidx[_find(btab, bk)]
        c = _cell(kx, ky, kz)
        if stamp[b, c] != frame:
            stamp[b, c] = frame
            old = lo[b, c]
            lo[b, c] = min(max((0.0 if np.isnan(old) else old) + hit, lmin), lmax)
        if lo[b, c] >= 0.0:
            _vote(votes, b, c, labels[i])
    nrays = 0
    for i in range(n):
        if not cast[i]:
            continue
        nrays += 1
        while True:   # a block the coarse DDA missed (a float tie at a block face): allocate it, cast again
            missing = _cast(btab, bidx, lo, stamp, votes, frame, ox, oy, oz, ends[i, 0], ends[i, 1], ends[i, 2],
                            res, inv_res, miss, lmin, lmax)
            if missing < 0:
                break
            s = _alloc_many(s, np.array([missing]), 1)
            btab, bidx, lo, stamp, votes = s[0], s[1], s[3], s[4], s[5]
    return s, nrays


@numba.njit(cache=True)
def _known(s):
    """(packed keys, log-odds) of every known cell of the store."""
    bkeys, lo, nb = s[2], s[3], s[6]
    n = 0
    for b in range(nb):
        for c in range(_BLOCK_CELLS):
            if not np.isnan(lo[b, c]):
                n += 1
    keys = np.empty(n, np.int64)
    vals = np.empty(n, np.float32)
    n = 0
    for b in range(nb):
        bx, by, bz = (bkeys[b] >> 32) << 3, ((bkeys[b] >> 16) & 0xFFFF) << 3, (bkeys[b] & 0xFFFF) << 3
        for c in range(_BLOCK_CELLS):
            if not np.isnan(lo[b, c]):
                keys[n] = _pack(bx | (c & 7), by | ((c >> 3) & 7), bz | (c >> 6))
                vals[n] = lo[b, c]
                n += 1
    return keys, vals


@numba.njit(cache=True)
def _lookup(s, keys):
    """(log-odds (N,) float32, NaN = unknown; votes (N, n_labels) int64) of packed cell keys."""
    btab, bidx, lo, votes = s[0], s[1], s[3], s[5]
    out_lo = np.full(len(keys), np.nan, np.float32)
    out_votes = np.zeros((len(keys), votes.shape[2]), np.int64)
    for i in range(len(keys)):
        k = keys[i]
        kx, ky, kz = k >> 32, (k >> 16) & 0xFFFF, k & 0xFFFF
        j = _find(btab, _pack(kx >> 3, ky >> 3, kz >> 3))
        if j >= 0:
            b = bidx[j]
            c = _cell(kx, ky, kz)
            out_lo[i] = lo[b, c]
            out_votes[i] = votes[b, c]
    return out_lo, out_votes


def _empty_store(n_blocks: int = 64):
    """An empty block store: (table, table → block, block keys, log-odds, stamps, votes, block count)."""
    return (np.full(4 * n_blocks, -1, np.int64), np.zeros(4 * n_blocks, np.int64), np.zeros(n_blocks, np.int64),
            np.full((n_blocks, _BLOCK_CELLS), np.nan, np.float32), np.zeros((n_blocks, _BLOCK_CELLS), np.int32),
            np.zeros((n_blocks, _BLOCK_CELLS, _N_LABELS), np.uint8), 0)


@numba.njit(cache=True)
def _far_points(points, origin, limit):
    """(number of points farther than ``limit`` from ``origin``, the largest distance)."""
    n, worst = 0, 0.0
    for i in range(len(points)):
        dx = np.float64(points[i, 0]) - origin[0]
        dy = np.float64(points[i, 1]) - origin[1]
        dz = np.float64(points[i, 2]) - origin[2]
        d = np.sqrt(dx * dx + dy * dy + dz * dz)
        worst = max(worst, d)
        n += d > limit
    return n, worst


def _morton(keys: np.ndarray) -> np.ndarray:
    """(N,) depth-first order of (N, 3) OctoMap keys: bits interleaved from the top, x lowest (child index
    x + 2y + 4z), so that sorting by it is the order OctoMap's leaf iterator visits the cells."""
    code = np.zeros(len(keys), np.int64)
    for b in range(16):
        for axis in range(3):
            code |= ((keys[:, axis] >> b) & 1) << (3 * b + axis)
    return code


def _occupied_leaves(keys: np.ndarray, values: np.ndarray, threshold_log: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The occupied leaves of the OcTree :meth:`OctomapFusion.tree` builds, from the store alone: min-corner
    keys (M, 3), levels (M,) (a leaf of level L spans 2^L cells) and log-odds, in the tree's leaf order.

    That tree is built by non-lazy ``updateNodes``, which collapses eight sibling leaves of exactly equal
    log-odds into their parent, recursively up to the root's children. Only occupied cells can make an
    occupied leaf, so the free cells (most of them) need not be looked at."""
    occ = values.astype(np.float32) >= np.float32(threshold_log)
    cur, val = keys[occ].astype(np.int64), values[occ].astype(np.float32)   # keys at the current level
    done_k, done_l, done_v = [], [], []
    for level in range(15):                 # a merge at this level makes a node of level + 1 (root: 16)
        if len(cur) == 0:
            break
        parent = cur >> 1
        pid = (parent[:, 0] << 32) | (parent[:, 1] << 16) | parent[:, 2]
        order = np.lexsort((val, pid))
        cur, val, pid = cur[order], val[order], pid[order]
        starts = np.flatnonzero(np.r_[True, pid[1:] != pid[:-1]])
        sizes = np.diff(np.r_[starts, len(pid)])
        first = val[starts]
        last = val[starts + sizes - 1]                    # a group sorted by value: all equal iff first == last
        merge = (sizes == 8) & (first == last)
        in_merge = np.repeat(merge, sizes)
        done_k.append(cur[~in_merge] << level)
        done_l.append(np.full(int((~in_merge).sum()), level, np.int64))
        done_v.append(val[~in_merge])
        cur, val = cur[starts[merge]] >> 1, first[merge]
    else:
        level = 15
    if len(cur):
        done_k.append(cur << level)
        done_l.append(np.full(len(cur), level, np.int64))
        done_v.append(val)
    if not done_k:
        return np.empty((0, 3), np.int64), np.empty(0, np.int64), np.empty(0, np.float32)
    k, lv, v = np.concatenate(done_k), np.concatenate(done_l), np.concatenate(done_v)
    order = np.argsort(_morton(k), kind="stable")
    return k[order], lv[order], v[order]


def _leaf_geometry(corner_keys: np.ndarray, levels: np.ndarray, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres (M, 3) and edge lengths (M,) of leaves as OctoMap's iterator reports them: ``keyToCoord`` in
    double, stored in a float32 point; ``getSize`` = resolution · 2^level."""
    size = resolution * (1 << levels).astype(np.float64)
    cells = ((corner_keys - _KEY_OFFSET) >> levels[:, None]).astype(np.float64)
    centres = ((cells + 0.5) * size[:, None]).astype(np.float32).astype(np.float64)
    return centres, size


@numba.njit(cache=True)
def _unpack_kernel(packed, out):
    for i in range(packed.shape[0]):
        k = packed[i]
        out[i, 0] = (k >> 32) & 0xFFFF
        out[i, 1] = (k >> 16) & 0xFFFF
        out[i, 2] = k & 0xFFFF


def _unpack(packed: np.ndarray) -> np.ndarray:
    """(N,) packed keys → (N, 3) int64 OctoMap keys (one pass: a map's millions of known cells)."""
    packed = np.ascontiguousarray(packed, np.int64)
    out = np.empty((len(packed), 3), np.int64)
    _unpack_kernel(packed, out)
    return out


def _key_centres(packed: np.ndarray, res: float) -> np.ndarray:
    """Cell centres (N, 3) float64 of packed keys (OctoMap's keyToCoord)."""
    return np.ascontiguousarray((_unpack(packed) - _KEY_OFFSET + 0.5) * res)


def _pack_keys(keys: np.ndarray) -> np.ndarray:
    return (keys[:, 0] << 32) | (keys[:, 1] << 16) | keys[:, 2]


def read_octree(bt: bytes) -> octomap.OcTree:
    """An OcTree from OctoMap binary (``.bt``) bytes, as ``ObstacleMap.octree_bt`` holds; MappingError when the
    bytes are not an OcTree binary, the header is bad, or the node data is truncated or damaged."""
    if not isinstance(bt, (bytes, bytearray)):
        raise MappingError(f"octree blob must be bytes, got {type(bt).__name__}")
    bt = bytes(bt)
    if not bt.startswith(_BT_MAGIC):
        # Checked first: octomap-python would take any other bytes for a file name.
        raise MappingError(f"octree blob is not an OctoMap binary tree: starts with {bt[:28]!r}")
    header, sep, _ = bt.partition(b"\ndata\n")
    if not sep:
        raise MappingError("octree blob has no 'data' line: the header is truncated or damaged")
    fields = dict(line.split(b" ", 1) for line in header.split(b"\n")[1:] if line and not line.startswith(b"#")
                  and b" " in line)
    if fields.get(b"id") != b"OcTree":
        raise MappingError(f"octree blob holds tree type {fields.get(b'id')!r}, expected b'OcTree'")
    try:
        res = float(fields.get(b"res", b""))
    except ValueError:
        res = float("nan")
    if not (np.isfinite(res) and res > 0):
        raise MappingError(f"octree blob has resolution {fields.get(b'res')!r}, expected a positive number")
    tree = octomap.OcTree(res)
    if not tree.readBinary(bt):
        raise MappingError("octree blob is corrupt: OctoMap could not read its node data (truncated or damaged)")
    return tree


class OctomapFusion:
    """Accumulates clouds into OctoMap log-odds with a class per occupied cell. ``tree`` is the OcTree of the
    cells (built from the store when asked, then kept until the next insert), ``to_bytes`` its ``.bt`` body
    for ObstacleMap, ``occupied_cells`` its classed occupied leaves.

    Hit, miss, clamping and threshold are OctoMap's defaults (Hornung 2013 §5.1: p_hit 0.7, p_miss 0.4,
    clamping 0.12 / 0.97, occupied at p ≥ 0.5), taken from a fresh OcTree so the store and the tree agree.
    """

    def __init__(self, config: OctomapConfig = OctomapConfig()):
        self.config = config
        probe = octomap.OcTree(config.resolution_m)
        self._hit, self._miss = probe.getProbHitLog(), probe.getProbMissLog()
        self._lmin, self._lmax = probe.getClampingThresMinLog(), probe.getClampingThresMaxLog()
        self._occ_thres_log = probe.getOccupancyThresLog()
        self._store = _empty_store()
        self._frame = 0
        self._tree: octomap.OcTree | None = probe

    @property
    def tree(self) -> octomap.OcTree:
        """The OcTree of every known cell (each with the log-odds OctoMap's own updates give), pruned."""
        if self._tree is None:
            tree = octomap.OcTree(self.config.resolution_m)
            keys, values = _known(self._store)
            # A new node starts at log-odds 0: an update by v sets it to v. One batch per distinct value.
            order = np.argsort(values, kind="stable")
            keys, values = keys[order], values[order]
            starts = np.flatnonzero(np.r_[True, values[1:] != values[:-1]])
            for a, b in zip(starts, np.r_[starts[1:], len(values)]):
                tree.updateNodes(_key_centres(keys[a:b], self.config.resolution_m), float(values[a]), False)
            tree.updateInnerOccupancy()
            self._tree = tree
        return self._tree

    @property
    def frames(self) -> int:
        """Clouds fused so far (refused and empty ones not counted)."""
        return self._frame

    def log_odds_at(self, points: np.ndarray) -> np.ndarray:
        """Log-odds (N,) float32 of the cells holding ``points`` (N, 3) m; NaN where unknown."""
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        keys = np.floor(pts / self.config.resolution_m).astype(np.int64) + _KEY_OFFSET
        return _lookup(self._store, _pack_keys(keys))[0]

    def check(self, cloud: LabelledCloud) -> None:
        """Raise (InvalidMessage or MappingError, with the reason) when ``insert`` would refuse the cloud."""
        c = self.config
        if cloud.header.frame_id != "world":
            raise InvalidMessage("LabelledCloud", "header.frame_id",
                                 f"mapping fuses clouds in 'world', got '{cloud.header.frame_id}'")
        origin = cloud.sensor_origin
        half_extent = _KEY_OFFSET * c.resolution_m
        if np.max(np.abs(origin)) + c.absurd_range_m >= half_extent:
            raise MappingError(f"sensor origin {origin.tolist()} is outside the octree's extent "
                               f"(±{half_extent:.1f} m less {c.absurd_range_m} m of range)")
        if len(cloud) == 0:
            return
        n_far, farthest = _far_points(np.concatenate([cloud.points, cloud.free_beam_ends]), origin, c.absurd_range_m)
        if n_far:
            raise MappingError(f"{n_far} of {len(cloud)} points are farther than {c.absurd_range_m} m from "
                               f"the sensor (up to {farthest:.3g} m): wrong units or a broken pose")
        if self.log_odds_at(origin)[0] >= 0.0:   # NaN (unknown) compares False
            raise MappingError(f"sensor origin {np.round(origin, 4).tolist()} lies in an occupied cell of the map: "
                               "the sensor cannot be inside an obstacle (wrong pose, or the map is wrong)")

    def insert(self, cloud: LabelledCloud) -> int:
        """Insert the cloud's points as beam endpoints from its sensor origin; returns rays cast.

        Refuses (raises, the map unchanged) what :meth:`check` refuses; an empty cloud is a no-op.
        """
        self.check(cloud)
        if len(cloud) == 0:
            return 0
        c = self.config
        # Beams without a return go after the endpoints, free-only (endpoints win). Always a fresh array: a
        # message's arrays are read-only, and numba compiles a second kernel (seconds, mid-scan) for those.
        free = cloud.free_beam_ends
        points = np.concatenate([cloud.points, free])
        labels = np.concatenate([cloud.labels, np.zeros(len(free), cloud.labels.dtype)])
        self._store, rays = _integrate(self._store, self._frame + 1, points, labels, cloud.sensor_origin,
                                       c.resolution_m, float(c.max_range_m), c.prefilter_voxel, self._hit,
                                       self._miss, self._lmin, self._lmax, len(cloud), _GRID_MAX_CELLS)
        self._frame += 1
        self._tree = None
        return int(rays)

    def occupied_cells(self) -> OccupiedCells:
        """Every occupied leaf of :meth:`tree` (pruned leaves are larger) with the label seen most in it (OTHER
        when none was); a pruned leaf pools the votes of the cells it covers. Computed from the store, without
        building the tree (the same leaves, in the same order: tested against it)."""
        keys, values = _known(self._store)
        occupied = values >= np.float32(self._occ_thres_log)    # only occupied cells make occupied leaves
        corner, levels, _ = _occupied_leaves(_unpack(keys[occupied]), values[occupied], self._occ_thres_log)
        if not len(corner):
            return OccupiedCells.empty()
        res = self.config.resolution_m
        centres_a, sizes_a = _leaf_geometry(corner, levels, res)
        counts = np.zeros((len(sizes_a), _N_LABELS), np.int64)
        cells_per_edge = np.int64(1) << levels
        for m in np.unique(cells_per_edge):
            sel = np.flatnonzero(cells_per_edge == m)
            offs = np.stack(np.meshgrid(*(np.arange(m),) * 3, indexing="ij"), axis=-1).reshape(-1, 3)
            cell_keys = (corner[sel][:, None, :] + offs[None]).reshape(-1, 3)
            votes = _lookup(self._store, _pack_keys(cell_keys))[1]
            counts[sel] = votes.reshape(len(sel), -1, _N_LABELS).sum(axis=1)
        # argmax takes the first of equal counts: no votes at all gives OTHER (0).
        return OccupiedCells(centres_a, sizes_a, np.argmax(counts, axis=1).astype(np.uint8))

    def occupied_centres(self) -> np.ndarray:
        """Centres (M, 3) of occupied leaves."""
        occupied, _ = self.tree.extractPointCloud()
        return np.asarray(occupied, np.float64).reshape(-1, 3)

    def to_bytes(self) -> bytes:
        """The map as OctoMap binary (``.bt``), written straight from the store (:mod:`octree_binary`): the
        same bytes as OctoMap's ``writeBinary`` of :meth:`tree` (tested), without building the tree, which
        costs about 0.6 µs a cell in octomap-python (0.8 s for a scanned row, against 60 ms)."""
        keys, values = _known(self._store)
        return write_binary(_unpack(keys), values, self.config.resolution_m, self._occ_thres_log)
