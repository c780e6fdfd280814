"""A* in a discretised configuration space with orthogonal and diagonal expansion (Van Henten et al. 2009
§2.2.1, Fig. 2): every one of the 3^n − 1 neighbours of a node, edge cost the weighted norm of Eq. 2.

The grid is anchored at the start configuration (so the start is a node) with one step per joint type
(:class:`GridConfig`); the collision grid is computed vectorised before the search, link by link (link k
depends only on joints 1..k) and once per 360° of an R joint. A move between two neighbouring free nodes
is taken to be free (the paper's grid search, Fig. 2). The goal configurations are continuous (from IK):
the free corners of the grid cell around each are goal nodes, and the last step from the corner to the
exact goal is added to the path. Each goal carries a terminal cost (Eq. 9's dexterity term) so that the
search returns the best path *and* goal solution under Eq. 9. The heuristic, the weighted straight-line
distance to the nearest exact goal plus its terminal cost, is admissible and consistent (triangle
inequality of the weighted norm).
"""
from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass

import numpy as np
from numba import njit

from harvest.experiments.design_kinematics import Chain


@dataclass(frozen=True)
class GridConfig:
    """Resolution of the configuration-space grid. ASSUMED: the paper gives none; 5° and 10 mm keep one
    A* search (≤ 145³ nodes for RRR over ±360°) well under a second. ``rotation_step_deg`` must divide 360."""

    rotation_step_deg: float = 5.0
    translation_step_mm: float = 10.0


@dataclass(frozen=True)
class Grid:
    """Axes of the grid: node j of joint i is ``origin[i] + j * step[i]``; ``shape`` nodes per joint."""

    origin: np.ndarray
    step: np.ndarray
    shape: tuple[int, ...]
    period: tuple[int, ...]      # nodes per 360° of an R joint (0: not periodic)

    def values(self, index) -> np.ndarray:
        return self.origin + np.asarray(index) * self.step


@dataclass(frozen=True)
class SearchResult:
    """The path (k, n) from start to the exact goal (``None``: no collision-free path), its Eq. 2 length,
    which goal it ends at, and how many nodes the search expanded."""

    path: np.ndarray | None
    path_length: float
    goal_index: int
    expanded: int


def build_grid(chain: Chain, start: np.ndarray, config: GridConfig) -> Grid:
    """The grid anchored at ``start`` covering each joint's limits."""
    origin, step, shape, period = [], [], [], []
    for i, t in enumerate(chain.types):
        s = config.rotation_step_deg if t == "R" else config.translation_step_mm
        lo, hi = chain.lower[i], chain.upper[i]
        if not lo - 1e-9 <= start[i] <= hi + 1e-9:
            raise ValueError(f"start {start[i]:g} of joint {i + 1} outside its limits [{lo:g}, {hi:g}]")
        k0 = int(np.floor((start[i] - lo) / s + 1e-9))
        k1 = int(np.floor((hi - start[i]) / s + 1e-9))
        origin.append(start[i] - k0 * s)
        step.append(s)
        shape.append(k0 + k1 + 1)
        p = 0
        if t == "R":
            p = int(round(360.0 / s))
            if abs(p * s - 360.0) > 1e-9:
                raise ValueError(f"rotation step {s:g}° does not divide 360°")
            p = p if shape[-1] > p else 0
        period.append(p)
    return Grid(np.array(origin), np.array(step), tuple(shape), tuple(period))


def collision_grid(chain: Chain, grid: Grid, boxes: np.ndarray) -> np.ndarray:
    """Bool array of ``grid.shape``: True where some link hits a box. Computed on the reduced grid (one
    period of each R joint) link by link (link k on the grid of joints 1..k only), then tiled. The kernel
    is the numba twin of :func:`~harvest.experiments.design_kinematics.link_collides` (tested equal)."""
    reduced = [p if p else s for s, p in zip(grid.shape, grid.period)]
    hit = np.zeros(reduced, bool)
    is_r = chain.revolute.astype(np.bool_)
    params = np.asarray(chain.params, float)
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    for k in range(chain.n):
        dims = np.array(reduced[:k + 1], np.int64)
        link = _link_grid(is_r, params, chain.widths[k] / 2, np.asarray(chain.base, float), grid.origin,
                          grid.step, dims, boxes, k).reshape(reduced[:k + 1])
        hit |= link.reshape(link.shape + (1,) * (chain.n - k - 1))
    index = [np.arange(s) % p if p else np.arange(s) for s, p in zip(grid.shape, grid.period)]
    return hit[np.ix_(*index)]


@njit(cache=True)
def _capsule_hits_box(ax, ay, bx, by, r, x0, y0, x1, y1):
    """The capsule of segment a→b and radius r overlaps the box (exact segment-to-box distance < r)."""
    if max(ax, bx) < x0 - r or min(ax, bx) > x1 + r or max(ay, by) < y0 - r or min(ay, by) > y1 + r:
        return False
    dx, dy = bx - ax, by - ay
    t0, t1 = 0.0, 1.0
    inside = True
    for axis in range(2):
        p, v, lo, hi = (ax, dx, x0, x1) if axis == 0 else (ay, dy, y0, y1)
        if v == 0.0:
            if p < lo or p > hi:
                inside = False
        else:
            ta, tb = (lo - p) / v, (hi - p) / v
            if ta > tb:
                ta, tb = tb, ta
            t0, t1 = max(t0, ta), min(t1, tb)
    if inside and t0 <= t1:
        return True
    r2 = r * r
    for px, py in ((ax, ay), (bx, by)):
        ex = px - min(max(px, x0), x1)
        ey = py - min(max(py, y0), y1)
        if ex * ex + ey * ey < r2:
            return True
    dd = max(dx * dx + dy * dy, 1e-12)
    for cx, cy in ((x0, y0), (x0, y1), (x1, y0), (x1, y1)):
        t = min(max(((cx - ax) * dx + (cy - ay) * dy) / dd, 0.0), 1.0)
        ex, ey = ax + t * dx - cx, ay + t * dy - cy
        if ex * ex + ey * ey < r2:
            return True
    return False


@njit(cache=True)
def _link_grid(is_r, params, radius, base, origin, step, dims, boxes, k):
    """Flat bool over the grid ``dims`` of joints 0..k: link k's capsule hits a box (planar FK inline)."""
    total = 1
    for d in dims:
        total *= d
    out = np.zeros(total, np.bool_)
    for flat in range(total):
        rem = flat
        idx = np.zeros(k + 1, np.int64)
        for i in range(k, -1, -1):
            idx[i] = rem % dims[i]
            rem //= dims[i]
        x, y, h = base[0], base[1], 0.0
        ax, ay = x, y
        for i in range(k + 1):
            qv = origin[i] + idx[i] * step[i]
            if is_r[i]:
                h += qv
                length = params[i]
            else:
                h += params[i]
                length = qv
            ax, ay = x, y
            rad = h * np.pi / 180.0
            x += length * np.cos(rad)
            y += length * np.sin(rad)
        for b in range(boxes.shape[0]):
            if _capsule_hits_box(ax, ay, x, y, radius, boxes[b, 0], boxes[b, 1], boxes[b, 2], boxes[b, 3]):
                out[flat] = True
                break
    return out


def neighbour_offsets(n: int) -> np.ndarray:
    """(3^n − 1, n): the orthogonal and diagonal moves of Fig. 2."""
    return np.array([o for o in itertools.product((-1, 0, 1), repeat=n) if any(o)], np.int64)


def search(grid: Grid, free: np.ndarray, start: np.ndarray, goals: np.ndarray, terminal: np.ndarray,
           weights: np.ndarray) -> SearchResult:
    """A* from ``start`` (a node) to the best of the exact ``goals`` (g, n) under cost = Eq. 2 length +
    ``terminal[j]``. ``weights``: the diagonal of Eq. 2's A. ``free``: bool grid (True = free)."""
    n = len(grid.shape)
    shape = np.array(grid.shape, np.int64)
    strides = np.array([int(np.prod(grid.shape[i + 1:])) for i in range(n)], np.int64)
    start_idx = np.rint((start - grid.origin) / grid.step).astype(np.int64)
    corner_nodes, corner_cost, corner_owner = [], [], []
    for j, gq in enumerate(goals):
        base = np.floor((gq - grid.origin) / grid.step + 1e-9).astype(np.int64)
        for c in itertools.product((0, 1), repeat=n):
            idx = base + np.array(c)
            if np.any(idx < 0) or np.any(idx >= shape):
                continue
            flat = int(idx @ strides)
            if not free.flat[flat]:
                continue
            delta = grid.values(idx) - gq
            corner_nodes.append(flat)
            corner_cost.append(float(np.sqrt(np.sum(weights * delta * delta))) + terminal[j])
            corner_owner.append(j)
    if not corner_nodes or not free.flat[int(start_idx @ strides)]:
        return SearchResult(None, float("inf"), -1, 0)
    order = np.lexsort((np.array(corner_cost), np.array(corner_nodes)))
    nodes = np.array(corner_nodes, np.int64)[order]
    cost = np.array(corner_cost)[order]
    owner = np.array(corner_owner, np.int64)[order]
    first = np.concatenate([[True], nodes[1:] != nodes[:-1]])
    nodes, cost, owner = nodes[first], cost[first], owner[first]
    offsets = neighbour_offsets(n)
    edge = np.sqrt(((offsets * grid.step) ** 2 * weights).sum(axis=1))
    total, parent, last, expanded = _astar(free.ravel(), shape, strides, grid.origin, grid.step, weights,
                                           int(start_idx @ strides), nodes, cost, goals.astype(float),
                                           np.asarray(terminal, float), offsets, edge)
    if not np.isfinite(total):
        return SearchResult(None, float("inf"), -1, expanded)
    chain_nodes = []
    u = last
    while u >= 0:
        chain_nodes.append(u)
        u = parent[u]
    chain_nodes.reverse()
    idx = np.array([[(u // strides[i]) % shape[i] for i in range(n)] for u in chain_nodes])
    j = int(owner[np.searchsorted(nodes, last)])
    path = np.vstack([grid.values(idx), goals[j]])
    return SearchResult(path, float(total - terminal[j]), j, int(expanded))


@njit(cache=True)
def _astar(free, shape, strides, origin, step, weights, start, goal_nodes, goal_cost, goals, terminal,
           offsets, edge):
    """The search loop. Returns (total cost, parent array, the goal node reached, nodes expanded)."""
    n = shape.shape[0]
    size = free.shape[0]
    g = np.full(size, np.inf)
    hval = np.full(size, -1.0)
    parent = np.full(size, -1, np.int64)
    closed = np.zeros(size, np.bool_)
    best_total = np.inf
    best_goal = -1
    coord = np.zeros(n, np.int64)
    g[start] = 0.0
    heap = [(0.0, start)]
    expanded = 0
    while len(heap) > 0:
        f, u = heapq.heappop(heap)
        if f >= best_total:
            break
        if closed[u]:
            continue
        closed[u] = True
        expanded += 1
        k = np.searchsorted(goal_nodes, u)
        if k < goal_nodes.shape[0] and goal_nodes[k] == u:
            if g[u] + goal_cost[k] < best_total:
                best_total = g[u] + goal_cost[k]
                best_goal = u
        for i in range(n):
            coord[i] = (u // strides[i]) % shape[i]
        for m in range(offsets.shape[0]):
            v = 0
            ok = True
            for i in range(n):
                c = coord[i] + offsets[m, i]
                if c < 0 or c >= shape[i]:
                    ok = False
                    break
                v += c * strides[i]
            if not ok or closed[v] or not free[v]:
                continue
            ng = g[u] + edge[m]
            if ng < g[v]:
                g[v] = ng
                parent[v] = u
                if hval[v] < 0:
                    best = np.inf
                    for j in range(goals.shape[0]):
                        s = 0.0
                        for i in range(n):
                            d = origin[i] + ((v // strides[i]) % shape[i]) * step[i] - goals[j, i]
                            s += weights[i] * d * d
                        h = np.sqrt(s) + terminal[j]
                        if h < best:
                            best = h
                    hval[v] = best
                heapq.heappush(heap, (ng + hval[v], v))
    return best_total, parent, best_goal, expanded
