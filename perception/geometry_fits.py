"""Shape fits used by segmentation and mapping: RANSAC near-vertical lines (stem axes) and spheres (fruit),
and the algebraic circle fit of horizontal cross-sections (fruit and cucumber widths).

The RANSAC fits draw every random number from the Generator passed in (the same draws, in the same order, as
their former all-numpy versions) and do the arithmetic in one compiled pass (numba): a fit is a few hundred
small array operations in numpy, most of a frame's grouping time.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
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
    """The near-vertical line with most points within ``tolerance`` (m), refined by PCA on its inliers.

    The random draws here (a subsample of ``sample`` points, two points per hypothesis), the arithmetic in
    ``_ransac_line_kernel`` (one compiled pass: its sums need not be numpy's, so a fit may differ from the
    former all-numpy one in the last bits, and a point at the tolerance to within them may change sides).
    """
    points = np.ascontiguousarray(points, np.float64)
    n = len(points)
    if n < 10:
        return None
    sub = points if n <= sample else points[rng.choice(n, sample, replace=False)]
    first = rng.integers(len(sub), size=hypotheses)
    second = rng.integers(len(sub), size=hypotheses)
    found, point, direction, inliers = _ransac_line_kernel(points, np.ascontiguousarray(sub), first, second,
                                                           float(tolerance), float(min_dz), float(min_axis_z))
    return LineFit(point, direction, inliers) if found else None


@numba.njit(cache=True)
def _line_inliers(points, p, d, tol, out):
    """Distances of points from the line p + t·d (d unit) within ``tol`` into ``out``; their count."""
    count = 0
    for i in range(points.shape[0]):
        r0, r1, r2 = points[i, 0] - p[0], points[i, 1] - p[1], points[i, 2] - p[2]
        t = r0 * d[0] + r1 * d[1] + r2 * d[2]
        e0, e1, e2 = r0 - t * d[0], r1 - t * d[1], r2 - t * d[2]
        out[i] = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2) <= tol
        count += out[i]
    return count


@numba.njit(cache=True)
def _unit_up(d):
    """d scaled to unit length, pointing up (z ≥ 0)."""
    norm = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    sign = -1.0 if d[2] / norm < 0 else 1.0
    return d * (sign / norm)


@numba.njit(cache=True)
def _ransac_line_kernel(points, sub, first, second, tol, min_dz, min_axis_z):
    n, m = points.shape[0], sub.shape[0]
    best, best_count = -1, -1
    for h in range(first.shape[0]):
        a, b = sub[first[h]], sub[second[h]]
        d = b - a
        length = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        if not (abs(d[2]) >= min_dz and abs(d[2]) >= min_axis_z * max(length, 1e-12)):
            continue
        d = d / length
        count = 0
        for i in range(m):
            r0, r1, r2 = sub[i, 0] - a[0], sub[i, 1] - a[1], sub[i, 2] - a[2]
            t = r0 * d[0] + r1 * d[1] + r2 * d[2]
            count += r0 * r0 + r1 * r1 + r2 * r2 - t * t <= tol * tol
        if count > best_count:
            best, best_count = h, count
    inliers = np.zeros(n, np.bool_)
    if best < 0:
        return False, np.zeros(3), np.zeros(3), inliers
    p = sub[first[best]].copy()
    d = _unit_up(sub[second[best]] - p)
    count = _line_inliers(points, p, d, tol, inliers)
    for _ in range(2):   # refine: PCA on the inliers (their scatter's main eigenvector), then re-select
        if count < 5:
            return False, p, d, inliers
        p = np.zeros(3)
        for i in range(n):
            if inliers[i]:
                p += points[i]
        p /= count
        scatter = np.zeros((3, 3))
        for i in range(n):
            if inliers[i]:
                r = points[i] - p
                for j in range(3):
                    for k in range(3):
                        scatter[j, k] += r[j] * r[k]
        _, vectors = eigh3(scatter)
        d = _unit_up(vectors[:, 2].copy())
        count = _line_inliers(points, p, d, tol, inliers)
    return d[2] >= min_axis_z, p, d, inliers


def ransac_sphere(points: np.ndarray, rng: np.random.Generator, radius_range: tuple[float, float],
                  tolerance: float, *, hypotheses: int = 40, sample: int = 350,
                  neighbourhood: float = 0.05) -> SphereFit | None:
    """Sphere with radius in ``radius_range`` and most points within ``tolerance`` of its surface.

    Minimal samples are local (3 partners within ``neighbourhood`` of a random seed point), so one
    fruit among leaves still yields clean hypotheses. The random draws here (a subsample of ``sample``
    points, a seed and a random key per subsample point per hypothesis: the three nearby points of smallest
    key are the partners), the arithmetic in ``_ransac_sphere_kernel`` (one compiled pass, its float sums
    not numpy's: a fit may differ from the former all-numpy one in the last bits).
    """
    points = np.ascontiguousarray(points, np.float64)
    n = len(points)
    if n < 12:
        return None
    sub = points if n <= sample else points[rng.choice(n, sample, replace=False)]
    seeds = rng.integers(len(sub), size=hypotheses)
    keys = rng.random((hypotheses, len(sub)))
    found, centre, radius, inliers = _ransac_sphere_kernel(
        points, np.ascontiguousarray(sub), seeds, keys, float(radius_range[0]), float(radius_range[1]),
        float(tolerance), float(neighbourhood))
    return SphereFit(centre, float(radius), inliers) if found else None


@numba.njit(cache=True)
def eigh3(matrix):
    """Eigenvalues ascending (3,) and eigenvectors as columns (3, 3) of a symmetric 3×3 matrix, by cyclic
    Jacobi rotations (plain loops: quick to compile and to run; as accurate as LAPACK's solver)."""
    a = matrix.copy()
    v = np.eye(3)
    for _ in range(JACOBI_MAX_SWEEPS):
        off = a[0, 1] * a[0, 1] + a[0, 2] * a[0, 2] + a[1, 2] * a[1, 2]
        if off == 0.0 or off <= JACOBI_TOLERANCE * (a[0, 0] * a[0, 0] + a[1, 1] * a[1, 1] + a[2, 2] * a[2, 2]):
            break
        for p in range(2):
            for q in range(p + 1, 3):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                tan = (1.0 if theta >= 0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                cos = 1.0 / np.sqrt(tan * tan + 1.0)
                sin = tan * cos
                for k in range(3):                   # a ← Jᵀ·a·J, v ← v·J
                    akp, akq = a[k, p], a[k, q]
                    a[k, p], a[k, q] = cos * akp - sin * akq, sin * akp + cos * akq
                for k in range(3):
                    apk, aqk = a[p, k], a[q, k]
                    a[p, k], a[q, k] = cos * apk - sin * aqk, sin * apk + cos * aqk
                for k in range(3):
                    vkp, vkq = v[k, p], v[k, q]
                    v[k, p], v[k, q] = cos * vkp - sin * vkq, sin * vkp + cos * vkq
    order = np.argsort(np.array([a[0, 0], a[1, 1], a[2, 2]]))
    values = np.empty(3)
    vectors = np.empty((3, 3))
    for j in range(3):
        values[j] = a[order[j], order[j]]
        for i in range(3):
            vectors[i, j] = v[i, order[j]]
    return values, vectors


#: ``eigh3``: Jacobi sweeps until the off-diagonal mass is this small against the diagonal's (squared machine
#: precision: converged to the last bit; a 3×3 matrix takes 4–6 sweeps), at most this many.
JACOBI_TOLERANCE = np.finfo(np.float64).eps ** 2
JACOBI_MAX_SWEEPS = 32


@numba.njit(cache=True)
def solve_small(a, b):
    """x with a·x = b for a small square a (n, n), b (n,): Gaussian elimination with partial pivoting;
    (ok, x, |det a|), ok False for an exactly singular a (no exception inside compiled loops)."""
    n = b.shape[0]
    a = a.copy()
    b = b.copy()
    det = 1.0
    for col in range(n):
        piv = col
        for r in range(col + 1, n):
            if abs(a[r, col]) > abs(a[piv, col]):
                piv = r
        if a[piv, col] == 0.0:
            return False, np.zeros(n), 0.0
        if piv != col:
            for k in range(n):
                a[col, k], a[piv, k] = a[piv, k], a[col, k]
            b[col], b[piv] = b[piv], b[col]
        det *= a[col, col]
        for r in range(col + 1, n):
            f = a[r, col] / a[col, col]
            for k in range(col, n):
                a[r, k] -= f * a[col, k]
            b[r] -= f * b[col]
    x = np.zeros(n)
    for r in range(n - 1, -1, -1):
        acc = b[r]
        for k in range(r + 1, n):
            acc -= a[r, k] * x[k]
        x[r] = acc / a[r, r]
    return True, x, abs(det)


@numba.njit(cache=True)
def sphere_lsq(points, mask):
    """Algebraic least-squares sphere of the masked points, |p|² = 2 c·p + k, r² = k + |c|², by the 4×4
    normal equations on points centred at their mean: (ok, centre, radius)."""
    count = 0
    mean = np.zeros(3)
    for i in range(points.shape[0]):
        if mask[i]:
            mean += points[i]
            count += 1
    mean /= count
    ata = np.zeros((4, 4))
    atb = np.zeros(4)
    row = np.empty(4)
    for i in range(points.shape[0]):
        if mask[i]:
            q = points[i] - mean
            row[0], row[1], row[2], row[3] = 2 * q[0], 2 * q[1], 2 * q[2], 1.0
            rhs = q[0] * q[0] + q[1] * q[1] + q[2] * q[2]
            for j in range(4):
                atb[j] += row[j] * rhs
                for k in range(4):
                    ata[j, k] += row[j] * row[k]
    ok, sol, _ = solve_small(ata, atb)
    c = sol[:3]
    return ok, c + mean, np.sqrt(max(sol[3] + c[0] * c[0] + c[1] * c[1] + c[2] * c[2], 0.0))


@numba.njit(cache=True)
def _sphere_inliers(points, c, r, tol, out):
    count = 0
    for i in range(points.shape[0]):
        d0, d1, d2 = points[i, 0] - c[0], points[i, 1] - c[1], points[i, 2] - c[2]
        out[i] = abs(np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - r) <= tol
        count += out[i]
    return count


@numba.njit(cache=True)
def _ransac_sphere_kernel(points, sub, seeds, keys, r_min, r_max, tol, neighbourhood):
    n, m = points.shape[0], sub.shape[0]
    inliers = np.zeros(n, np.bool_)
    best_count, best_c, best_r = -1, np.zeros(3), 0.0
    a = np.empty((4, 4))
    b = np.empty(4)
    pick = np.empty(4, np.int64)
    for h in range(seeds.shape[0]):
        s = sub[seeds[h]]
        # The seed and the 3 points of smallest key within the neighbourhood of it.
        pick[0] = seeds[h]
        low = np.full(3, 2.0)
        for i in range(m):
            if i == seeds[h]:
                continue
            d0, d1, d2 = sub[i, 0] - s[0], sub[i, 1] - s[1], sub[i, 2] - s[2]
            if d0 * d0 + d1 * d1 + d2 * d2 > neighbourhood * neighbourhood:
                continue
            k = keys[h, i]
            if k < low[2]:
                j = 2
                while j > 0 and k < low[j - 1]:
                    low[j] = low[j - 1]
                    pick[j + 1] = pick[j]
                    j -= 1
                low[j] = k
                pick[j + 1] = i
        if low[2] >= 1.5:
            continue                                  # fewer than 3 partners nearby
        for r in range(4):
            q = sub[pick[r]]
            a[r, 0], a[r, 1], a[r, 2], a[r, 3] = 2 * q[0], 2 * q[1], 2 * q[2], 1.0
            b[r] = q[0] * q[0] + q[1] * q[1] + q[2] * q[2]
        ok, sol, det = solve_small(a, b)
        if not ok or det <= 1e-12:
            continue
        c = sol[:3]
        radius = np.sqrt(max(sol[3] + c[0] * c[0] + c[1] * c[1] + c[2] * c[2], 0.0))
        if not r_min <= radius <= r_max:
            continue
        count = 0
        for i in range(m):
            d0, d1, d2 = sub[i, 0] - c[0], sub[i, 1] - c[1], sub[i, 2] - c[2]
            count += abs(np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - radius) <= tol
        if count > best_count:
            best_count, best_c, best_r = count, c.copy(), radius
    if best_count < 0:
        return False, best_c, best_r, inliers
    c, r = best_c, best_r
    for _ in range(2):
        if _sphere_inliers(points, c, r, tol, inliers) < 8:
            return False, c, r, inliers
        ok, c2, r2 = sphere_lsq(points, inliers)
        if not ok or not r_min <= r2 <= r_max:
            break
        c, r = c2, r2
    _sphere_inliers(points, c, r, tol, inliers)
    return True, c, r, inliers


def fit_circle_xy(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic (Kåsa) least-squares circle through 2-D points: (centre (2,), radius)."""
    a = np.column_stack([2 * xy, np.ones(len(xy))])
    b = np.sum(xy**2, axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    centre = sol[:2]
    radius = float(np.sqrt(max(sol[2] + centre @ centre, 0.0)))
    return centre, radius
