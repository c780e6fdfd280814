"""The discrete workspace of Chen 2023 §2.1: a uniform grid of regions, its region graph and exploration
orders, and the obstacle regions read from the map's geometry.

``WorkspaceGrid`` cuts a world-frame box into g×g×g regions with 6-neighbour adjacency (LocateRegion and
the edge set E of §2.1); ``shortest_order`` is the Dijkstra exploration order over region weights and
``random_order`` the random one of Algorithm 1 line 6. ``obstacle_shares`` measures which share of each
region's volume the map's obstacles fill (a regular lattice of points per region, no randomness, tested
against the scene's cylinders and map cubes), so that regions "where the obstacles are located" are left
out of every order (§2.1).
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from harvest.perception.types import Label

__all__ = ["WorkspaceGrid", "obstacle_shares", "scene_cylinders"]

_FRUIT = int(Label.FRUIT)


class WorkspaceGrid:
    """Uniform decomposition of a box into g×g×g regions (Chen 2023 §2.1) with 6-neighbour adjacency.

    Region index = (i·g + j)·g + k for the cell (i, j, k) along x, y, z. g = 1 is one region: the box itself
    (the ablation without guidance).
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, granularity: int):
        self.lower = np.asarray(lower, float)
        self.upper = np.asarray(upper, float)
        self.g = int(granularity)
        if self.g < 1:
            raise ValueError(f"WorkspaceGrid.granularity: must be >= 1, got {granularity}")
        if not np.all(self.upper > self.lower):
            raise ValueError(f"WorkspaceGrid.upper: must exceed lower on every axis, got {self.lower}..{self.upper}")
        self.cell = (self.upper - self.lower) / self.g
        self.n = self.g ** 3
        # Directed 6-neighbour edges (src → dst) of the region graph, built once.
        ijk = np.stack(np.unravel_index(np.arange(self.n), (self.g,) * 3), axis=1)
        self._ijk = ijk
        src, dst = [], []
        for step in np.vstack([np.eye(3, dtype=np.int64), -np.eye(3, dtype=np.int64)]):
            nb = ijk + step
            ok = np.all((nb >= 0) & (nb < self.g), axis=1)
            src.append(np.flatnonzero(ok))
            dst.append(np.ravel_multi_index(tuple(nb[ok].T), (self.g,) * 3))
        self._src, self._dst = np.concatenate(src), np.concatenate(dst)

    def locate(self, points: np.ndarray) -> np.ndarray:
        """LocateRegion: region index of each point (N, 3); -1 outside the box."""
        points = np.atleast_2d(points)
        idx = np.floor((points - self.lower) / self.cell).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < self.g), axis=1)
        flat = (idx[:, 0] * self.g + idx[:, 1]) * self.g + idx[:, 2]
        return np.where(inside, flat, -1)

    def ijk(self, region: int) -> tuple[int, int, int]:
        return region // (self.g * self.g), (region // self.g) % self.g, region % self.g

    def neighbours(self, region: int) -> list[int]:
        """The (up to 6) regions sharing a face with ``region``."""
        return self._dst[self._src == region].tolist()

    def box(self, region: int) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) corners of one region."""
        lo = self.lower + np.array(self.ijk(region)) * self.cell
        return lo, lo + self.cell

    def boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower (n, 3), upper (n, 3)) corners of every region."""
        lo = self.lower + self._ijk * self.cell
        return lo, lo + self.cell

    def shortest_order(self, start: int, goal: int, weight: np.ndarray, blocked: np.ndarray) -> list[int]:
        """Dijkstra over regions (``scipy.sparse.csgraph``), edge cost = mean weight of its ends; blocked
        regions other than the start and goal are never entered.

        Returns the region sequence start..goal, or [] when the goal cannot be reached.
        """
        if start == goal:
            return [start]
        enter = ~np.asarray(blocked, bool)
        enter[goal] = True
        enter[start] = True
        keep = enter[self._dst] & enter[self._src]
        src, dst = self._src[keep], self._dst[keep]
        cost = 0.5 * (weight[src] + weight[dst])
        graph = csr_matrix((cost, (src, dst)), shape=(self.n, self.n))
        dist, prev = dijkstra(graph, directed=True, indices=start, return_predecessors=True)
        if not np.isfinite(dist[goal]):
            return []
        order = [goal]
        while order[-1] != start:
            order.append(int(prev[order[-1]]))
        return order[::-1]

    def random_order(self, start: int, goal: int, blocked: np.ndarray, rng: np.random.Generator) -> list[int]:
        """Algorithm 1 line 6, "the desired exploration order generated randomly": the shortest order
        under independent uniform random region weights in (0, 1], still avoiding blocked regions."""
        return self.shortest_order(start, goal, 1.0 - rng.random(self.n), blocked)


def scene_cylinders(checker):
    """The SceneCylinders the checker collides against (the fast checker's own arrays, else its scene's),
    or None when the checker carries no map (then no region counts as an obstacle region)."""
    while not hasattr(checker, "fast_scene") and not hasattr(checker, "scene") and hasattr(checker, "inner"):
        checker = checker.inner          # a counting wrapper
    fast_scene = getattr(checker, "fast_scene", None)
    if fast_scene is not None and getattr(fast_scene, "cylinders", None) is not None:
        return fast_scene.cylinders
    scene = getattr(checker, "scene", None)
    if scene is not None and hasattr(scene, "cylinders"):
        return scene.cylinders()
    return None


def obstacle_shares(grid: WorkspaceGrid, cylinders, points_per_axis: int, skip_fruit: int = -1) -> np.ndarray:
    """(n,) share of each region's volume inside the map's obstacles, from a regular lattice of
    ``points_per_axis``³ cell-centred points per region (world frame, as the grid).

    Primitive rows are solid capped cylinders (inflation included); map-cube rows (``kind`` ≠ 0) are the
    axis-aligned cubes they circumscribe (edge = 2·half length), as ``CollisionScene.contains`` counts them.
    Fruit ``skip_fruit`` (the harvest target the checker ignores) is left out. Each row only visits the
    lattice block inside its bounding box, so thin stems and wires cost little.
    """
    m = int(points_per_axis)
    if m < 1:
        raise ValueError(f"obstacle_shares.points_per_axis: must be >= 1, got {points_per_axis}")
    n_axis = grid.g * m
    step = grid.cell / m
    axes = [grid.lower[d] + (np.arange(n_axis) + 0.5) * step[d] for d in range(3)]
    inside = np.zeros((n_axis,) * 3, bool)
    if cylinders is not None and len(cylinders.radius):
        c = cylinders
        kind = c.kind if c.kind is not None else np.zeros(len(c.radius), np.int8)
        cube = kind != 0
        # Bounding boxes of every row: a capped cylinder's ends ± radius; a cube ± its half edge.
        ext = np.abs(c.axis) * c.half_length[:, None] + c.radius[:, None] * np.sqrt(
            np.clip(1.0 - c.axis ** 2, 0.0, 1.0))
        ext[cube] = c.half_length[cube, None]
        lo = np.floor((c.centre - ext - grid.lower) / step - 0.5).astype(np.int64) + 1
        hi = np.floor((c.centre + ext - grid.lower) / step - 0.5).astype(np.int64) + 1
        lo, hi = np.clip(lo, 0, n_axis), np.clip(hi, 0, n_axis)
        live = np.flatnonzero(np.all(hi > lo, axis=1) & ~((c.label == _FRUIT) & (c.instance == skip_fruit)
                                                        & (skip_fruit >= 0)))
        for r in live:
            (i0, j0, k0), (i1, j1, k1) = lo[r], hi[r]
            px, py, pz = np.meshgrid(axes[0][i0:i1], axes[1][j0:j1], axes[2][k0:k1], indexing="ij")
            d = np.stack([px - c.centre[r, 0], py - c.centre[r, 1], pz - c.centre[r, 2]], axis=-1)
            if cube[r]:
                hit = np.all(np.abs(d) <= c.half_length[r], axis=-1)
            else:
                along = d @ c.axis[r]
                radial2 = np.einsum("...k,...k->...", d, d) - along ** 2
                hit = (np.abs(along) <= c.half_length[r]) & (radial2 <= c.radius[r] ** 2)
            inside[i0:i1, j0:j1, k0:k1] |= hit
    # Region (i, j, k) owns lattice block [i·m, (i+1)·m) × ...: average each block.
    g = grid.g
    share = inside.reshape(g, m, g, m, g, m).mean(axis=(1, 3, 5))
    return share.reshape(-1)
