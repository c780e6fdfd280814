"""Sphere octrees of link boxes (Bac 2015 §2.3.1).

Bac 2015: "Each bounding box was split, at the smallest edge, into two layers of four child boxes. This
procedure was repeated at four levels of octrees, thereby generating 512 boxes per bounding box at the
deepest level. Each box was modelled by one sphere positioned at the centre of the box, where its radius
was equal to the diameter of the box. This model yielded a safety zone of at most 4 mm for the
end-effector." Collisions are checked at a child level only if the parent collides.

Reconciling the numbers (see :class:`SphereOctreeConfig`):

* "four levels ... 512 boxes": 512 = 8³, so the root box is level 1 and three 2 × 2 × 2 splits ("two
  layers of four", the layers stacked along the smallest edge) give levels 2–4.
* "radius equal to the diameter of the box": a sphere at a box centre covers the box only if its radius
  is at least the half diagonal, so we read "diameter" as the sphere's diameter = the box diagonal (the
  circumscribed sphere). A radius of a full diagonal would double the safety zone for nothing.
* "safety zone of at most 4 mm": for a box of half edges a ≤ b ≤ c the circumscribed sphere sticks out
  of the box by at most √(a²+b²+c²) − a (along the short axis; the inscribed ball of radius a lies in the
  box). At 512 leaves the 170 × 260 × 110 mm end effector's leaves (21.3 × 32.5 × 13.8 mm) give 13.7 mm,
  not 4 mm. To honour the stated bound we keep the paper's four 8-way levels and then refine further
  (splitting only edges longer than 1/√2 of a box's longest edge, so leaves become cube-like) until
  every leaf meets ``safety_zone``. Set ``safety_zone=None`` for the paper's literal 512 leaves.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

__all__ = ["SphereOctreeConfig", "SphereOctree", "build_sphere_octree"]


@dataclass(frozen=True, slots=True)
class SphereOctreeConfig:
    """``levels``: levels of 8-way splits including the root (Bac 2015: 4 → 512 leaves). ``safety_zone``
    (m): largest distance any sphere point may lie outside its box (Bac 2015: ≤ 4 mm for the end
    effector); leaves are refined past ``levels`` until it holds (None: no refinement). A smaller zone
    rejects fewer poses near obstacles but needs more leaves (slower near contact)."""

    levels: int = 4
    safety_zone: float | None = 0.004
    max_refinements: int = 8

    def __post_init__(self):
        if self.levels < 1:
            raise ValueError(f"SphereOctreeConfig.levels: must be >= 1, got {self.levels}")
        if self.safety_zone is not None and not self.safety_zone > 0:
            raise ValueError(f"SphereOctreeConfig.safety_zone: must be > 0 m or None, got {self.safety_zone}")


@dataclass(frozen=True, slots=True)
class SphereOctree:
    """Nodes of one box's sphere tree in the box frame (origin at the box centre), root = node 0.

    ``centre`` (N, 3) m, ``radius`` (N,) m, ``half`` (N, 3) half edges of each node's box,
    ``first_child`` / ``n_children`` (N,) (0 children = leaf), ``level`` (N,) (root = 1).
    """

    size: np.ndarray
    centre: np.ndarray
    radius: np.ndarray
    half: np.ndarray
    first_child: np.ndarray
    n_children: np.ndarray
    level: np.ndarray

    @property
    def leaves(self) -> np.ndarray:
        return np.flatnonzero(self.n_children == 0)

    @property
    def safety_zone(self) -> float:
        """Largest distance (m) a sphere point can lie outside the box: max over leaves of r − a_min."""
        leaf = self.leaves
        return float(np.max(self.radius[leaf] - self.half[leaf].min(axis=1)))


def _split(centre: np.ndarray, half: np.ndarray, axes: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Children of a box split in two along each axis in ``axes`` (bool (3,))."""
    new_half = np.where(axes, half / 2.0, half)
    offsets = [np.array([sx, sy, sz]) for sx in ((-1, 1) if axes[0] else (0,))
               for sy in ((-1, 1) if axes[1] else (0,)) for sz in ((-1, 1) if axes[2] else (0,))]
    return [(centre + o * new_half, new_half) for o in offsets]


def build_sphere_octree(size: np.ndarray, config: SphereOctreeConfig | None = None) -> SphereOctree:
    """The sphere tree of a box of full edge lengths ``size`` (3,) m, breadth first.

    Trees are pure functions of the box and the config and take about 0.1 s each, so they are built once
    per (size, config) in a process and shared, read-only.
    """
    cfg = config if config is not None else SphereOctreeConfig()
    size = np.asarray(size, dtype=float)
    if size.shape != (3,) or not np.all(size > 0):
        raise ValueError(f"build_sphere_octree: size must be 3 positive edge lengths, got {size}")
    return _build(tuple(float(s) for s in size), cfg)


@functools.lru_cache(maxsize=128)
def _build(size_edges: tuple[float, float, float], cfg: SphereOctreeConfig) -> SphereOctree:
    size = np.array(size_edges)
    centres, halves, levels = [np.zeros(3)], [size / 2.0], [1]
    first, count = [0], [0]
    frontier = [0]
    level = 1
    while frontier:
        nxt = []
        for i in frontier:
            h = halves[i]
            zone = np.linalg.norm(h) - h.min()
            if level < cfg.levels:
                axes = np.ones(3, dtype=bool)                       # Bac: two layers of four
            elif cfg.safety_zone is not None and zone > cfg.safety_zone and level < cfg.levels + cfg.max_refinements:
                axes = h >= h.max() / np.sqrt(2.0)                  # refine towards cubes
            else:
                continue
            kids = _split(centres[i], h, axes)
            first[i], count[i] = len(centres), len(kids)
            for c, hh in kids:
                nxt.append(len(centres))
                centres.append(c)
                halves.append(hh)
                levels.append(level + 1)
                first.append(0)
                count.append(0)
        frontier = nxt
        level += 1
    half = np.array(halves)
    tree = SphereOctree(size, np.array(centres), np.linalg.norm(half, axis=1), half, np.array(first, np.int64),
                        np.array(count, np.int64), np.array(levels, np.int64))
    if cfg.safety_zone is not None and tree.safety_zone > cfg.safety_zone + 1e-12:
        raise ValueError(f"build_sphere_octree: {cfg.max_refinements} refinements cannot reach a "
                         f"{cfg.safety_zone * 1000:.1f} mm safety zone for a {size} m box")
    for arr in (tree.size, tree.centre, tree.radius, tree.half, tree.first_child, tree.n_children, tree.level):
        arr.flags.writeable = False    # shared between every arm that has a box of this size
    return tree
