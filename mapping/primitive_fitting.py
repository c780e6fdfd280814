"""Fit the hard-obstacle primitives of Bac 2015 §2.3.1 (cylinders) to labelled points.

A single viewpoint sees only the near half of a stem or fruit, so fits account for it: a fruit's axis
comes from a circle fit of its horizontal section; a stem's axis is set back from the visible surface
by π/4·r, the mean depth of a cylinder's visible half when sampled uniformly across the image.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest.mapping.fruit_geometry import azimuth_of, side_of_azimuth, stem_offset
from harvest.mapping.types import CylinderChain, FruitPrimitive, FruitSide
from harvest.perception.geometry_fits import fit_circle_xy
from harvest.perception.types import Label


@dataclass(frozen=True, slots=True)
class PrimitiveFitConfig:
    fruit_radius_range_m: tuple[float, float] = (0.025, 0.075)  # plausible sweet-pepper radii
    fruit_min_points: int = 40
    fruit_band_fraction: float = 0.15   # circle fit on points within ±15 % of the height about the middle
    stem_radius_range_m: tuple[float, float] = (0.004, 0.02)
    stem_min_points: int = 30
    stem_min_height_m: float = 0.15                   # a stem spans the view; a stray leaf patch does not
    stem_z_extent_m: tuple[float, float] = (0.0, 2.0)  # stems continue beyond the view: extend to these
    wire_radius_m: float = 0.0015
    wire_bin_m: float = 0.03                          # wire polyline: one vertex per height bin
    stem_search_radius_m: float = 0.12                 # a fruit further than this from every stem: no stem
    # A fruit's surface as a vertical spheroid (the simulator's shape; a pepper is roughly one): centre, width
    # and height from all its points, not only the mid band and the (occluded, grazing) top and bottom.
    fruit_spheroid_fit: bool = True
    fruit_spheroid_max_shift_m: float = 0.01   # ASSUMPTION: farther from the section fit = a bad fit, not used


def fit_stem(points: np.ndarray, instance: int, view_origin: np.ndarray, extra_radius: float,
             config: PrimitiveFitConfig) -> CylinderChain | None:
    """A straight stem through the points (PCA axis), set back to the true axis, extended in z."""
    if len(points) < config.stem_min_points or np.ptp(points[:, 2]) < config.stem_min_height_m:
        return None
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    axis = vt[0] if vt[0, 2] >= 0 else -vt[0]
    if axis[2] < 0.7:   # not a near-vertical structure: not a stem
        return None
    view = centroid - view_origin
    view[2] = 0.0
    view /= max(np.linalg.norm(view), 1e-9)
    lateral = np.cross(axis, view)
    lateral /= max(np.linalg.norm(lateral), 1e-9)
    offsets = (points - centroid) @ lateral
    lo, hi = np.percentile(offsets, [3, 97])
    radius = float(np.clip(0.5 * (hi - lo), *config.stem_radius_range_m))
    centre = centroid + view * radius * np.pi / 4.0
    z0, z1 = config.stem_z_extent_m
    ends = [centre + axis * (z - centre[2]) / axis[2] for z in (z0, z1)]
    return CylinderChain(Label.STEM, instance, np.array(ends), radius + extra_radius)


def fit_wire(points: np.ndarray, instance: int, config: PrimitiveFitConfig) -> CylinderChain | None:
    """A polyline through the height-binned centroids of the visible wire points."""
    if len(points) < 4:
        return None
    bins = np.floor(points[:, 2] / config.wire_bin_m).astype(np.int64)
    uniq, inv = np.unique(bins, return_inverse=True)
    if len(uniq) < 2:
        return None
    sums = np.zeros((len(uniq), 3))
    np.add.at(sums, inv.reshape(-1), points)
    counts = np.bincount(inv.reshape(-1), minlength=len(uniq))[:, None]
    return CylinderChain(Label.WIRE, instance, sums / counts, config.wire_radius_m)


def fit_spheroid(points: np.ndarray) -> tuple[np.ndarray, float, float] | None:
    """Algebraic least-squares vertical spheroid ((x−a)² + (y−c)²)/r² + (z−z₀)²/b² = 1: (centre, r, b).

    Linear in (2a, 2c, k₁, k₂, k₀) from x² + y² = 2a·x + 2c·y + k₁z² + k₂z + k₀ with k₁ = −r²/b²,
    k₂ = −2z₀k₁; None when the quadric is not a closed spheroid (k₁ ≥ 0).
    """
    if len(points) < 10:
        return None
    mean = points.mean(axis=0)
    p = points - mean   # centred for conditioning
    a = np.column_stack([2 * p[:, 0], 2 * p[:, 1], p[:, 2] ** 2, p[:, 2], np.ones(len(p))])
    b = p[:, 0] ** 2 + p[:, 1] ** 2
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    cx, cy, k1, k2, k0 = sol
    if not k1 < 0:
        return None
    z0 = -k2 / (2 * k1)
    r2 = k0 + cx * cx + cy * cy - k1 * z0 * z0
    if not r2 > 0:
        return None
    half_height = float(np.sqrt(-r2 / k1))
    return np.array([cx, cy, z0]) + mean, float(np.sqrt(r2)), half_height


def fit_fruit(points: np.ndarray, instance: int, view_origin: np.ndarray, stems: list[CylinderChain],
              config: PrimitiveFitConfig) -> FruitPrimitive | None:
    """A vertical cylinder (Bac 2015 §2.3.1) from the circle fit of the fruit's horizontal section, refined
    by the spheroid fit of all its points when the two agree; ``stem_offset_m`` to the nearest stem."""
    if len(points) < config.fruit_min_points:
        return None
    r_lo, r_hi = config.fruit_radius_range_m
    z_lo, z_hi = np.percentile(points[:, 2], [1, 99])
    z_mid = 0.5 * (z_lo + z_hi)
    # The horizontal section is widest at mid-height; fit the circle on the band there only.
    band = np.abs(points[:, 2] - z_mid) <= config.fruit_band_fraction * (z_hi - z_lo)
    centre_xy, radius = fit_circle_xy(points[band, :2] if band.sum() >= 10 else points[:, :2])
    centroid = points.mean(axis=0)
    if not (r_lo <= radius <= r_hi) or np.linalg.norm(centre_xy - centroid[:2]) > r_hi:
        # Degenerate arc: fall back on the visible extent, set back along the view ray.
        lateral = np.ptp(points[:, 0]) if abs(centroid[0] - view_origin[0]) < abs(centroid[1] - view_origin[1]) \
            else np.ptp(points[:, 1])
        radius = float(np.clip(0.5 * lateral, r_lo, r_hi))
        view = centroid[:2] - view_origin[:2]
        centre_xy = centroid[:2] + view / max(np.linalg.norm(view), 1e-9) * radius * 0.5
    centre = np.array([centre_xy[0], centre_xy[1], z_mid])
    height = float(max(z_hi - z_lo, radius))
    spheroid = fit_spheroid(points) if config.fruit_spheroid_fit else None
    if spheroid is not None:
        s_centre, s_radius, s_half_height = spheroid
        # Trusted only where it agrees with the section fit (a partial or noisy arc can make it wander).
        if r_lo <= s_radius <= r_hi and np.linalg.norm(s_centre[:2] - centre[:2]) <= config.fruit_spheroid_max_shift_m \
                and abs(s_centre[2] - z_mid) <= 0.5 * height and z_hi - z_lo <= 2.0 * s_half_height <= 2.0 * height:
            centre, radius, height = s_centre, s_radius, 2.0 * s_half_height
    stem_instance, azimuth, side, offset = -1, 0.0, FruitSide.UNKNOWN, -1.0
    best = config.stem_search_radius_m
    for stem in stems:
        p0, p1 = stem.points[0], stem.points[-1]
        t = (centre[2] - p0[2]) / (p1[2] - p0[2])
        axis_xy = (p0 + t * (p1 - p0))[:2]
        d = float(np.linalg.norm(centre[:2] - axis_xy))
        if d < best:
            best, stem_instance = d, stem.instance
            azimuth = azimuth_of(centre[:2] - axis_xy)
            side = side_of_azimuth(azimuth)
            offset = stem_offset(d, radius, stem.radius)
    return FruitPrimitive(instance, centre, 2 * radius, height, azimuth, side, stem_instance, offset)
