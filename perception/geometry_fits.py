"""Shape fits used by segmentation and mapping: RANSAC near-vertical lines (stem axes) and spheres (fruit),
and the algebraic circle fit of horizontal cross-sections (fruit and cucumber widths).

All vectorised over hypotheses; every random draw comes from the Generator passed in.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class LineFit:
    point: np.ndarray    # (3,) a point on the axis (the inliers' centroid)
    direction: np.ndarray  # (3,) unit, z >= 0
    inliers: np.ndarray  # (N,) bool over the input points

    def distance(self, points: np.ndarray) -> np.ndarray:
        d = points - self.point
        return np.linalg.norm(d - np.outer(d @ self.direction, self.direction), axis=1)


@dataclass(frozen=True, slots=True)
class SphereFit:
    centre: np.ndarray   # (3,)
    radius: float
    inliers: np.ndarray  # (N,) bool


def ransac_line(points: np.ndarray, rng: np.random.Generator, tolerance: float, *, min_dz: float = 0.04,
                min_axis_z: float = 0.8, hypotheses: int = 32, sample: int = 1500) -> LineFit | None:
    """The near-vertical line with most points within ``tolerance`` (m), refined by PCA on its inliers."""
    n = len(points)
    if n < 10:
        return None
    sub = points if n <= sample else points[rng.choice(n, sample, replace=False)]
    a = sub[rng.integers(len(sub), size=hypotheses)]
    b = sub[rng.integers(len(sub), size=hypotheses)]
    d = b - a
    length = np.linalg.norm(d, axis=1)
    ok = (np.abs(d[:, 2]) >= min_dz) & (np.abs(d[:, 2]) >= min_axis_z * np.maximum(length, 1e-12))
    if not ok.any():
        return None
    a, d = a[ok], d[ok] / length[ok, None]
    # |p − a|² − ((p − a)·d)² for every hypothesis (H) and point (M), as matrix products (no H×M×3 tensor).
    sq = np.sum(sub * sub, axis=1)
    rel2 = sq[None] + np.sum(a * a, axis=1)[:, None] - 2.0 * (a @ sub.T)
    along = d @ sub.T - np.sum(a * d, axis=1)[:, None]
    dist2 = rel2 - along ** 2
    best = int(np.argmax((dist2 <= tolerance ** 2).sum(axis=1)))
    fit = _line_from(points, a[best], d[best], tolerance)
    for _ in range(2):   # refine: PCA on inliers, then re-select
        if fit.inliers.sum() < 5:
            return None
        q = points[fit.inliers]
        c = q.mean(axis=0)
        _, _, vt = np.linalg.svd(q - c, full_matrices=False)
        fit = _line_from(points, c, vt[0], tolerance)
    return fit if fit.direction[2] >= min_axis_z else None


def _line_from(points: np.ndarray, p: np.ndarray, d: np.ndarray, tol: float) -> LineFit:
    d = d / np.linalg.norm(d)
    if d[2] < 0:
        d = -d
    rel = points - p
    dist = np.linalg.norm(rel - np.outer(rel @ d, d), axis=1)
    return LineFit(p, d, dist <= tol)


def fit_sphere_lsq(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic least-squares sphere: |p|² = 2 c·p + k, r² = k + |c|².

    Solved by the 4×4 normal equations on points centred at their mean (well conditioned, and ~10×
    cheaper than an SVD-based lstsq on thousands of points).
    """
    mean = points.mean(axis=0)
    q = points - mean
    a = np.column_stack([2 * q, np.ones(len(q))])
    b = np.einsum("ij,ij->i", q, q)
    try:
        sol = np.linalg.solve(a.T @ a, a.T @ b)
    except np.linalg.LinAlgError:
        sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    c = sol[:3]
    return c + mean, float(np.sqrt(max(sol[3] + c @ c, 0.0)))


def ransac_sphere(points: np.ndarray, rng: np.random.Generator, radius_range: tuple[float, float],
                  tolerance: float, *, hypotheses: int = 40, sample: int = 350,
                  neighbourhood: float = 0.05) -> SphereFit | None:
    """Sphere with radius in ``radius_range`` and most points within ``tolerance`` of its surface.

    Minimal samples are local (3 partners within ``neighbourhood`` of a random seed point), so one
    fruit among leaves still yields clean hypotheses.
    """
    n = len(points)
    if n < 12:
        return None
    sub = points if n <= sample else points[rng.choice(n, sample, replace=False)]
    m = len(sub)
    seeds = rng.integers(m, size=hypotheses)
    sq = np.einsum("mk,mk->m", sub, sub)
    d2 = sq[None] + sq[seeds][:, None] - 2.0 * (sub[seeds] @ sub.T)
    near = d2 <= neighbourhood ** 2                                # (H, M)
    keys = np.where(near, rng.random((hypotheses, m)), 2.0)
    keys[np.arange(hypotheses), seeds] = -1.0
    pick = np.argpartition(keys, 3, axis=1)[:, :4]               # the seed and 3 random neighbours
    enough = np.take_along_axis(keys, pick, axis=1).max(axis=1) < 1.5
    if not enough.any():
        return None
    quad = sub[pick[enough]]                                     # (H', 4, 3)
    a = np.concatenate([2 * quad, np.ones(quad.shape[:2] + (1,))], axis=2)
    b = np.sum(quad ** 2, axis=2)
    det = np.linalg.det(a)
    good = np.abs(det) > 1e-12
    if not good.any():
        return None
    sol = np.linalg.solve(a[good], b[good][..., None])[..., 0]
    centres = sol[:, :3]
    radii = np.sqrt(np.maximum(sol[:, 3] + np.sum(centres ** 2, axis=1), 0.0))
    ok = (radii >= radius_range[0]) & (radii <= radius_range[1])
    if not ok.any():
        return None
    centres, radii = centres[ok], radii[ok]
    cd2 = sq[None] + np.einsum("hk,hk->h", centres, centres)[:, None] - 2.0 * (centres @ sub.T)
    resid = np.abs(np.sqrt(np.maximum(cd2, 0.0)) - radii[:, None])
    best = int(np.argmax((resid <= tolerance).sum(axis=1)))
    c, r = centres[best], float(radii[best])
    for _ in range(2):
        inl = np.abs(_dist(points, c) - r) <= tolerance
        if inl.sum() < 8:
            return None
        c2, r2 = fit_sphere_lsq(points[inl])
        if not (radius_range[0] <= r2 <= radius_range[1]):
            break
        c, r = c2, r2
    inl = np.abs(_dist(points, c) - r) <= tolerance
    return SphereFit(c, r, inl)


def _dist(points: np.ndarray, c: np.ndarray) -> np.ndarray:
    d = points - c
    return np.sqrt(np.einsum("ij,ij->i", d, d))


def fit_circle_xy(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic (Kåsa) least-squares circle through 2-D points: (centre (2,), radius)."""
    a = np.column_stack([2 * xy, np.ones(len(xy))])
    b = np.sum(xy**2, axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    centre = sol[:2]
    radius = float(np.sqrt(max(sol[2] + centre @ centre, 0.0)))
    return centre, radius
