"""OctoMap's binary tree (``.bt``) written directly from a set of finest-depth cells, byte for byte as OctoMap.

``write_binary(keys, log_odds, resolution)`` returns exactly what ``octomap.OcTree.writeBinary()`` returns for
an OcTree (16 levels) holding those cells as leaves at the finest depth, each with its log-odds, built by
``updateNode`` (not lazy: OctoMap prunes exactly equal siblings as it updates) — without building the tree
(~0.6 µs a cell in ``updateNodes``). What OctoMap 1.10 does, and this reproduces:

* ``writeBinary`` converts the tree to maximum likelihood (``toMaxLikelihood``: a node is occupied when its
  float log-odds ≥ the float occupancy threshold) and prunes it (``prune``), then ``writeBinaryConst``
  writes a text header (``size`` = nodes of the pruned tree, root included; ``res`` as a C++ stream writes a
  double: ``%g``, 6 significant digits) and, depth first from the root, each inner node's children as two
  bytes: child i (``computeChildIdx``: x bit + 2·y bit + 4·z bit of the key at that level) in bits 2i, 2i+1
  of byte i // 4 (``std::bitset``, bit 0 = least significant): 1 = free leaf, 2 = occupied leaf,
  3 = inner node, 0 = no child (unknown).
* ``prune`` collapses a node whose eight children all exist, are leaves and have equal values (after
  ``toMaxLikelihood``: the same state), level by level from depth 15 up to depth 1 — never the root — and
  stops at the first level where it collapses nothing.
* Before that, the updates themselves prune a node whose eight children are leaves with exactly equal
  log-odds (recursively). Such nodes are leaves already when ``prune`` runs, so they do not count as pruned
  at their level: that matters only for where ``prune`` stops, and is reproduced here (per cell value ids).

The cells are sorted by their Morton code (x lowest bit of each 3-bit digit, top level first: depth-first
order), the levels are built bottom-up (a node's two bytes from its children, collapsed as above), then the
inner nodes are emitted depth first: ~30 ms for 1M cells on one core (a third of it the sort), against
~0.8 s to build the OcTree and write it.
"""
from __future__ import annotations

import numba
import numpy as np

_TREE_DEPTH = 16
_MAX_KEY = (1 << _TREE_DEPTH) - 1
#: The header OctoMap writes (AbstractOccupancyOcTree::writeBinaryConst), then size, res, data.
_HEADER = (b"# Octomap OcTree binary file\n# (feel free to add / change comments, but leave the first line as it "
           b"is!)\n#\nid OcTree\n")
#: Up to 2**_ID_BITS distinct log-odds: value id packed under the Morton code (48 bits), one int64 sort.
_ID_BITS = 15

_FREE = 1        # the 2-bit child codes of writeBinaryNode
_OCCUPIED = 2
_INNER = 3
_ALL_FREE = 0x5555
_ALL_OCCUPIED = 0xAAAA


def _spread_table() -> np.ndarray:
    """Byte b → its 8 bits at every third bit (bit i → bit 3i)."""
    b = np.arange(256, dtype=np.int64)
    return sum(((b >> i) & 1) << (3 * i) for i in range(8)).astype(np.int64)


_SPREAD = _spread_table()


@numba.njit(cache=True, inline="always")
def _slot(b, mask):
    return np.int64((np.uint64(b) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(40)) & mask


@numba.njit(cache=True)
def _value_ids(bits):
    """(value id (N,) int32 of each cell, float32 bit pattern of each id (M,) uint32): equal log-odds (by bit
    pattern, −0 already made +0) share an id, ids in order of first appearance."""
    n = len(bits)
    vid = np.empty(n, np.int32)
    cap = 64
    table = np.full(cap, -1, np.int64)     # open addressing on the bit pattern, −1 = empty, under half load
    table_id = np.empty(cap, np.int32)
    ids = np.empty(cap, np.uint32)         # (count stays under cap / 2)
    count = 0
    last_bits, last_id = np.int64(-1), np.int32(-1)
    for i in range(n):
        b = np.int64(bits[i])
        if b == last_bits:   # neighbouring cells often share their value: no look-up
            vid[i] = last_id
            continue
        mask = cap - 1
        s = _slot(b, mask)
        while table[s] != b and table[s] != -1:
            s = (s + 1) & mask
        if table[s] == b:
            vid[i] = table_id[s]
        else:
            table[s] = b
            table_id[s] = count
            ids[count] = b
            vid[i] = count
            count += 1
            if 2 * count > cap:   # rehash into twice the size
                cap *= 2
                mask = cap - 1
                new = np.full(cap, -1, np.int64)
                new_id = np.empty(cap, np.int32)
                for q in range(len(table)):
                    if table[q] != -1:
                        t = _slot(table[q], mask)
                        while new[t] != -1:
                            t = (t + 1) & mask
                        new[t] = table[q]
                        new_id[t] = table_id[q]
                table, table_id = new, new_id
                ids2 = np.empty(cap, np.uint32)
                ids2[:count] = ids[:count]
                ids = ids2
        last_bits, last_id = b, vid[i]
    return vid, ids[:count]


@numba.njit(cache=True)
def _codes(keys, vid, shift, spread):
    """(Morton code << shift | value id (value id only when shift > 0) per cell, keys all in range).
    Morton digit of each level = x bit + 2·y bit + 4·z bit (computeChildIdx), top level highest."""
    n = len(keys)
    out = np.empty(n, np.int64)
    bad = False
    for i in range(n):
        kx, ky, kz = keys[i, 0], keys[i, 1], keys[i, 2]
        bad |= (kx | ky | kz) < 0 or (kx | ky | kz) > _MAX_KEY
        lo = spread[kx & 255] | (spread[ky & 255] << 1) | (spread[kz & 255] << 2)
        hi = spread[(kx >> 8) & 255] | (spread[(ky >> 8) & 255] << 1) | (spread[(kz >> 8) & 255] << 2)
        m = (hi << 24) | lo
        out[i] = (m << shift) | vid[i] if shift > 0 else m
    return out, not bad


@numba.njit(cache=True, inline="always")
def _top_digit(x):
    """Index (0..15) of the highest nonzero 3-bit digit of x > 0."""
    t = 0
    if x >> 24:
        t += 8
    if x >> (3 * (t + 4)):
        t += 4
    if x >> (3 * (t + 2)):
        t += 2
    if x >> (3 * (t + 1)):
        t += 1
    return t


@numba.njit(cache=True)
def _tree_bytes(codes, shift, vid, id_kind):
    """(node data (uint8), node count) of the pruned maximum-likelihood tree of sorted distinct cells:
    ``codes`` their Morton codes << ``shift``, with their value ids in the low bits when ``shift`` > 0, else
    in ``vid``; ``id_kind`` 1 free / 2 occupied per value id. (empty, −1) when a cell is given twice."""
    n = len(codes)
    # Nodes per level (0 = root … 16 = cells): a cell starts a new node at every level from the one where its
    # code first differs from the previous cell's.
    hist = np.zeros(_TREE_DEPTH + 1, np.int64)
    hist[0] = 1
    for i in range(1, n):
        x = (codes[i] ^ codes[i - 1]) >> shift
        if x == 0:
            return np.empty(0, np.uint8), -1
        hist[_TREE_DEPTH - _top_digit(x)] += 1
    cnt = np.cumsum(hist)
    off = np.zeros(_TREE_DEPTH + 2, np.int64)
    off[1:] = np.cumsum(cnt)
    leaves = off[_TREE_DEPTH]   # nodes of levels 0..15 (the cells themselves are read from ``codes``)
    prefix = np.empty(leaves, np.int64)
    kind = np.empty(leaves, np.uint8)        # 1 free leaf, 2 occupied leaf, 3 inner (after writeBinary's prune)
    loid = np.empty(leaves, np.int32)        # value id of a leaf before toMaxLikelihood (−1: not such a leaf)
    word = np.empty(leaves, np.uint16)       # the children's 2-bit codes (the two bytes written)
    cstart = np.empty(leaves, np.int64)      # index of the first child (cells: leaves + index in codes)
    nch = np.empty(leaves, np.uint8)         # number of children
    mask = (np.int64(1) << shift) - 1
    stopped = False   # prune() has stopped: it collapsed no node at some level below
    n_inner = 0
    for d in range(_TREE_DEPTH - 1, -1, -1):
        c0, c1 = off[d + 1], off[d + 2]
        cells = d == _TREE_DEPTH - 1
        p = off[d] - 1
        pruned = 0
        j = c0
        while j < c1:   # one parent: the run of children sharing prefix >> 3
            pp = (codes[j - c0] >> shift if cells else prefix[j]) >> 3
            p += 1
            prefix[p] = pp
            cstart[p] = j
            w = np.int64(0)
            first = np.int32(-2)
            same = True
            k = 0
            while j < c1:
                if cells:
                    c = codes[j - c0]
                    pre = c >> shift
                    v = np.int32(c & mask) if shift > 0 else vid[j - c0]
                    kd = id_kind[v]
                else:
                    pre = prefix[j]
                    v = loid[j]
                    kd = kind[j]
                if (pre >> 3) != pp:
                    break
                w |= np.int64(kd) << (2 * (pre & 7))
                if k == 0:
                    first = v
                same = same and v == first and v >= 0
                k += 1
                j += 1
            word[p] = w
            nch[p] = k
            if k == 8 and same:
                # Eight leaves of exactly equal log-odds: pruned by the updates already (a leaf, not counted).
                kind[p] = _FREE if w == _ALL_FREE else _OCCUPIED
                loid[p] = first
            elif d >= 1 and not stopped and k == 8 and (w == _ALL_FREE or w == _ALL_OCCUPIED):
                kind[p] = _FREE if w == _ALL_FREE else _OCCUPIED   # collapsed by prune() at depth d
                loid[p] = -1
                pruned += 1
            else:
                kind[p] = _INNER
                loid[p] = -1
                n_inner += 1
        if d >= 1 and pruned == 0:
            stopped = True
    root = 0
    if kind[root] != _INNER:   # (needs all 2**48 cells) a leaf root: no children written
        return np.zeros(2, np.uint8), 1
    out = np.empty(2 * n_inner, np.uint8)
    stack_node = np.empty(_TREE_DEPTH + 1, np.int64)
    stack_next = np.empty(_TREE_DEPTH + 1, np.int64)
    out[0], out[1] = word[root] & 0xFF, word[root] >> 8
    m = 2
    size = 1 + np.int64(nch[root])
    stack_node[0], stack_next[0] = root, cstart[root]
    sp = 1
    while sp > 0:
        node, j = stack_node[sp - 1], stack_next[sp - 1]
        if j == cstart[node] + nch[node]:
            sp -= 1
            continue
        stack_next[sp - 1] = j + 1
        if j < leaves and kind[j] == _INNER:
            out[m], out[m + 1] = word[j] & 0xFF, word[j] >> 8
            m += 2
            size += nch[j]
            stack_node[sp], stack_next[sp] = j, cstart[j]
            sp += 1
    return out[:m], size


def _header(size: int, resolution: float) -> bytes:
    # C++ ``ostream << double`` with default flags: %g, precision 6.
    return _HEADER + f"size {size}\nres {resolution:g}\ndata\n".encode()


def write_binary(keys: np.ndarray, log_odds: np.ndarray, resolution: float,
                 occupancy_threshold_log: float = 0.0) -> bytes:
    """The bytes ``octomap.OcTree(resolution).writeBinary()`` returns for a tree holding these cells.

    ``keys`` (N, 3) integer OcTreeKeys (0..65535: floor(coord / resolution) + 32768), distinct;
    ``log_odds`` (N,) finite, each cell's leaf value as it is (not clamped: the store's values are, as an
    OcTree built by ``updateNode`` clamps them); ``occupancy_threshold_log`` the tree's occupancy threshold
    in log-odds (``getOccupancyThresLog``), compared as OctoMap does, in float32: occupied when ≥ it.
    Raises ValueError on bad shapes, keys out of range, duplicate keys or non-finite log-odds.
    """
    resolution = float(resolution)
    if not (np.isfinite(resolution) and resolution > 0):
        raise ValueError(f"resolution must be a positive number, got {resolution!r}")
    keys = np.asarray(keys)
    lo = np.asarray(log_odds)
    if keys.ndim != 2 or keys.shape[1] != 3 or lo.shape != (len(keys),):
        raise ValueError(f"keys must be (N, 3) and log_odds (N,), got {keys.shape} and {lo.shape}")
    if len(keys) == 0:
        return _header(0, resolution)
    if not np.issubdtype(keys.dtype, np.integer):
        raise ValueError(f"keys must be integers, got {keys.dtype}")
    # +0: −0 and +0 are equal log-odds (float ==), so they must share a value id.
    lo32 = np.asarray(lo, np.float32) + np.float32(0.0)
    if not np.all(np.isfinite(lo32)):
        raise ValueError("log_odds must be finite")
    vid, id_bits = _value_ids(lo32.view(np.uint32))
    # Occupied as OctoMap's isNodeOccupied: float log-odds >= float threshold.
    id_kind = np.where(id_bits.view(np.float32) >= np.float32(occupancy_threshold_log), _OCCUPIED, _FREE)
    shift = _ID_BITS if len(id_bits) <= (1 << _ID_BITS) else 0
    codes, in_range = _codes(np.ascontiguousarray(keys, np.int64), vid, shift, _SPREAD)
    if not in_range:
        raise ValueError(f"keys must be in 0..{_MAX_KEY} (a 16-level OcTree), got {keys.min()}..{keys.max()}")
    if shift:
        codes = np.sort(codes)   # Morton code and value id in one int64: a (SIMD) sort, not an argsort
    else:   # more distinct log-odds than the id bits hold
        order = np.argsort(codes)
        codes, vid = codes[order], vid[order]
    data, size = _tree_bytes(codes, shift, vid, id_kind.astype(np.uint8))
    if size < 0:
        raise ValueError("keys must be distinct (a cell given twice)")
    return _header(int(size), resolution) + data.tobytes()
