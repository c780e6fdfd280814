"""Path smoothing on the planners' checker, batched: random shortcutting, Bac's divide and conquer, and the
default that chains them with partial shortcuts.

``shortcut`` is the classic random shortcut heuristic (Geraerts & Overmars 2007, the "typical fast path
smoothing" Chen 2023 §3.2 applies to every planner). ``divide_and_conquer`` is Bac 2015 §2.3.4 (after
Carpin & Pilonetto 2005): connect the ends directly if possible, else split at the middle vertex and
recurse; Bac's "memory matrix" is a :class:`SegmentMemory` of the vertex pairs already checked, reused
by every pass, and passes repeat until the path stops changing. ``partial_shortcut`` joins two points
interpolated *along* the path (not only its vertices), which removes the detours near the corners that
vertex-only shortcuts leave.

``DEFAULT_SMOOTHER = "dc_partial_dc"``: divide and conquer to its fixpoint (Bac's, cheap: a few long
checks), then partial shortcuts (what reaches Bac 2015 Table 5's JAIC 0.91–0.94 on our problems, where
vertex-only smoothing stops at the corners RRT paths leave), then divide and conquer again to drop the
vertices the partial shortcuts made redundant. Measured on ``experiments.problems`` seeds 0–5 (10 fruit
each, fast checker), median JAIC raw → smoothed: RRT-Connect 0.42 → 0.97 (0.51 by 60 vertex shortcuts),
TSRRT 0.61 → 0.96, region-guided 0.75 → 0.93, bi-RRT 0.78 → 0.98 (0.95 by divide and conquer alone); about
3× the time of 60 vertex shortcuts (a median of ~15 ms per path on a loaded 2-core machine).

When the path is still a detour (JAIC below ``DETOUR_JAIC``, Bac 2015 Table 5's 0.90), it then takes
shortcuts through one random intermediate configuration (``via_shortcut``), and the three stages again.
Straight shortcuts only cut the corners of the path they start from: a path that goes round an obstacle
on its far side keeps doing so. OMPL RRT's paths in the Chen Fig. 6-style scene (seed 1618, 44 problems
every planner solved): median JAIC 0.86 after the first three stages, and one path at 0.60 (0.68 even after 2000
more partial shortcuts) where RRT-Connect's path on the same problem reached 0.98. With the via stage:
0.93 (RRT-Connect 0.93 → 0.94, region-guided 0.92 → 0.94); median smoothing time RRT 11 → 18 ms,
region-guided 8.6 → 9.0 ms. On seeds not used to choose it (`harvest bench planners --runs 20 --repeats 3
--seed 3141`, and 2718) every planner's median is 0.92–0.99 on both scenes, RRT's 0.93–0.96.

Every smoother is deterministic for a given generator, checks every new edge at the final check's
resolution or keeps it on the samples of an edge already checked (so a smoothed path passes the same dense
check as the path it came from), and never returns a path longer than its input (joint-space length).

Departure from Bac 2015 §2.3.4: edges are checked every ``resolution`` per joint (rad / m), not at ten
interpolated configurations per edge, so that long edges are checked as densely as short ones.
"""
from __future__ import annotations

import numpy as np

from harvest.planning.collision import CollisionChecker, interpolate_segment
from harvest.planning.counting_checker import batches_natively
from harvest.planning.path_metrics import jaic, path_length

__all__ = ["SMOOTHERS", "DEFAULT_SMOOTHER", "SegmentMemory", "segment_free_batched", "path_free_batched",
           "shortcut", "divide_and_conquer", "divide_and_conquer_fixpoint", "partial_shortcut", "via_shortcut",
           "smooth_path"]

#: Names :func:`smooth_path` accepts.
SMOOTHERS = ("shortcut", "divide_and_conquer", "partial_shortcut", "via_shortcut", "dc_partial_dc")
#: The smoother every planner uses unless told otherwise (see the module docstring for why).
DEFAULT_SMOOTHER = "dc_partial_dc"

#: Order of the batched segment check: a segment of more than ``_CHUNK_THRESHOLD`` samples is checked at
#: every ``_STRIDE``-th sample first, then the rest in chunks of about ``_CHUNK`` samples.
_CHUNK_THRESHOLD = 64
_STRIDE = 8
_CHUNK = 512     # per-call overhead of the fast checker is ~15 configurations' worth: few, large batches
#: Partial shortcuts as OMPL's PathSimplifier::shortcutPath defaults: the second point within this share of
#: the path's length of the first, and points this share of the length from a vertex snap to it.
PARTIAL_RANGE_RATIO = 0.33
PARTIAL_SNAP_TO_VERTEX = 0.005
#: The default smoother's partial stage draws its pairs anywhere along the path (range ratio 1): after divide
#: and conquer the path has a few long edges, and OMPL's 0.33 window left RRT-Connect's median JAIC at
#: 0.78 instead of 0.96 on the shared problems (seeds 0–5, 60 attempts). It makes all its attempts: stopping
#: after 5 failures in a row (OMPL's ``maxEmptySteps``) halved the checks on those problems but stalled in
#: tight spaces where most shortcuts collide (tests' box world), and after 15 it saved nothing.
DEFAULT_PARTIAL_RANGE_RATIO = 1.0
#: The default smoother's detour test: a smoothed path whose JAIC (Bac 2015 Eq. 5) is below this gets the via
#: stage. Bac 2015 Table 5: 0.91–0.94 after smoothing, the level the stack's paths are held to.
DETOUR_JAIC = 0.90
#: Spread of a via configuration around the midpoint of the two points it joins: σ per joint = this × their
#: joint-space distance / √n. ASSUMPTION, chosen on seed 1618's Chen-scene RRT paths from 0.15–1.0 (RRT's
#: median JAIC 0.92, 0.91, 0.93, 0.90 at 0.15, 0.35, 0.6, 1.0: flat; 0.5 sits in the middle).
VIA_SPREAD = 0.5
#: Safety bound on divide-and-conquer passes (each pass that changes the path removes >= 1 vertex, so the
#: fixpoint comes within len(path) passes anyway).
_MAX_PASSES = 1000


def segment_free_batched(checker: CollisionChecker, a: np.ndarray, b: np.ndarray, resolution: float) -> bool:
    """``checker.segment_free`` through ``check_batch`` when the checker batches natively (the fast checker
    is ~4× cheaper per configuration in a batch): coarse to fine, every ``_STRIDE``-th sample first (an
    obstacle blocks many consecutive samples, so a blocked segment is usually found there), then the
    rest in chunks of about ``_CHUNK``, stopping at the first chunk with a collision. The answer is the
    same as ``segment_free``'s; only the number of configurations checked differs."""
    if not batches_natively(checker):
        return checker.segment_free(a, b, resolution)
    qs = interpolate_segment(a, b, resolution)
    if len(qs) <= _CHUNK_THRESHOLD:
        return bool(checker.check_batch(qs).all())
    coarse = np.zeros(len(qs), dtype=bool)
    coarse[::_STRIDE] = True
    coarse[-1] = True
    if not checker.check_batch(qs[coarse]).all():
        return False
    rest = qs[~coarse]
    return all(checker.check_batch(chunk).all() for chunk in np.array_split(rest, max(1, len(rest) // _CHUNK)))


def path_free_batched(checker: CollisionChecker, path: np.ndarray, resolution: float) -> bool:
    """:func:`segment_free_batched` over consecutive waypoints of ``path`` (K, n): the dense check of a
    whole path, as dense as ``checker.path_free`` and batched when the checker batches."""
    path = np.asarray(path, dtype=float)
    return all(segment_free_batched(checker, path[i], path[i + 1], resolution) for i in range(len(path) - 1))


class SegmentMemory:
    """Bac 2015 §2.3.4's "memory matrix": whether the straight segment between two configurations is free,
    keyed by the configurations' values (so it stays valid when a pass renumbers the vertices), for one
    checker and one resolution. ``hits`` / ``misses`` count the look-ups answered from memory / checked."""

    def __init__(self):
        self._free: dict[tuple[bytes, bytes], bool] = {}
        self._owner: tuple[int, float] | None = None
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._free)

    def segment_free(self, checker: CollisionChecker, a: np.ndarray, b: np.ndarray, resolution: float) -> bool:
        owner = (id(checker), float(resolution))
        if self._owner is None:
            self._owner = owner
        elif owner != self._owner:
            raise ValueError(f"SegmentMemory: filled for checker {self._owner[0]} at resolution {self._owner[1]}, "
                             f"asked for checker {owner[0]} at resolution {owner[1]}; use one memory per pair")
        key = (np.ascontiguousarray(a, float).tobytes(), np.ascontiguousarray(b, float).tobytes())
        if key in self._free:
            self.hits += 1
            return self._free[key]
        self.misses += 1
        free = segment_free_batched(checker, a, b, resolution)
        self._free[key] = self._free[(key[1], key[0])] = free
        return free


def shortcut(path: np.ndarray, checker: CollisionChecker, rng: np.random.Generator, resolution: float = 0.01,
             attempts: int = 60) -> np.ndarray:
    """Random shortcutting: ``attempts`` times pick two non-adjacent waypoints and join them directly
    when the straight segment is free. Never longer than the input (joint-space length)."""
    path = np.array(path, dtype=float)
    for _ in range(attempts):
        if len(path) < 3:
            break
        i, j = sorted(rng.choice(len(path), size=2, replace=False))
        if j - i < 2:
            continue
        if segment_free_batched(checker, path[i], path[j], resolution):
            path = np.vstack([path[:i + 1], path[j:]])
    return path


def divide_and_conquer(path: np.ndarray, checker: CollisionChecker, resolution: float = 0.01,
                       memory: SegmentMemory | None = None) -> np.ndarray:
    """One pass of Bac 2015 §2.3.4: keep the ends if they connect directly, else split at the middle vertex
    and recurse on both halves. Segments already in ``memory`` are not checked again (within one pass
    every pair is new; the memory pays off across passes, see :func:`divide_and_conquer_fixpoint`)."""
    path = np.asarray(path, dtype=float)
    memory = memory if memory is not None else SegmentMemory()

    def solve(i: int, j: int) -> list[int]:
        if j - i <= 1 or memory.segment_free(checker, path[i], path[j], resolution):
            return [i, j]
        m = (i + j) // 2
        return solve(i, m)[:-1] + solve(m, j)

    return path[solve(0, len(path) - 1)] if len(path) > 1 else path.copy()


def divide_and_conquer_fixpoint(path: np.ndarray, checker: CollisionChecker, resolution: float = 0.01,
                                memory: SegmentMemory | None = None) -> np.ndarray:
    """:func:`divide_and_conquer` repeated, with one memory, until a pass removes no vertex."""
    memory = memory if memory is not None else SegmentMemory()
    path = np.asarray(path, dtype=float)
    for _ in range(_MAX_PASSES):
        shorter = divide_and_conquer(path, checker, resolution, memory)
        if len(shorter) == len(path):
            return shorter
        path = shorter
    return path


def _steps(a: np.ndarray, b: np.ndarray, resolution: float) -> int:
    """The number of steps :func:`~harvest.planning.collision.interpolate_segment` samples a → b in."""
    return max(1, int(np.ceil(np.max(np.abs(b - a)) / resolution - 1e-12)))


def _locate(path: np.ndarray, cum: np.ndarray, s: float, snap: float, resolution: float
            ) -> tuple[int, int, np.ndarray | None]:
    """The point at arc length ``s``: (last vertex at or before it, first vertex at or after it, the
    configuration or None when it snaps to a vertex). It snaps to a vertex within ``snap`` of it, else to
    the nearest of its edge's own check samples at ``resolution`` (a vertex when that is an end)."""
    k = min(max(int(np.searchsorted(cum, s, side="right")) - 1, 0), len(path) - 2)
    if s - cum[k] <= snap:
        return k, k, None
    if cum[k + 1] - s <= snap:
        return k + 1, k + 1, None
    a, b = path[k], path[k + 1]
    steps = _steps(a, b, resolution)
    m = int(round((s - cum[k]) / (cum[k + 1] - cum[k]) * steps))
    if m <= 0:
        return k, k, None
    if m >= steps:
        return k + 1, k + 1, None
    return k, k + 1, a + (m / steps) * (b - a)


def partial_shortcut(path: np.ndarray, checker: CollisionChecker, rng: np.random.Generator,
                     resolution: float = 0.01, attempts: int = 60, range_ratio: float = PARTIAL_RANGE_RATIO,
                     snap_to_vertex: float = PARTIAL_SNAP_TO_VERTEX, max_empty: int = 0) -> np.ndarray:
    """Shortcuts between points interpolated along the path, as OMPL's ``PathSimplifier::shortcutPath``:
    ``attempts`` times pick a point uniformly by joint-space arc length and a second within
    ``range_ratio`` of the path's length of it (points within ``snap_to_vertex`` of the length from a
    vertex snap to it); when a vertex lies between them and the straight segment between them is free,
    replace the sub-path between them by that segment. ``max_empty`` > 0 stops after that many attempts
    in a row changed nothing. Never longer than the input (triangle inequality).

    Each point is one of its edge's own check samples at ``resolution``, so the two pieces of a cut edge
    are resampled at exactly (to rounding) the samples that edge was checked at: they are not checked
    again (a third of the checks on our problems). Like divide and conquer, this takes the input's edges
    as free at ``resolution``; the final dense check is what guarantees it."""
    path = np.array(path, dtype=float)
    empty = 0
    cum = None
    for _ in range(attempts):
        if len(path) < 3 or 0 < max_empty <= empty:
            break
        empty += 1
        if cum is None:             # arc length along the path, recomputed only when the path changed
            cum = _arc_lengths(path)
        total = float(cum[-1])
        if total <= 0:
            break
        s1 = rng.uniform(0.0, total)
        s2 = rng.uniform(max(0.0, s1 - range_ratio * total), min(total, s1 + range_ratio * total))
        cut = _cut(path, cum, min(s1, s2), max(s1, s2), snap_to_vertex * total, resolution)
        if cut is None:                         # no vertex between the points: already straight
            continue
        a, b, p1, p2, q1, q2 = cut
        if not segment_free_batched(checker, q1, q2, resolution):
            continue
        empty = 0
        cum = None
        path = _splice(path, a, b, (p1, p2))
    return path


def _arc_lengths(path: np.ndarray) -> np.ndarray:
    """(K,) joint-space arc length from the path's start to each vertex."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])


def _cut(path: np.ndarray, cum: np.ndarray, s1: float, s2: float, snap: float, resolution: float):
    """The stretch between arc lengths ``s1`` <= ``s2`` (points within ``snap`` of a vertex snap to it):
    (a, b, p1, p2, q1, q2) with ``a``/``b`` the vertices kept before/after it, ``p1``/``p2`` the new points
    (None when snapped) and ``q1``/``q2`` the stretch's ends; None when no vertex lies between them."""
    _, a, p1 = _locate(path, cum, s1, snap, resolution)
    b, _, p2 = _locate(path, cum, s2, snap, resolution)
    a = a - 1 if p1 is not None else a      # the vertex kept before the cut
    b = b + 1 if p2 is not None else b      # the vertex kept after it
    if b - a < 2:
        return None
    return a, b, p1, p2, (path[a] if p1 is None else p1), (path[b] if p2 is None else p2)


def _splice(path: np.ndarray, a: int, b: int, inner) -> np.ndarray:
    """``path`` with the vertices strictly between ``a`` and ``b`` replaced by ``inner`` (None entries left out)."""
    return np.vstack([path[:a + 1], *[p for p in inner if p is not None], path[b:]])


def via_shortcut(path: np.ndarray, checker: CollisionChecker, rng: np.random.Generator, resolution: float = 0.01,
                 attempts: int = 60, spread: float = VIA_SPREAD,
                 snap_to_vertex: float = PARTIAL_SNAP_TO_VERTEX) -> np.ndarray:
    """Shortcuts through one intermediate configuration: ``attempts`` times pick two points along the path
    uniformly by joint-space arc length (snapped as :func:`partial_shortcut`'s) and a via configuration
    normally distributed round their midpoint (σ per joint ``spread`` × their distance / √n, clipped to
    the box of the path's own configurations, so within the joint limits); when the two segments through
    it are shorter than the sub-path between the points and both are free at ``resolution``, they replace
    it. Never longer than the input."""
    path = np.array(path, dtype=float)
    if len(path) < 3:
        return path
    lo, hi = path.min(axis=0), path.max(axis=0)
    root_n = np.sqrt(path.shape[1])
    cum = None
    for _ in range(attempts):   # a splice keeps the vertices at both ends and the via: never below 3
        if cum is None:
            cum = _arc_lengths(path)
        total = float(cum[-1])
        if total <= 0:
            break
        s1, s2 = np.sort(rng.uniform(0.0, total, size=2))
        cut = _cut(path, cum, s1, s2, snap_to_vertex * total, resolution)
        if cut is None:
            continue
        a, b, p1, p2, q1, q2 = cut
        sub = (cum[b] if p2 is None else s2) - (cum[a] if p1 is None else s1)
        d = float(np.linalg.norm(q2 - q1))
        via = np.clip(0.5 * (q1 + q2) + rng.normal(0.0, spread * max(d, resolution) / root_n, path.shape[1]), lo, hi)
        if np.linalg.norm(via - q1) + np.linalg.norm(q2 - via) >= sub - 1e-9:
            continue
        if not (segment_free_batched(checker, q1, via, resolution)
                and segment_free_batched(checker, via, q2, resolution)):
            continue
        cum = None
        path = _splice(path, a, b, (p1, via, p2))
    return path


def smooth_path(path: np.ndarray, checker: CollisionChecker, rng: np.random.Generator,
                smoother: str = DEFAULT_SMOOTHER, resolution: float = 0.01, attempts: int = 60) -> np.ndarray:
    """``path`` (K, n) smoothed by the smoother named ``smoother`` (one of :data:`SMOOTHERS`); ``attempts``
    bounds the random shortcuts ("shortcut", "partial_shortcut", "via_shortcut" and the partial and via stages of
    "dc_partial_dc").
    Start and goal are kept exactly; the result is never longer than ``path``."""
    if smoother not in SMOOTHERS:
        raise ValueError(f"smooth_path.smoother: one of {SMOOTHERS}, got {smoother!r}")
    if not resolution > 0:
        raise ValueError(f"smooth_path.resolution: must be > 0, got {resolution}")
    if attempts < 0:
        raise ValueError(f"smooth_path.attempts: must be >= 0, got {attempts}")
    path = np.array(path, dtype=float)
    if path.ndim != 2 or len(path) < 2:
        raise ValueError(f"smooth_path.path: (K >= 2, n) waypoints, got shape {path.shape}")
    if smoother == "shortcut":
        out = shortcut(path, checker, rng, resolution, attempts)
    elif smoother == "divide_and_conquer":
        out = divide_and_conquer_fixpoint(path, checker, resolution)
    elif smoother == "partial_shortcut":
        out = partial_shortcut(path, checker, rng, resolution, attempts)
    elif smoother == "via_shortcut":
        out = via_shortcut(path, checker, rng, resolution, attempts)
    else:
        memory = SegmentMemory()

        def corners(p: np.ndarray) -> np.ndarray:
            p = divide_and_conquer_fixpoint(p, checker, resolution, memory)
            p = partial_shortcut(p, checker, rng, resolution, attempts, range_ratio=DEFAULT_PARTIAL_RANGE_RATIO)
            return divide_and_conquer_fixpoint(p, checker, resolution, memory)

        out = corners(path)
        if jaic(out) < DETOUR_JAIC:           # still a detour: pass the obstacle on its near side, then corners
            out = corners(via_shortcut(out, checker, rng, resolution, attempts))
    # Float round-off of interpolated points could in principle add an ulp of length; never hand back more.
    return out if path_length(out) <= path_length(path) + 1e-9 else path
