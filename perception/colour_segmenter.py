"""Colour-and-geometry segmenter: per-point colour classes, then shape fits that settle what colour cannot.

1. Colour (HSV, OpenCV units): warm saturated → fruit (red/orange/yellow); unsaturated bright → wire
   candidate; green split by hue into yellow-green (stem candidate) and blue-green (leaf or green fruit);
   dark → OTHER (unlit background).
2. Stems: stem-coloured points clustered on horizontal position (stems stand near-vertical and fruit or
   leaves split them in the image), then a RANSAC near-vertical line per cluster (the stem axis); inliers
   within ``stem_inlier_m`` of it are STEM with the cluster's instance. The other stem-coloured points (a
   cluster with no near-vertical axis of ``stem_min_height_m``, or off the axis) become OTHER where they
   form a solid elongated piece (a stub, a peduncle: hard, unexplained) and LEAF otherwise (a blade of
   stem colour, scattered points).
3. Wires (thin-line detection): wire-coloured points within ``wire_to_stem_max_m`` of a fitted stem axis
   (the wire twists round its stem, Bac 2015 §2.2.2) are WIRE with that stem's instance; others OTHER.
4. Fruit: warm points and blue-green points are clustered in 3-D; in each cluster sequential RANSAC
   sphere fits find fruit (radius in ``fruit_radius_range_m``). Blue-green clusters become FRUIT only
   where a sphere is convincing (curved: its inliers are far from planar, centre behind the surface),
   otherwise LEAF: leaves are flat blades, green fruit are round. Fruit pieces split by an occluding
   leaf or stem are merged when their spheres coincide.

Deterministic: RANSAC draws from ``np.random.default_rng(config.seed)`` made afresh per call, so the same
cloud gives the same labels (replay compares them). Never reads ground truth.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import cv2
import numba
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from harvest.perception.clustering import voxel_dbscan
from harvest.perception.geometry_fits import (
    SphereFit,
    eigh3,
    ransac_line,
    ransac_sphere,
    solve_small,
    sphere_lsq,
)
from harvest.perception.types import Label, LabelledCloud

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class ColourSegmenterConfig:
    """HSV thresholds in OpenCV units (H 0..180, S and V 0..255), radii and tolerances in metres."""

    fruit_hue_ranges: tuple[tuple[int, int], ...] = ((0, 32), (160, 180))  # red, orange, yellow
    fruit_sat_min: int = 110
    green_hue_range: tuple[int, int] = (33, 95)
    green_sat_min: int = 60
    stem_leaf_hue_split: int = 60      # below: yellow-green stems; above: blue-green leaves / green fruit
    wire_sat_max: int = 80             # grey wire picks up saturation from white-balance shifts
    wire_val_min: int = 30
    dark_val_max: int = 25             # unlit background
    fruit_cluster_eps_m: float = 0.012
    fruit_min_points: int = 30
    fruit_radius_range_m: tuple[float, float] = (0.015, 0.065)
    fruit_sphere_tolerance_m: float = 0.007
    fruit_absorb_margin_m: float = 0.012   # cluster points inside sphere radius + this join the fruit
    absorb_leaf_in_fruit: bool = True      # leaf-coloured points inside a found ball join it (green fruit cut by
    #                                        an occluder); off when a classifier has already told them apart
    green_fruit_search: bool = True        # LEAF clusters are searched for balls and rods (green fruit)
    fruit_shape_checks: bool = False       # FRUIT clusters from a classifier: a rod is one fruit (a cucumber), rod
    #                                        pieces cut by a leaf join, a flat blade is a leaf ...
    flat_blade_check: bool = True          # ... (that last with this too: off for stereo, whose block matching
    #                                        flattens a small fruit below the plane test's RMS)
    fruit_ball_check: bool = False         # ... and one that is neither a rod nor a ball (the green search's
    #                                        "crossed blades" test on a least-squares sphere) is a leaf
    green_fruit_min_inliers: int = 150
    green_fruit_min_curvature: float = 0.06  # plane-fit RMS of sphere inliers / radius; a flat patch ≈ 0
    green_fruit_min_plane_rms_m: float = 0.003  # ... and in metres (a flat blade: the depth noise, ~2 mm)
    green_fruit_min_plane_to_sphere: float = 2.2  # plane-fit RMS / sphere-fit RMS: ≈1 for a flat blade
    elongated_radius_range_m: tuple[float, float] = (0.01, 0.035)   # cucumber-like fruit (assumed sizes)
    elongated_min_aspect: float = 2.5       # PCA extent ratio along / across the vertical axis
    flat_min_extent_m: float = 0.02         # with a classifier: FRUIT clusters this wide and flatter than ...
    flat_max_rms_m: float = 0.0025          # ... this (the RGB-D depth noise at 1 m is ~1.7 mm) are leaves
    rod_merge_xy_m: float = 0.02            # pieces of one elongated fruit: horizontal centres this close ...
    rod_merge_gap_m: float = 0.12           # ... and this far apart in height at most (an occluding leaf's width)
    # ... and one of the two elongated itself (height / width, width = 2 × the 0.9-quantile half-width).
    # ASSUMPTION, from the RGB-D frames of seed 4545: a tomato's visible part is 0.9–1.3, a cucumber piece that
    # others join 2.1 or more; without it two tomatoes hanging one above the other became one fruit.
    rod_piece_min_aspect: float = 1.6
    green_fruit_max_residual_m: float = 0.004   # RMS off the sphere: a ball fits well, crossed blades not
    green_fruit_hint_min: float = 0.05     # with a classifier's hint: share of a leaf cluster's points it must
    #                                        think could be fruit before the cluster is searched (ASSUMPTION)
    fruit_merge_fraction: float = 0.6      # pieces whose sphere centres are within this × radius merge
    fruit_fragment_points: int = 300       # a fruit instance smaller than this is a fragment (edge, occluder) ...
    fruit_fragment_reach_m: float = 0.03   # ... and joins a larger fruit whose ball it is this close to
    fragment_curvature_check: bool = False  # a fragment that joined no fruit must be curved as a fruit's surface
    #                                         is (``_curved_like_fruit``), else it is a leaf; RGB-D only
    fragment_max_concave_per_m: float = 5.0  # ... convex towards the sensor: its other curvature at most this
    #                                          concave. ASSUMPTION: about twice the standard error of a 150–300
    #                                          point fragment's curvature at the RGB-D noise (1–3.5 /m measured)
    fragment_straight_min_z: float = 0.78  # ... or straight along a near-vertical line (a cucumber, a pepper's
    #                                        side). ASSUMPTION: the middle of the gap seen on the RGB-D fragments
    #                                        of seeds 2468, 4545, 4680, 5858: fruit 0.85–1.0, false 0.03–0.71
    stem_cluster_eps_m: float = 0.02
    stem_min_points: int = 40
    stem_inlier_m: float = 0.014           # distance of stem surface points from the fitted axis line
    stem_min_height_m: float = 0.15     # stems span the view; leaf patches do not
    stub_elongation_min: float = 3.0    # a stem-coloured piece this elongated (first / second principal spread)
                                        # is a stub, not a blade (blades are 0.45–0.65 as wide as long)
    stub_cluster_eps_m: float = 0.01    # 3-D clustering of the stem-coloured points that are not a stem
    stub_min_points: int = 20           # fewer: scattered edge points, not a solid piece (ASSUMPTION)
    stem_depth_slack_m: float = 0.05       # stem-coloured points this far off the axis along the view ray
    #                                        (depth error, e.g. stereo at a thin stem) still count as stem
    wire_to_stem_max_m: float = 0.03
    wire_lateral_max_m: float = 0.0        # ... and at most this far from the axis across the view; 0 = any.
    #                                        Stereo: see ``STEREO_WIRE_LATERAL_MAX_M``
    max_range_m: float = 1.5    # workspace gate: see ``beyond_range``
    seed: int = 0

    @classmethod
    def for_stereo(cls, **overrides) -> "ColourSegmenterConfig":
        """Stereo depth is noisier than RGB-D (σ_z = z²σ_d/(f b) ≈ 3–7 mm at 0.9 m): looser sphere residual.
        Block matching lends a stem's depth to the background beside it, which grey pipes and floor then
        pass for wire: a wire point must hug its stem across the view."""
        return replace(cls(green_fruit_max_residual_m=0.006, fruit_sphere_tolerance_m=0.01,
                           wire_lateral_max_m=STEREO_WIRE_LATERAL_MAX_M), **overrides)


#: A support wire is twisted round its stem (Bac 2015 §2.2.2), so across the view it lies within the stem's
#: radius (5–7 mm: the simulated stems are 10–14 mm thick) and the wire's own thickness (3 mm) of the stem's
#: axis, plus one stereo pixel (2 mm at 1 m). ASSUMPTION, from those sizes; block matching's halo reaches
#: 2–10 mm past a stem's edge (background labelled wire: 1–5 px from the crop, seed 4545).
STEREO_WIRE_LATERAL_MAX_M = 0.012


class ColourSegmenter:
    """Segmenter after colour classes and shape fits (see the module docstring); never reads ground truth."""

    def __init__(self, config: ColourSegmenterConfig = ColourSegmenterConfig()):
        self.config = config

    def classify(self, colours: np.ndarray) -> np.ndarray:
        """Per-point Label from colour alone (N×3 uint8 RGB → N uint8); green fruit come out LEAF."""
        c = self.config
        labels = np.full(len(colours), int(Label.OTHER), np.uint8)
        if len(colours) == 0:
            return labels
        h, s, v = self._hsv(colours)
        fruit = np.zeros(len(colours), bool)
        for lo, hi in c.fruit_hue_ranges:
            fruit |= (h >= lo) & (h <= hi)
        fruit &= s >= c.fruit_sat_min
        green = (h >= c.green_hue_range[0]) & (h <= c.green_hue_range[1]) & (s >= c.green_sat_min)
        wire = (s <= c.wire_sat_max) & (v >= c.wire_val_min)
        labels[wire] = Label.WIRE
        labels[green & (h < c.stem_leaf_hue_split)] = Label.STEM
        labels[green & (h >= c.stem_leaf_hue_split)] = Label.LEAF
        labels[fruit] = Label.FRUIT
        labels[v <= c.dark_val_max] = Label.OTHER
        return labels

    def _stub_or_leaf(self, pts: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Labels for stem-coloured points that are not a stem: each solid, elongated 3-D piece (a stub, a
        peduncle, a side shoot) OTHER, hard and unexplained, never a soft leaf the arm may push through;
        the rest (broad blades, scattered points) LEAF."""
        c = self.config
        out = np.full(len(idx), int(Label.LEAF), np.uint8)
        if len(idx) < c.stub_min_points:
            return out
        ids = voxel_dbscan(pts[idx], c.stub_cluster_eps_m, c.stub_min_points)
        for sel in _members(np.arange(len(idx)), ids):
            if _elongation(pts[idx[sel]]) >= c.stub_elongation_min:
                out[sel] = Label.OTHER
        return out

    @staticmethod
    def _hsv(colours: np.ndarray):
        hsv = cv2.cvtColor(np.ascontiguousarray(colours).reshape(-1, 1, 3), cv2.COLOR_RGB2HSV).reshape(-1, 3)
        hsv = hsv.astype(np.int32)
        return hsv[:, 0], hsv[:, 1], hsv[:, 2]

    def segment(self, cloud: LabelledCloud) -> LabelledCloud:
        labels = self.classify(cloud.colours)
        labels[beyond_range(cloud, self.config.max_range_m)] = Label.OTHER
        return self.group(cloud, labels)

    def group(self, cloud: LabelledCloud, labels: np.ndarray, fruit_hint: np.ndarray | None = None,
              fruit_clusters: np.ndarray | None = None) -> LabelledCloud:
        """Steps 2–4 on per-point class labels (N uint8): stem axes, wires, fruit instances; what else is done
        to fruit clusters is the config's (``green_fruit_search``: green fruit share the leaves' colour, but
        a ball or a thick vertical rod is not a blade; ``fruit_shape_checks``; ``absorb_leaf_in_fruit``).
        ``fruit_hint`` (N bool, a classifier's "could be fruit"): LEAF clusters with fewer than
        ``green_fruit_hint_min`` of their points hinted are not searched (leaves, most of them: time).
        ``fruit_clusters`` (one int per FRUIT point, in index order): their ``voxel_dbscan`` cluster ids at
        ``fruit_cluster_eps_m`` and ``fruit_min_points``, when the caller already has them (time)."""
        # Only the points of a class these steps look at (OTHER points stay as they are): the rest of the
        # cloud, the background beyond the workspace gate among it, costs nothing.
        work = np.flatnonzero(labels != Label.OTHER)
        sub_labels, sub_instances = self._group(cloud.points[work].astype(np.float64), labels[work],
                                                None if fruit_hint is None else fruit_hint[work], fruit_clusters,
                                                cloud.sensor_origin)
        labels = labels.copy()
        labels[work] = sub_labels
        instances = np.full(len(cloud), -1, np.int32)
        instances[work] = sub_instances
        return LabelledCloud(cloud.header, cloud.points, cloud.colours, labels, instances, cloud.sensor_origin,
                             cloud.free_beam_ends, cloud.pixels)

    def _group(self, pts: np.ndarray, labels: np.ndarray, fruit_hint: np.ndarray | None,
               fruit_clusters: np.ndarray | None, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``group`` on points (N, 3) float64 with their labels: (labels, instances), both (N,)."""
        c = self.config
        rng = np.random.default_rng(c.seed)
        # ``labels`` is the caller's own copy (``group`` passes ``labels[work]``): changed in place.
        instances = np.full(len(pts), -1, np.int32)

        # --- stems: horizontal clusters, RANSAC near-vertical axis each
        stem_idx = np.flatnonzero(labels == Label.STEM)
        axes = []
        if len(stem_idx):
            flat = pts[stem_idx].copy()
            flat[:, 2] = 0.0
            ids = voxel_dbscan(flat, c.stem_cluster_eps_m, c.stem_min_points)
            labels[stem_idx[ids < 0]] = Label.LEAF
            for members in _members(stem_idx, ids):
                fit = ransac_line(pts[members], rng, c.stem_inlier_m)
                if fit is None or np.ptp(pts[members[fit.inliers], 2]) < c.stem_min_height_m:
                    # Too short or crooked to be a stem: a stub or a blade of stem colour.
                    labels[members] = self._stub_or_leaf(pts, members)
                    continue
                inl = fit.inliers | _near_axis_laterally(pts[members], fit, origin, c.stem_inlier_m,
                                                         c.stem_depth_slack_m)
                labels[members[~inl]] = self._stub_or_leaf(pts, members[~inl])
                instances[members[inl]] = len(axes)
                axes.append(fit)

        # --- wires: thin grey lines hugging a stem axis
        wire_idx = np.flatnonzero(labels == Label.WIRE)
        if len(wire_idx):
            if axes:
                dist = np.stack([a.distance(pts[wire_idx]) for a in axes], axis=1)
                nearest = np.argmin(dist, axis=1)
                near = dist[np.arange(len(wire_idx)), nearest] <= c.wire_to_stem_max_m
                if c.wire_lateral_max_m > 0:
                    for k, axis in enumerate(axes):
                        on = np.flatnonzero(near & (nearest == k))
                        near[on] = _near_axis_laterally(pts[wire_idx[on]], axis, origin, c.wire_lateral_max_m,
                                                        np.inf)   # (along the view: the 3-D test above)
                instances[wire_idx[near]] = nearest[near].astype(np.int32)
                labels[wire_idx[~near]] = Label.OTHER
            else:
                labels[wire_idx] = Label.OTHER

        # --- fruit: spheres in warm clusters (always fruit) and in blue-green clusters (fruit if round)
        spheres: list[SphereFit] = []
        pieces: list[np.ndarray] = []   # point indices per fruit piece
        passes = ((Label.FRUIT, True), (Label.LEAF, False)) if c.green_fruit_search else ((Label.FRUIT, True),)
        for label, certain in passes:
            idx = np.flatnonzero(labels == label)
            if not len(idx):
                continue
            if label == Label.FRUIT and fruit_clusters is not None and len(fruit_clusters) == len(idx):
                ids = fruit_clusters
            else:
                ids = voxel_dbscan(pts[idx], c.fruit_cluster_eps_m, c.fruit_min_points)
            if certain:
                labels[idx[ids < 0]] = Label.OTHER   # specks too small to be fruit
            for members in _members(idx, ids):
                if not certain and fruit_hint is not None and fruit_hint[members].mean() < c.green_fruit_hint_min:
                    continue
                p = pts[members]
                shape_checks = certain and c.fruit_shape_checks
                if shape_checks and c.flat_blade_check and _flat_blade(p, c):
                    labels[members] = Label.LEAF    # a classifier's FRUIT that is a flat blade: a leaf
                    continue
                whole = _vertical_cylinder(p, np.ones(len(members), bool), origin, c) if shape_checks else None
                # Neither a rod nor a ball as a whole: leaves the classifier took for fruit, perhaps round a
                # fruit; only what the green search's own tests find in it is fruit, the rest leaf.
                unsure = whole is None and shape_checks and c.fruit_ball_check and _crossed_blades(p, c)
                if whole is not None:     # an elongated fruit (cucumber): one instance, not a chain of balls
                    found = [(SphereFit(p.mean(axis=0), 0.0, whole), whole)]
                else:
                    found = list(self._fruit_in_cluster(p, origin, rng, certain and not unsure))
                if unsure:
                    labels[members] = Label.LEAF
                elif certain:
                    # Warm points are fruit whatever the fits say: unclaimed ones join the nearest sphere.
                    if not found:
                        found = [(SphereFit(p.mean(axis=0), 0.0, np.ones(len(members), bool)),
                                  np.ones(len(members), bool))]
                    claimed = np.any([sel for _, sel in found], axis=0)
                    if not claimed.all():
                        d = np.stack([np.linalg.norm(p - sph.centre, axis=1) for sph, _ in found], 1)
                        owner = np.argmin(d, axis=1)
                        for j, (_, sel) in enumerate(found):
                            sel |= ~claimed & (owner == j)
                for sph, sel in found:
                    spheres.append(sph)
                    pieces.append(members[sel])
                    labels[members[sel]] = Label.FRUIT
        # Pieces of a green fruit cut off by an occluder: leaf-coloured points inside a found ball join it.
        leaf_idx = np.flatnonzero(labels == Label.LEAF) if c.absorb_leaf_in_fruit else np.zeros(0, np.int64)
        balls = [k for k, sph in enumerate(spheres) if sph.radius > 0]
        if balls and len(leaf_idx):
            # One KD-tree query for every ball; a leaf point joins the first ball that holds it.
            tree = cKDTree(pts[leaf_idx])
            taken = np.zeros(len(leaf_idx), bool)
            hits = tree.query_ball_point(np.array([spheres[k].centre for k in balls]),
                                         np.array([spheres[k].radius + c.fruit_absorb_margin_m for k in balls]))
            for k, hit in zip(balls, hits):
                hit = np.asarray(hit, np.int64)
                hit = hit[~taken[hit]]
                if len(hit):
                    taken[hit] = True
                    pieces[k] = np.concatenate([pieces[k], leaf_idx[hit]])
                    labels[leaf_idx[hit]] = Label.FRUIT
        fruit_id = _merge_pieces(spheres, c.fruit_merge_fraction)
        fruit_id = _absorb_fragments(pts, pieces, spheres, fruit_id, c.fruit_fragment_points,
                                     c.fruit_fragment_reach_m)
        if c.fruit_shape_checks:
            fruit_id = _merge_rod_pieces(pts, pieces, fruit_id, c)
        if c.fragment_curvature_check:
            fruit_id = _drop_flat_fragments(pts, pieces, fruit_id, labels, origin, c)
        for piece, fid in zip(pieces, fruit_id):
            if fid >= 0:
                instances[piece] = fid
        return labels, instances

    def _fruit_in_cluster(self, points: np.ndarray, origin: np.ndarray, rng: np.random.Generator,
                          certain: bool):
        """Yield (sphere, member mask) per fruit found in one cluster; at most three fruit per cluster."""
        c = self.config
        free = np.ones(len(points), bool)
        min_inliers = c.fruit_min_points if certain else c.green_fruit_min_inliers
        if not certain:
            if len(points) < min_inliers:
                return
            centroid = points.mean(axis=0)
            sv = np.linalg.svd(points - centroid, compute_uv=False)
            if sv[-1] / np.sqrt(len(points)) < c.green_fruit_min_plane_rms_m:
                return   # the whole cluster is flat: a leaf blade (or several in one plane)
        for _ in range(3):
            if free.sum() < min_inliers:
                return
            fi = np.flatnonzero(free)
            sph = ransac_sphere(points[fi], rng, c.fruit_radius_range_m, c.fruit_sphere_tolerance_m)
            if sph is None or sph.inliers.sum() < min_inliers or \
                    (not certain and not _is_round(points[fi[sph.inliers]], sph, origin, c)):
                if not certain:   # not a ball: perhaps an elongated fruit (cucumber) hanging vertically
                    sel = _vertical_cylinder(points, free, origin, c)
                    if sel is not None:
                        free &= ~sel
                        q = points[sel]
                        yield SphereFit(q.mean(axis=0), 0.0, sel), sel
                return
            inside = np.linalg.norm(points - sph.centre, axis=1) <= sph.radius + c.fruit_absorb_margin_m
            sel = free & inside
            sel[fi[sph.inliers]] = True
            free &= ~sel
            yield sph, sel


def _members(index: np.ndarray, ids: np.ndarray) -> list[np.ndarray]:
    """``[index[ids == k] for k in range(ids.max() + 1)]`` (noise, -1, left out) by one stable sort."""
    if not len(ids) or ids.max() < 0:
        return []
    order = np.argsort(ids, kind="stable")
    bounds = np.searchsorted(ids[order], np.arange(int(ids.max()) + 2))
    return [index[order[bounds[k]:bounds[k + 1]]] for k in range(len(bounds) - 1)]


def beyond_range(cloud: LabelledCloud, max_range_m: float) -> np.ndarray:
    """Mask of the points farther than ``max_range_m`` from the sensor: the next row, the floor, the frame.

    ASSUMPTION (issue 14): nothing the arm must see lies beyond 1.5 m of the camera. The platform camera
    stands 0.8–0.95 m from the stem line and the crop is about ±0.15 m deep, so the row's farthest
    returns, at the image corners, are at about 1.3 m; the next row stands 1.2 m or more behind it.
    Such points are OTHER (mapping still fuses them as occupied space), never fruit, stem or wire.
    """
    if len(cloud) == 0:
        return np.zeros(0, bool)
    return _beyond(np.ascontiguousarray(cloud.points, np.float32), _origin(cloud), float(max_range_m) ** 2)


def within_range(cloud: LabelledCloud, max_range_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points not ``beyond_range``: their indices (K,) int64, points (K, 3) float64 and colours (K, 3)
    uint8, gathered in the same pass."""
    return _within(np.ascontiguousarray(cloud.points, np.float32), np.ascontiguousarray(cloud.colours, np.uint8),
                   _origin(cloud), float(max_range_m) ** 2)


def _origin(cloud: LabelledCloud) -> np.ndarray:
    """The sensor origin as the compiled kernels take it (one C-contiguous float64 type: one compilation)."""
    return np.ascontiguousarray(cloud.sensor_origin, np.float64)


@numba.njit(cache=True)
def _within(points, colours, origin, limit):
    near = ~_beyond(points, origin, limit)
    index = np.flatnonzero(near)
    out = np.empty((index.shape[0], 3))
    col = np.empty((index.shape[0], 3), np.uint8)
    for k in range(index.shape[0]):
        for j in range(3):
            out[k, j] = points[index[k], j]
            col[k, j] = colours[index[k], j]
    return index, out, col


@numba.njit(cache=True)
def _beyond(points, origin, limit):
    """Squared distance from ``origin`` (float64) above ``limit``, per point: its terms summed as
    ``np.einsum("ij,ij->i", rel, rel)`` sums them (x² + z², then + y²), so the same decisions bit for bit."""
    out = np.empty(points.shape[0], np.bool_)
    for i in range(points.shape[0]):
        a = np.float64(points[i, 0]) - origin[0]
        b = np.float64(points[i, 1]) - origin[1]
        c = np.float64(points[i, 2]) - origin[2]
        out[i] = (a * a + c * c) + b * b > limit
    return out


def _near_axis_laterally(points: np.ndarray, fit, origin: np.ndarray, lateral_tol: float,
                         depth_tol: float) -> np.ndarray:
    """Points within ``lateral_tol`` of the axis across the view and ``depth_tol`` along it."""
    rel = points - fit.point
    rel -= np.outer(rel @ fit.direction, fit.direction)
    view = fit.point - origin
    view -= (view @ fit.direction) * fit.direction
    view /= max(np.linalg.norm(view), 1e-9)
    side = np.cross(fit.direction, view)
    return (np.abs(rel @ side) <= lateral_tol) & (np.abs(rel @ view) <= depth_tol)


#: ``_vertical_cylinder``'s fixed choices (ASSUMPTIONS, as they were): the principal axis within ~26° of
#: vertical; the cross-section taken over the middle 40 % of the rod's height between its 2 % and 98 %
#: quantiles (an elongated fruit tapers towards its ends; the tails are stray points); at least 20 points in it
#: for a circle fit.
ROD_MIN_AXIS_Z = 0.9
ROD_HEIGHT_QUANTILES = (0.02, 0.98)
ROD_BAND_HALF_WIDTH = 0.2
ROD_MIN_BAND_POINTS = 20


def _vertical_cylinder(points: np.ndarray, free: np.ndarray, origin: np.ndarray,
                       c: ColourSegmenterConfig) -> np.ndarray | None:
    """Mask of the free points forming the visible half of a near-vertical cylinder (an elongated fruit).

    Elongated along a near-vertical principal axis, curved across it (horizontal Kåsa circle fit with a
    radius in ``elongated_radius_range_m``, small residual, much better than a plane), centre behind
    the surface as seen from ``origin``. One compiled pass (``_rod_kernel``); the circle fit by its 3×3
    normal equations on centred points, the same least-squares circle as ``fit_circle_xy``'s SVD solve.
    """
    if np.count_nonzero(free) < c.green_fruit_min_inliers:
        return None
    found, mask = _rod_kernel(np.ascontiguousarray(points, np.float64), np.ascontiguousarray(free, np.bool_),
                              np.ascontiguousarray(origin, np.float64), float(c.elongated_min_aspect),
                              float(c.elongated_radius_range_m[0]), float(c.elongated_radius_range_m[1]),
                              float(c.green_fruit_max_residual_m), float(c.green_fruit_min_plane_to_sphere),
                              float(c.fruit_absorb_margin_m), ROD_MIN_AXIS_Z, ROD_HEIGHT_QUANTILES[0],
                              ROD_HEIGHT_QUANTILES[1], ROD_BAND_HALF_WIDTH, ROD_MIN_BAND_POINTS)
    return mask if found else None


@numba.njit(cache=True)
def _quantile(values, q):
    """``np.percentile(values, 100 q)`` (numpy's default linear method, its arithmetic) by a partial sort."""
    n = values.shape[0]
    virtual = (n - 1) * q
    if virtual >= n - 1:
        return values.max()
    lo = int(np.floor(virtual))
    part = values.copy()
    b = _select(part, lo + 1)                    # the sorted value at lo + 1; the smaller ones before it
    a = part[:lo + 1].max()                      # ... and at lo
    gamma = virtual - lo
    diff = b - a
    return b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma


@numba.njit(cache=True)
def _select(a, k):
    """Quickselect: reorder ``a`` in place so that a[k] is its k-th smallest value, the ones before it no
    larger (middle pivots: deterministic)."""
    lo, hi = 0, a.shape[0] - 1
    while lo < hi:
        pivot = a[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return a[k]


@numba.njit(cache=True)
def _rod_kernel(points, free, origin, min_aspect, r_lo, r_hi, max_residual, min_plane_to_sphere, margin,
                min_axis_z, q_lo, q_hi, band_half_width, min_band_points):
    idx = np.flatnonzero(free)
    n = idx.shape[0]
    mask = np.zeros(points.shape[0], np.bool_)
    centroid = np.zeros(3)
    for i in idx:
        centroid += points[i]
    centroid /= n
    cov = np.zeros((3, 3))
    for i in idx:
        r = points[i] - centroid
        for j in range(3):
            for k in range(3):
                cov[j, k] += r[j] * r[k]
    cov /= n
    evals, evecs = eigh3(cov)               # ascending: principal axis last
    if abs(evecs[2, 2]) < min_axis_z or np.sqrt(max(evals[2], 0.0)) < min_aspect * np.sqrt(max(evals[1], 0.0)):
        return False, mask
    z = points[idx, 2]
    z_lo, z_hi = _quantile(z, q_lo), _quantile(z, q_hi)
    mid, half = 0.5 * (z_lo + z_hi), band_half_width * (z_hi - z_lo)
    band = idx[np.abs(z - mid) <= half]
    m = band.shape[0]
    if m < min_band_points:
        return False, mask
    mx, my = 0.0, 0.0
    for i in band:
        mx += points[i, 0]
        my += points[i, 1]
    mx /= m
    my /= m
    ata = np.zeros((3, 3))
    atb = np.zeros(3)
    sxx, sxy, syy = 0.0, 0.0, 0.0
    for i in band:
        u, v = points[i, 0] - mx, points[i, 1] - my
        row = (2 * u, 2 * v, 1.0)
        rhs = u * u + v * v
        for j in range(3):
            atb[j] += row[j] * rhs
            for k in range(3):
                ata[j, k] += row[j] * row[k]
        sxx += u * u
        sxy += u * v
        syy += v * v
    solved, sol, _ = solve_small(ata, atb)
    if not solved:
        return False, mask                   # the cross-section's points on one line: no circle
    radius = np.sqrt(max(sol[2] + sol[0] * sol[0] + sol[1] * sol[1], 0.0))
    if not r_lo <= radius <= r_hi:
        return False, mask
    cx, cy = sol[0] + mx, sol[1] + my
    sq = 0.0
    for i in band:
        e = np.sqrt((points[i, 0] - cx) ** 2 + (points[i, 1] - cy) ** 2) - radius
        sq += e * e
    residual = np.sqrt(sq / m)
    # RMS distance from the best line through the cross-section: its covariance's smaller eigenvalue.
    a, b, d = sxx / m, sxy / m, syy / m
    plane_rms = np.sqrt(max(0.5 * (a + d) - np.sqrt(0.25 * (a - d) ** 2 + b * b), 0.0))
    behind = (cx - centroid[0]) * (centroid[0] - origin[0]) + (cy - centroid[1]) * (centroid[1] - origin[1]) > 0
    if not behind or residual > max_residual or plane_rms < min_plane_to_sphere * residual:
        return False, mask
    reach = radius + margin
    for i in idx:
        mask[i] = np.sqrt((points[i, 0] - cx) ** 2 + (points[i, 1] - cy) ** 2) <= reach
    return True, mask


def _is_round(inliers: np.ndarray, sph: SphereFit, origin: np.ndarray, c: ColourSegmenterConfig) -> bool:
    """A visible cap of a ball: inliers far from a plane and the centre behind them as seen from origin."""
    centroid = inliers.mean(axis=0)
    _, sv, _ = np.linalg.svd(inliers - centroid, full_matrices=False)
    plane_rms = sv[-1] / np.sqrt(len(inliers))
    behind = (sph.centre - centroid) @ (centroid - origin) > 0
    residual = np.sqrt(np.mean((np.linalg.norm(inliers - sph.centre, axis=1) - sph.radius) ** 2))
    if residual > c.green_fruit_max_residual_m or plane_rms < c.green_fruit_min_plane_to_sphere * residual:
        return False
    return bool(behind and plane_rms >= max(c.green_fruit_min_curvature * sph.radius, c.green_fruit_min_plane_rms_m))


#: ``_crossed_blades``: a cluster whose principal spread is this many times its second has a principal axis
#: worth the name (ASSUMPTION: a leaf blade is 1.5–2.2 times longer than wide, a cucumber piece cut by a
#: 6 cm leaf about 2.5, a sweet pepper up to 1.7; the leaves taken for fruit lay tilted, a cucumber upright).
UPRIGHT_MIN_ELONGATION = 1.5
#: ... and this spread across it (m) is thicker than a stem (ASSUMPTION: stems here are at most 14 mm thick,
#: so their visible half spreads at most 5 mm; measured 2.5–5.6 mm on stem pieces the network called fruit,
#: 7–9.5 mm on cucumbers, seeds 1357, 2468, 6868 and 9292).
UPRIGHT_MIN_SPREAD_M = 0.006


def _crossed_blades(points: np.ndarray, c: ColourSegmenterConfig) -> bool:
    """Points no ball fits (``_is_round``'s first test, on their least-squares sphere): RMS off the sphere
    above ``green_fruit_max_residual_m`` and the plane fit not ``green_fruit_min_plane_to_sphere`` times
    worse. An upright cluster thicker than a stem (principal axis within ``ROD_MIN_AXIS_Z`` of vertical,
    ``UPRIGHT_MIN_ELONGATION`` times longer than wide, ``UPRIGHT_MIN_SPREAD_M`` across) is left alone: a
    cucumber, whole or in pieces, is no ball either.

    Chosen on the network's RGB-D frames of sweet pepper seeds 3737, 4545 and 5858 (24 frames): the 7 leaf
    clusters it called fruit lay 4.2–9.9 mm off their sphere with plane / sphere 0.2–1.1, round and tilted;
    its 68 fruit 0.8–3.8 mm off, with 1.8 or more. The upright exemption was added on cucumber seeds 1357
    and 2468, where whole cucumbers failed the ball test and the green search did not always find them
    again (see ``fruit_ball_check`` on which clouds it runs)."""
    if len(points) < 4:
        return False
    centred = points - points.mean(axis=0)
    evals, evecs = np.linalg.eigh(np.cov(centred.T, bias=True))
    across = np.sqrt(max(evals[1], 0.0))
    if abs(evecs[2, 2]) >= ROD_MIN_AXIS_Z and across >= UPRIGHT_MIN_SPREAD_M and \
            np.sqrt(max(evals[2], 0.0)) >= UPRIGHT_MIN_ELONGATION * across:
        return False
    ok, centre, radius = sphere_lsq(np.ascontiguousarray(points, np.float64), np.ones(len(points), np.bool_))
    if not ok:
        return True
    residual = float(np.sqrt(np.mean((np.linalg.norm(points - centre, axis=1) - radius) ** 2)))
    plane_rms = float(np.sqrt(max(evals[0], 0.0)))
    return residual > c.green_fruit_max_residual_m and plane_rms < c.green_fruit_min_plane_to_sphere * residual


def _merge_pieces(spheres: list[SphereFit], fraction: float) -> list[int]:
    """Instance id per piece; pieces whose fitted centres nearly coincide are one fruit (connected components
    of the "same fruit" graph, ``scipy.sparse.csgraph``), ids in order of first appearance."""
    n = len(spheres)
    if n == 0:
        return []
    centre = np.array([s.centre for s in spheres], float).reshape(n, 3)
    radius = np.array([s.radius for s in spheres], float)
    gap = np.linalg.norm(centre[:, None, :] - centre[None, :, :], axis=2)
    same = (gap <= fraction * np.minimum(radius[:, None], radius[None, :])) & (radius[:, None] > 0) & (radius[None, :] > 0)
    _, labels = connected_components(csr_matrix(same), directed=False)
    return _dense_ids(labels)


def _dense_ids(ids) -> list[int]:
    """Instance ids renumbered 0, 1, … in order of first appearance; a negative id (no instance) stays -1."""
    values = [int(v) for v in np.asarray(ids).tolist()]
    order = {v: i for i, v in enumerate(dict.fromkeys(v for v in values if v >= 0))}
    return [order[v] if v >= 0 else -1 for v in values]


def _absorb_fragments(pts: np.ndarray, pieces: list[np.ndarray], spheres: list[SphereFit], fruit_id: list[int],
                      min_points: int, reach: float) -> list[int]:
    """Small fruit instances near a larger fruit's sphere become part of it (stereo edge fragments,
    pieces cut off by a stem); ids are then renumbered densely in order of first appearance."""
    ids = np.asarray(fruit_id, np.int64)
    if not len(ids):
        return fruit_id
    n_ids = int(ids.max()) + 1
    size = np.zeros(n_ids, np.int64)
    for piece, fid in zip(pieces, ids):
        size[fid] += len(piece)
    big = [k for k in range(len(pieces)) if size[ids[k]] >= min_points and spheres[k].radius > 0]
    for k in range(len(pieces)):
        if size[ids[k]] >= min_points or not big or not len(pieces[k]):
            continue
        centroid = pts[pieces[k]].mean(axis=0)
        gaps = [np.linalg.norm(centroid - spheres[b].centre) - spheres[b].radius for b in big]
        j = int(np.argmin(gaps))
        if gaps[j] <= reach:
            ids[ids == ids[k]] = ids[big[j]]
    return _dense_ids(ids)


def _drop_flat_fragments(pts: np.ndarray, pieces: list[np.ndarray], fruit_id: list[int], labels: np.ndarray,
                         origin: np.ndarray, c: ColourSegmenterConfig) -> list[int]:
    """Fruit instances still smaller than ``fruit_fragment_points`` (they joined no larger fruit) that are not
    curved like a fruit (``_curved_like_fruit``) become leaf: their pieces' labels LEAF, their id -1; the
    other ids are renumbered densely in order. On the RGB-D frames of four tuning seeds the five such false
    fruit were leaf edges and curls of 160–270 points, flat, saddle-shaped or bent one way only."""
    ids = np.asarray(fruit_id, np.int64)
    if not len(ids):
        return fruit_id
    out = ids.copy()
    for fid in np.unique(ids):
        members = np.concatenate([pieces[k] for k in np.flatnonzero(ids == fid)])
        if len(members) < c.fruit_fragment_points and not _curved_like_fruit(pts[members], origin, c):
            labels[members] = Label.LEAF
            out[ids == fid] = -1
    return _dense_ids(out)


#: The quadric's coefficients (x², xy, y², x, y, 1): fewer points cannot fit it.
QUADRIC_TERMS = 6


def _curved_like_fruit(points: np.ndarray, origin: np.ndarray, c: ColourSegmenterConfig) -> bool:
    """The surface as a quadric over its principal plane, height towards the sensor: a fruit's visible part is
    convex towards the sensor, in its most curved direction at least as a ball of the largest fruit radius
    (``fruit_radius_range_m``), and either as curved in the other (a ball's cap) or straight along a
    near-vertical line (``fragment_straight_min_z``: a cucumber, a pepper's side), never more than
    ``fragment_max_concave_per_m`` concave. A leaf's edge is flat, a saddle or bent one way only."""
    if len(points) < QUADRIC_TERMS:
        return False
    centroid = points.mean(axis=0)
    q = points - centroid
    _, axes = np.linalg.eigh(q.T @ q)                   # ascending spread: normal, across, along
    normal, across, along = axes[:, 0], axes[:, 1], axes[:, 2]
    if normal @ (origin - centroid) < 0:
        normal = -normal
    x, y, h = q @ along, q @ across, q @ normal
    design = np.column_stack([x * x, x * y, y * y, x, y, np.ones_like(x)])
    a, b, cc = np.linalg.lstsq(design, h, rcond=None)[0][:3]
    curvature, directions = np.linalg.eigh(np.array([[2.0 * a, b], [b, 2.0 * cc]]))   # most convex first
    least_curved = 1.0 / c.fruit_radius_range_m[1]
    if curvature[0] > -least_curved or curvature[1] > c.fragment_max_concave_per_m:
        return False
    if curvature[1] <= -least_curved:
        return True
    straight = along * directions[0, 1] + across * directions[1, 1]
    return bool(abs(straight[2]) >= c.fragment_straight_min_z)


def _flat_blade(points: np.ndarray, c: ColourSegmenterConfig) -> bool:
    """A cluster wide enough to show a fruit's curvature (second principal extent ≥ ``flat_min_extent_m``)
    that lies within the depth noise of a plane (RMS < ``flat_max_rms_m``): a leaf, not a fruit. A fruit's
    visible cap 3 cm across on a 3.5 cm radius bulges about 3 mm; a blade not at all."""
    if len(points) < 3:
        return False
    evals = np.linalg.eigvalsh(np.cov((points - points.mean(axis=0)).T, bias=True))
    extent = np.sqrt(12.0 * max(evals[1], 0.0))        # a uniform strip's width from its spread
    return bool(extent >= c.flat_min_extent_m and np.sqrt(max(evals[0], 0.0)) < c.flat_max_rms_m)


def _merge_rod_pieces(pts: np.ndarray, pieces: list[np.ndarray], fruit_id: list[int],
                      c: ColourSegmenterConfig) -> list[int]:
    """Fruit instances that are pieces of one elongated fruit cut by an occluding leaf (a cucumber seen
    in two or three parts) become one: both thin (horizontal half-width within the elongated radius
    range), on one vertical axis (horizontal centres within ``rod_merge_xy_m``), less than
    ``rod_merge_gap_m`` apart in height, together elongated (height ≥ ``elongated_min_aspect`` × width)
    and one of them elongated itself (``rod_piece_min_aspect``): two round fruit hanging one above the other
    are not pieces of a rod, even when small enough to pass the width test (tomatoes)."""
    ids = np.asarray(fruit_id, np.int64)
    if len(ids) < 2:
        return fruit_id
    n = int(ids.max()) + 1
    # Each instance's points, its pieces in order, one after the other (``start`` (n + 1,) bounds them).
    order = np.argsort(ids, kind="stable")
    members = np.concatenate([pieces[k] for k in order]).astype(np.int64)
    start = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(ids, weights=[len(p) for p in pieces], minlength=n).astype(np.int64), out=start[1:])
    same = _rod_pairs(np.ascontiguousarray(pts, np.float64), members, start, float(c.elongated_radius_range_m[1]),
                      float(c.rod_merge_xy_m), float(c.rod_merge_gap_m), float(c.elongated_min_aspect),
                      float(c.rod_piece_min_aspect), ROD_HALF_WIDTH_QUANTILE)
    if not same.any():
        return fruit_id
    _, group = connected_components(csr_matrix(same), directed=False)
    merged = group[ids]
    return _dense_ids(merged)


#: ``_merge_rod_pieces``: an instance's horizontal half-width is this quantile of its points' distances from
#: its axis (ASSUMPTION, as it was: the outer 10 % are edge and stray points).
ROD_HALF_WIDTH_QUANTILE = 0.9


@numba.njit(cache=True)
def _rod_pairs(pts, members, start, max_half, max_xy, max_gap, min_aspect, min_piece_aspect, half_quantile):
    """(n, n) bool: the instances (points ``members[start[f]:start[f + 1]]``) that are pieces of one rod, as
    ``_merge_rod_pieces`` says; numpy's mean, percentile and norm replaced by plain sums (the same values
    to the last bits or so)."""
    n = start.shape[0] - 1
    xy = np.full((n, 2), np.nan)
    half = np.full(n, np.nan)
    aspect = np.full(n, np.nan)
    z = np.full((n, 2), np.nan)
    for f in range(n):
        idx = members[start[f]:start[f + 1]]
        m = idx.shape[0]
        if m == 0:
            continue
        sx, sy = 0.0, 0.0
        lo, hi = np.inf, -np.inf
        for i in idx:
            sx += pts[i, 0]
            sy += pts[i, 1]
            lo, hi = min(lo, pts[i, 2]), max(hi, pts[i, 2])
        xy[f, 0], xy[f, 1] = sx / m, sy / m
        z[f, 0], z[f, 1] = lo, hi
        dist = np.empty(m)
        for k in range(m):
            dist[k] = np.sqrt((pts[idx[k], 0] - xy[f, 0]) ** 2 + (pts[idx[k], 1] - xy[f, 1]) ** 2)
        half[f] = _quantile(dist, half_quantile)
        aspect[f] = (z[f, 1] - z[f, 0]) / (2.0 * max(half[f], 1e-9))     # the piece's own height / width
    same = np.zeros((n, n), np.bool_)
    for a in range(n):
        for b in range(a + 1, n):
            if not (half[a] <= max_half and half[b] <= max_half):
                continue
            if np.sqrt((xy[a, 0] - xy[b, 0]) ** 2 + (xy[a, 1] - xy[b, 1]) ** 2) > max_xy:
                continue
            gap = max(z[a, 0], z[b, 0]) - min(z[a, 1], z[b, 1])
            height = max(z[a, 1], z[b, 1]) - min(z[a, 0], z[b, 0])
            if gap <= max_gap and height >= min_aspect * 2.0 * max(half[a], half[b]) \
                    and max(aspect[a], aspect[b]) >= min_piece_aspect:
                same[a, b] = same[b, a] = True
    return same


def _elongation(points: np.ndarray) -> float:
    """Ratio of the largest to the second principal spread of a point set (1 for a disc, large for a rod)."""
    if len(points) < 3:
        return 1.0
    sv = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return float(sv[0] / max(sv[1], 1e-12))
