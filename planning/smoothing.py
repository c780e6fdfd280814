"""Path smoothing on the planners' checker, batched: random shortcutting and Bac's divide and conquer.

``shortcut`` is the classic random shortcut heuristic (Geraerts & Overmars 2007, the "typical fast
path smoothing" Chen 2023 §3.2 applies to every planner). ``divide_and_conquer`` is Bac 2015 §2.3.4
(after Carpin & Pilonetto 2005): connect the ends directly if possible, else split at the middle vertex
and recurse, with a memory of sub-path results so no connection is checked twice. Both are
deterministic for a given generator and check every new edge at the final check's resolution, so a
smoothed path passes the same dense check as the path it came from.
"""
from __future__ import annotations

import numpy as np

from harvest.planning.collision import CollisionChecker, interpolate_segment

__all__ = ["segment_free_batched", "shortcut", "divide_and_conquer"]


def segment_free_batched(checker: CollisionChecker, a: np.ndarray, b: np.ndarray, resolution: float) -> bool:
    """``checker.segment_free`` through ``check_batch`` in chunks, middle chunk first, when the checker
    batches natively (the fast checker is ~4× cheaper per configuration in a batch)."""
    if type(checker).check_batch is CollisionChecker.check_batch:
        return checker.segment_free(a, b, resolution)
    qs = interpolate_segment(a, b, resolution)
    if len(qs) > 32:
        mid = len(qs) // 2
        order = np.concatenate([qs[mid - 8:mid + 8], qs[:mid - 8], qs[mid + 8:]])
        return all(checker.check_batch(chunk).all() for chunk in np.array_split(order, max(1, len(order) // 64)))
    return bool(checker.check_batch(qs).all())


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


def divide_and_conquer(path: np.ndarray, checker: CollisionChecker, resolution: float = 0.01) -> np.ndarray:
    """Bac 2015 §2.3.4: the vertex subset kept by recursive direct connection, memoised per (i, j)."""
    path = np.asarray(path, dtype=float)
    memory: dict[tuple[int, int], list[int]] = {}

    def solve(i: int, j: int) -> list[int]:
        if (i, j) in memory:
            return memory[(i, j)]
        if j - i <= 1 or segment_free_batched(checker, path[i], path[j], resolution):
            kept = [i, j]
        else:
            m = (i + j) // 2
            kept = solve(i, m)[:-1] + solve(m, j)
        memory[(i, j)] = kept
        return kept

    return path[solve(0, len(path) - 1)]
