"""Fruit from several views: associate FRUIT points into one fruit each, reject fragments, fit and score.

Association: the FRUIT points of all views are fused in world and clustered (``voxel_dbscan``); points of one
fruit seen from several views lie on the same surface, so they fall in one cluster whatever the view.

Evidence per cluster and view k (why: the ColourSegmenter sometimes takes a curled leaf for a green fruit in
one or two views, and the other views then see the same surface as leaf; a real fruit is fruit in every
view that sees its surface):

- ``n_fruit[k]``: the cluster's points that came from view k;
- ``n_other[k]``: view k's non-fruit hard points (stem, wire, leaf) within ``vote_radius_m`` of the cluster.

View k *supports* the cluster when ``n_fruit[k] >= view_min_points`` and ``n_fruit[k] >= n_other[k]``, and
*contradicts* it when ``n_other[k] >= view_min_points`` and ``n_other[k] > n_fruit[k]``.

A cluster becomes a fruit only when (named rejection reasons, :class:`FruitRejection`):

- ``TOO_FEW_POINTS``: it holds at least ``PrimitiveFitConfig.fruit_min_points`` points;
- ``TOO_FEW_VIEWS``: at least ``min_views`` views support it (capped at the number of views inserted, so a
  one-view map can still hold fruit, at low confidence);
- ``CONTRADICTED``: supporting / (supporting + contradicting) views >= ``min_agreement``;
- ``IMPLAUSIBLE_SIZE``: its visible extent fits a fruit: height and width at least ``min_visible_extent_m``,
  and no more than the largest plausible fruit (``fruit_radius_range_m``, ``max_height_m``);
- ``MERGED``: a cluster whose fitted cylinder overlaps a larger one's (its centre within that cylinder's
  radius horizontally and half its height vertically) is a piece of the same fruit and joins it (refitted).

Confidence in [0, 1] (the map's belief that this is one real fruit with the fitted geometry):
``confidence = view_term × agreement × shape_term`` with
``view_term = min(1, supporting views / full_confidence_views)``,
``agreement = supporting / (supporting + contradicting)``, and
``shape_term = exp(−(rms / shape_rms_scale_m)²)``, rms = the RMS radial residual of the mid-height band
points to the fitted circle (a fruit section is a circle; a fragment or two fruit fused are not).
"""
from __future__ import annotations

import enum
import logging
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from harvest.mapping.primitive_fitting import PrimitiveFitConfig, fit_fruit
from harvest.mapping.types import CylinderChain, FruitPrimitive
from harvest.perception.clustering import voxel_dbscan
from harvest.perception.types import Label

log = logging.getLogger(__name__)


class FruitRejection(str, enum.Enum):
    """Why a FRUIT cluster did not become a map fruit."""

    TOO_FEW_POINTS = "too_few_points"
    TOO_FEW_VIEWS = "too_few_views"
    CONTRADICTED = "contradicted"
    IMPLAUSIBLE_SIZE = "implausible_size"
    NOT_ROUND = "not_round"
    MERGED = "merged"


@dataclass(frozen=True, slots=True)
class FruitFusionConfig:
    """Association, fragment rejection and confidence of fused fruit (see the module docstring)."""

    view_min_points: int = 30            # a view with fewer of a cluster's points neither supports nor contradicts
    vote_radius_m: float = 0.008         # ASSUMPTION: ~4σ of the depth noise at 0.9 m (Nguyen 2012 model, 2 mm)
    min_views: int = 2                   # ASSUMPTION: a scan sees every point of the row from ≥ 2 stops
    min_agreement: float = 0.5           # more supporting than contradicting views (ties: kept)
    min_visible_extent_m: float = 0.02   # ASSUMPTION: smaller than a quarter of the smallest fruit: a speck
    max_height_m: float = 0.16           # ASSUMPTION: above the tallest sweet pepper (CropRowConfig 0.12 m)
    full_confidence_views: int = 3       # ASSUMPTION: centre and both sides: the section's arc is then covered
    max_circle_rms_m: float = 0.005      # ASSUMPTION: 2.5× depth noise; tuning seeds: fruit ≤ 1.9 mm, leaves ≥ 7.6
    shape_rms_scale_m: float = 0.004     # circle-fit RMS at which the shape term is 1/e (2× the depth noise)


@dataclass(frozen=True, slots=True)
class FruitCluster:
    """One fused cluster's evidence, kept for diagnosis (why a fruit was or was not mapped)."""

    points: np.ndarray          # (N, 3) float64 m, world
    n_fruit: np.ndarray         # (V,) int: the cluster's points from each view
    n_other: np.ndarray         # (V,) int: each view's non-fruit points within vote_radius_m of the cluster
    supporting: int
    contradicting: int
    rejection: FruitRejection | None
    fruit: FruitPrimitive | None
    circle_rms_m: float = float("nan")   # RMS radial residual to the fitted section (nan: not fitted)


def _circle_rms(points: np.ndarray, fruit: FruitPrimitive, band_fraction: float) -> float:
    """RMS radial residual (m) of the points within the mid-height band to the fruit's fitted section."""
    band = np.abs(points[:, 2] - fruit.centre[2]) <= band_fraction * fruit.height
    sel = points[band] if band.sum() >= 10 else points
    r = np.linalg.norm(sel[:, :2] - fruit.centre[None, :2], axis=1)
    return float(np.sqrt(np.mean((r - fruit.radius) ** 2)))


def _view_evidence(cluster_ids: np.ndarray, fruit_view: np.ndarray, fruit_pts: np.ndarray, n_clusters: int,
                   views: list[tuple[np.ndarray, np.ndarray]], radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(n_fruit, n_other), each (n_clusters, V): per cluster and view, its own points and contradicting points."""
    n_views = len(views)
    in_cluster = cluster_ids >= 0
    n_fruit = np.zeros((n_clusters, n_views), np.int64)
    np.add.at(n_fruit, (cluster_ids[in_cluster], fruit_view[in_cluster]), 1)
    n_other = np.zeros((n_clusters, n_views), np.int64)
    if not in_cluster.any():
        return n_fruit, n_other
    tree = cKDTree(fruit_pts[in_cluster])
    owner = cluster_ids[in_cluster]
    lo = fruit_pts[in_cluster].min(axis=0) - radius
    hi = fruit_pts[in_cluster].max(axis=0) + radius
    for k, (pts, labels) in enumerate(views):
        other = (labels != Label.FRUIT) & np.all((pts >= lo) & (pts <= hi), axis=1)
        if not other.any():
            continue
        d, idx = tree.query(pts[other], k=1, distance_upper_bound=radius)
        hit = np.isfinite(d)
        np.add.at(n_other[:, k], owner[idx[hit]], 1)
    return n_fruit, n_other


def fuse_fruit(views: list[tuple[np.ndarray, np.ndarray, np.ndarray]], stems: list[CylinderChain],
               fit: PrimitiveFitConfig, cluster_eps_m: float,
               config: FruitFusionConfig = FruitFusionConfig()) -> list[FruitCluster]:
    """Fruit from per-view (points (N, 3) m world, labels (N,) Label, sensor origin (3,)) of hard points.

    ``cluster_eps_m``: fused FRUIT points closer than this are one fruit (``MapBuilderConfig``).

    Returns every cluster with its evidence; the accepted ones carry ``fruit`` (instances 0.., in cluster
    size order). ``mapped_fruit`` picks those out.
    """
    c = config
    fruit_sel = [lab == Label.FRUIT for _, lab, _ in views]
    fruit_pts = np.concatenate([p[s] for (p, _, _), s in zip(views, fruit_sel)]) if views else np.zeros((0, 3))
    fruit_view = np.concatenate([np.full(int(s.sum()), k) for k, s in enumerate(fruit_sel)]) if views \
        else np.zeros(0, np.int64)
    fruit_org = np.concatenate([np.repeat(o[None], int(s.sum()), axis=0) for (_, _, o), s in zip(views, fruit_sel)]) \
        if views else np.zeros((0, 3))
    ids = voxel_dbscan(fruit_pts, cluster_eps_m, fit.fruit_min_points)
    n_clusters = int(ids.max()) + 1 if len(ids) else 0
    n_fruit, n_other = _view_evidence(ids, fruit_view, fruit_pts, n_clusters,
                                      [(p, lab) for p, lab, _ in views], c.vote_radius_m)
    min_views = max(1, min(c.min_views, len(views)))
    r_hi = fit.fruit_radius_range_m[1]
    out: list[FruitCluster] = []
    for cid in range(n_clusters):
        sel = ids == cid
        pts = fruit_pts[sel]
        nf, no = n_fruit[cid], n_other[cid]
        sup = int(np.sum((nf >= c.view_min_points) & (nf >= no)))
        con = int(np.sum((no >= c.view_min_points) & (no > nf)))
        rejection, fruit = None, None
        extent = np.ptp(pts, axis=0)
        if len(pts) < fit.fruit_min_points:
            rejection = FruitRejection.TOO_FEW_POINTS
        elif sup < min_views:
            rejection = FruitRejection.TOO_FEW_VIEWS
        elif sup / max(sup + con, 1) < c.min_agreement:
            rejection = FruitRejection.CONTRADICTED
        elif min(extent[2], max(extent[0], extent[1])) < c.min_visible_extent_m or extent[2] > c.max_height_m \
                or min(extent[0], extent[1]) > 2 * r_hi + cluster_eps_m:
            rejection = FruitRejection.IMPLAUSIBLE_SIZE
        rms = float("nan")
        if rejection is None:
            fruit = fit_fruit(pts, cid, fruit_org[sel].mean(axis=0), stems, fit)
            if fruit is None:
                rejection = FruitRejection.TOO_FEW_POINTS
            else:
                rms = _circle_rms(pts, fruit, fit.fruit_band_fraction)
                if rms > c.max_circle_rms_m:
                    rejection, fruit = FruitRejection.NOT_ROUND, None
        out.append(FruitCluster(pts, nf, no, sup, con, rejection, fruit, rms))
    out = _merge_overlapping(out, fruit_org, ids, stems, fit)
    return _scored(out, fit, c)


def _merge_overlapping(clusters: list[FruitCluster], fruit_org: np.ndarray, ids: np.ndarray,
                       stems: list[CylinderChain], fit: PrimitiveFitConfig) -> list[FruitCluster]:
    """A smaller accepted cluster whose centre lies in a larger one's cylinder joins it (one fruit, refitted)."""
    accepted = [i for i, cl in enumerate(clusters) if cl.fruit is not None]   # in size order, largest first
    out = list(clusters)
    for a_pos, a in enumerate(accepted):
        if out[a].fruit is None:
            continue
        for b in accepted[a_pos + 1:]:
            fa, fb = out[a].fruit, out[b].fruit
            if fb is None or out[b].rejection is not None:
                continue
            dxy = float(np.linalg.norm(fa.centre[:2] - fb.centre[:2]))
            dz = abs(float(fa.centre[2] - fb.centre[2]))
            if dxy <= fa.radius and dz <= 0.5 * fa.height:
                pts = np.concatenate([out[a].points, out[b].points])
                org = fruit_org[(ids == a) | (ids == b)].mean(axis=0)
                refit = fit_fruit(pts, a, org, stems, fit) or fa
                out[a] = replace(out[a], points=pts, n_fruit=out[a].n_fruit + out[b].n_fruit,
                                 n_other=np.maximum(out[a].n_other, out[b].n_other), fruit=refit,
                                 supporting=max(out[a].supporting, out[b].supporting))
                out[b] = replace(out[b], rejection=FruitRejection.MERGED, fruit=None)
    return out


def _scored(clusters: list[FruitCluster], fit: PrimitiveFitConfig, c: FruitFusionConfig) -> list[FruitCluster]:
    """Renumber the accepted fruit 0.. and attach their confidence and view count."""
    out, n = [], 0
    for cl in clusters:
        if cl.fruit is None:
            out.append(cl)
            continue
        view_term = min(1.0, cl.supporting / c.full_confidence_views)
        agreement = cl.supporting / max(cl.supporting + cl.contradicting, 1)
        rms = _circle_rms(cl.points, cl.fruit, fit.fruit_band_fraction)
        cl = replace(cl, circle_rms_m=rms)
        shape_term = float(np.exp(-((rms / c.shape_rms_scale_m) ** 2)))
        conf = float(np.clip(view_term * agreement * shape_term, 0.0, 1.0))
        out.append(replace(cl, fruit=replace(cl.fruit, instance=n, confidence=conf, views=cl.supporting)))
        n += 1
    return out


def mapped_fruit(clusters: list[FruitCluster]) -> tuple[FruitPrimitive, ...]:
    """The accepted fruit of :func:`fuse_fruit`, in instance order."""
    return tuple(cl.fruit for cl in clusters if cl.fruit is not None)
