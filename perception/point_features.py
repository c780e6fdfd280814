"""Per-point features for the learned segmenter: colour that survives the light, and local shape.

Colour: each channel over the cloud's median of that channel. A per-frame exposure gain and a
per-channel white balance multiply every pixel alike, so the ratio to the frame's own median cancels
both (the grey-world idea, Buchsbaum 1980, with the median instead of the mean to resist highlights);
what remains is the surface's colour relative to the scene's. Hue (as a unit vector), saturation and
brightness are kept as well: a highlight is bright and unsaturated whatever the frame. The same again
for the mean colour of the point's voxel at two scales: averaged over tens of points, the sensor's
noise (σ up to 12 grey levels on a surface that may be 20 levels bright at low exposure) is gone.

Shape: each voxel's covariance at the two scales gives the eigenvalue features of Weinmann et al.
(2015, "Semantic point cloud interpretation based on optimal neighborhoods"): linearity, planarity
and scattering, plus the verticality of the main axis and of the normal. At the fine scale
(``fine_cell_m``) a stem or a wire is a line, a blade a plane; at the coarse one (``coarse_cell_m``,
about a fruit's radius) a fruit is a ball, a cucumber a thick vertical rod, a leaf a sheet: this is
what separates green fruit from leaves when colour cannot. Binning is one hashed pass per scale (no
sort, no neighbour search) and the sums per voxel one compiled pass (numba): a cucumber frame's 65k near
points cost about 6 ms, a third of it LAPACK's 3×3 eigen solver; the rows of any subset of the points are
then assembled on demand (issue 14: the learned segmenter scores only some of them).

Image: the same colour columns pooled over the point's neighbourhood in its image, and the texture there
(``image_features``), which stereo's depth errors do not mix as they mix the voxels.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np

from harvest.perception.clustering import packed_voxel_keys, voxel_index
from harvest.perception.image_features import image_column_names, image_tables

#: Column names of ``point_features``' output, in order (the model file records them and is refused
#: when they differ). Colour columns: each channel over the frame's median of that channel, hue (unit
#: vector), saturation and value; the same of the mean colour of the point's fine and coarse voxel (the
#: mean of 20–200 points: sensor noise averaged out, which matters at low exposure); then the image columns
#: of ``image_features.image_column_names``.
COLOUR_FEATURES = ("r", "g", "b", "hue_cos", "hue_sin", "sat", "val")
SHAPE_FEATURES = ("linearity", "planarity", "scattering", "axis_vertical", "normal_vertical", "normal_view",
                  "log_count")


def feature_names(config: "PointFeatureConfig") -> tuple[str, ...]:
    names = ["stereo"] + list(COLOUR_FEATURES)
    for scale in ("fine", "coarse"):
        names += [f"{scale}_{n}" for n in COLOUR_FEATURES]
        names += [f"{scale}_{n}" for n in SHAPE_FEATURES]
    names += image_column_names(config.image_windows_cells, config.image_cell_px, COLOUR_FEATURES)
    return tuple(names)


@dataclass(frozen=True, slots=True)
class PointFeatureConfig:
    """Voxel scales of the shape features (m) and the image windows of ``image_features``. ASSUMPTION,
    chosen for the crops here: the fine cell spans a stem's width (12 mm), the coarse one a pepper's radius
    (35–50 mm); at the camera's 0.6–1.05 m and 460 px focal length the 9-px image window spans 1.2–2 cm
    (the fine voxel) and the 33-px one 4–7.5 cm (a fruit)."""

    fine_cell_m: float = 0.015
    coarse_cell_m: float = 0.04
    min_voxel_points: int = 3       # fewer points give no covariance: shape features 0
    image_cell_px: int = 3          # image neighbourhoods are pooled over square cells this many pixels wide
    image_windows_cells: tuple[int, ...] = (3, 11)   # odd window sides in cells; () = no image columns (a
    #                                                  model trained on them needs each point's pixel)

    def __post_init__(self):
        for name in ("fine_cell_m", "coarse_cell_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PointFeatureConfig.{name}: must be > 0 m, got {getattr(self, name)}")
        cell = self.image_cell_px
        if isinstance(cell, bool) or not isinstance(cell, (int, np.integer)) or cell < 1:
            raise ValueError(f"PointFeatureConfig.image_cell_px: must be an integer >= 1, got {cell!r}")
        windows = self.image_windows_cells
        if isinstance(windows, (str, bytes)) or not all(
                isinstance(k, (int, np.integer)) and not isinstance(k, bool) and k >= 1 and k % 2 == 1
                for k in windows):
            raise ValueError(f"PointFeatureConfig.image_windows_cells: must be odd integers >= 1, got {windows!r}")
        object.__setattr__(self, "image_windows_cells", tuple(int(k) for k in windows))   # a card's JSON list


def point_features(points: np.ndarray, colours: np.ndarray, origin: np.ndarray,
                   config: PointFeatureConfig = PointFeatureConfig(), stereo: bool = False,
                   pixels: np.ndarray | None = None) -> np.ndarray:
    """(N, F) float32 features of ``feature_names(config)`` for points (N, 3) with colours (N, 3) uint8 RGB
    seen from ``origin`` (3,) at ``pixels`` (N, 2) (u, v), which the image columns need; ``stereo`` says
    which sensor made them (stereo depth is noisier and has halos at depth edges, so the shape columns mean
    less: the network learns how much less)."""
    return feature_tables(points, colours, origin, config, stereo, pixels).rows()


class FeatureTables:
    """What the features of a cloud's points are made of: per voxel of each scale its colour and shape
    columns, per image cell its image columns, per point its voxels and its cell; ``rows`` assembles the
    features of any subset of the points, each row the same numbers as in the whole cloud's (a classifier
    need not pay per point for points it skips).

    Per-point colour columns by lookup tables over the 256 values of each channel (the same float32
    operations as on each point, done once per value); voxels by one pass with a hash table of their keys
    (``clustering.voxel_index``). Bit for bit the features of the plain numpy definition (the tests compare).
    """

    def __init__(self, points: np.ndarray, colours: np.ndarray, origin: np.ndarray, config: PointFeatureConfig,
                 stereo: bool, pixels: np.ndarray | None = None):
        self.n_columns = len(feature_names(config))
        self.points = np.ascontiguousarray(points, np.float64)
        self.colours = np.ascontiguousarray(colours, np.uint8)
        self.origin = np.ascontiguousarray(origin, np.float64)
        self.stereo = stereo
        #: per scale: (voxel per point (N,), voxel table (M, 14) float32, voxel normal (M, 3), shape valid (M,))
        self.scales = []
        self.fine, self.fine_counts = np.zeros(0, np.int64), np.zeros(0, np.float64)
        #: each point's image cell (N,) and each cell's image columns (M, C) float32 (C = 0: none)
        self.image_cell, self.image_table = np.zeros(0, np.int64), np.zeros((0, 0), np.float32)
        if config.image_windows_cells and (pixels is None or len(pixels) != len(self.points)):
            raise ValueError(f"the image feature columns need each point's pixel: got "
                             f"{'none' if pixels is None else len(pixels)} for {len(self.points)} points")
        if not len(self.points):
            return
        self.median = _channel_medians(self.colours)
        if config.image_windows_cells:
            self.image_cell, self.image_table = image_tables(
                np.asarray(pixels), self.colours, self.median, config.image_cell_px, config.image_windows_cells,
                _colour_features)
        for cell in (config.fine_cell_m, config.coarse_cell_m):
            inverse, counts = _voxels(self.points, cell)
            sums, products, colour_sums = _voxel_moments(self.points, cell, inverse, len(counts), self.colours)
            shape, normal, ok = _shape_features(sums, products, counts, config.min_voxel_points)
            mean_rgb = colour_sums / counts[:, None]
            table = np.concatenate([_colour_features(mean_rgb.astype(np.float32), self.median), shape], axis=1)
            self.scales.append((inverse, table, normal, ok))
            if len(self.scales) == 1:
                self.fine, self.fine_counts = inverse, counts

    def rows(self, index: np.ndarray | None = None) -> np.ndarray:
        """(K, F) float32 features of the points ``index`` (K,) (all points when None), assembled in one pass
        (``_assemble_rows``)."""
        index = np.arange(len(self.points)) if index is None else np.asarray(index, np.int64)
        out = np.empty((len(index), self.n_columns), np.float32)
        if not len(index) or not self.scales:
            return out
        image = self.image_table.shape[1]
        assert 1 + len(COLOUR_FEATURES) + sum(t.shape[1] for _, t, _, _ in self.scales) + image == self.n_columns
        hsv = cv2.cvtColor(self.colours[index].reshape(-1, 1, 3), cv2.COLOR_RGB2HSV).reshape(-1, 3)
        (inv1, table1, normal1, ok1), (inv2, table2, normal2, ok2) = self.scales
        _assemble_rows(out, index, self.points, self.origin, np.float32(1.0 if self.stereo else 0.0), self.colours,
                       hsv, _colour_lut(self.median), inv1, table1, normal1, ok1, inv2, table2, normal2, ok2,
                       1 + len(COLOUR_FEATURES), len(COLOUR_FEATURES) + SHAPE_FEATURES.index("normal_view"),
                       MIN_VIEW_NORM_M)
        if image:
            out[:, self.n_columns - image:] = self.image_table[self.image_cell[index]]
        return out


def _colour_lut(median: np.ndarray) -> np.ndarray:
    """(256, 7) float32: for each 0..255 value, the point colour columns it gives (RGB over the medians for
    each channel's value, hue cosine and sine for a hue, saturation and value over 255): the float32
    operations ``_colour_features`` does on each point, done once per value."""
    levels = np.arange(256, dtype=np.float32)
    angle = levels * (np.pi / 90.0)           # OpenCV hue is 0..180
    lut = np.empty((256, 7), np.float32)
    lut[:, :3] = levels[:, None] / median
    lut[:, 3] = np.cos(angle)
    lut[:, 4] = np.sin(angle)
    lut[:, 5] = lut[:, 6] = levels / 255.0
    return lut


#: A point this close to the sensor has no view direction (its normal_view column is then 0·normal).
MIN_VIEW_NORM_M = 1e-9


@numba.njit(cache=True)
def _assemble_rows(out, index, points, origin, stereo, colours, hsv, lut, inv1, table1, normal1, ok1, inv2, table2,
                   normal2, ok2, first_scale_at, normal_view_at, min_norm):
    """Fill ``out`` (K, F): the stereo flag (column 0), the point's colour columns from ``lut`` (1–7, in
    ``COLOUR_FEATURES`` order), then from ``first_scale_at`` per scale its voxel's table row, with the
    normal against the point's unit view ray at ``normal_view_at`` within it (0 where the voxel has no
    covariance). The float64 operations and their order are numpy's on whole columns (a row's three-term
    sums left to right, as ``np.add.reduce`` takes them), so the numbers are too."""
    width = table1.shape[1]
    view = np.empty(3)
    for r in range(index.shape[0]):
        i = index[r]
        for j in range(3):
            view[j] = points[i, j] - origin[j]
        norm = np.sqrt(view[0] * view[0] + view[1] * view[1] + view[2] * view[2])
        norm = max(norm, min_norm)
        for j in range(3):
            view[j] = view[j] / norm
        out[r, 0] = stereo
        for j in range(3):                           # r, g, b over the medians; hue cos, sin; sat; val
            out[r, 1 + j] = lut[colours[i, j], j]
        out[r, 4] = lut[hsv[r, 0], 3]
        out[r, 5] = lut[hsv[r, 0], 4]
        out[r, 6] = lut[hsv[r, 1], 5]
        out[r, 7] = lut[hsv[r, 2], 6]
        for scale in range(2):
            col = first_scale_at + scale * width
            inverse, table, normal, ok = (inv1, table1, normal1, ok1) if scale == 0 else (inv2, table2, normal2, ok2)
            v = inverse[i]
            for j in range(width):
                out[r, col + j] = table[v, j]
            if ok[v]:
                dot = normal[v, 0] * view[0] + normal[v, 1] * view[1] + normal[v, 2] * view[2]
                out[r, col + normal_view_at] = np.float32(abs(dot))
            else:
                out[r, col + normal_view_at] = np.float32(0.0)


def feature_tables(points: np.ndarray, colours: np.ndarray, origin: np.ndarray,
                   config: PointFeatureConfig = PointFeatureConfig(), stereo: bool = False,
                   pixels: np.ndarray | None = None) -> FeatureTables:
    """The ``FeatureTables`` of points (N, 3) with colours (N, 3) uint8 seen from ``origin`` at ``pixels``."""
    return FeatureTables(points, colours, origin, config, stereo, pixels)


def _channel_medians(colours: np.ndarray) -> np.ndarray:
    """Each channel's median (3,) float32, at least 1: ``np.median`` of the uint8 values, from their
    histogram (the mean of the two middle values for an even count, as ``np.median`` takes it)."""
    n = len(colours)
    out = np.empty(3, np.float32)
    for j in range(3):
        cum = np.cumsum(np.bincount(colours[:, j], minlength=256))
        lo = int(np.searchsorted(cum, (n - 1) // 2, side="right"))   # value of the sorted element (n-1)//2
        hi = int(np.searchsorted(cum, n // 2, side="right"))         # ... and of element n//2
        out[j] = np.float32(lo) if lo == hi else np.mean(np.array([lo, hi], np.float32))
    return np.maximum(out, np.float32(1.0))


def _colour_features(rgb: np.ndarray, median: np.ndarray) -> np.ndarray:
    """(N, 7): RGB over the frame's channel medians, hue as a unit vector, saturation and value in [0, 1]."""
    hsv = cv2.cvtColor(np.clip(rgb, 0, 255).astype(np.uint8).reshape(-1, 1, 3), cv2.COLOR_RGB2HSV)
    hsv = hsv.reshape(-1, 3).astype(np.float32)
    angle = hsv[:, 0] * (np.pi / 90.0)        # OpenCV hue is 0..180
    return np.column_stack([rgb / median, np.cos(angle), np.sin(angle), hsv[:, 1] / 255.0, hsv[:, 2] / 255.0])


def _voxels(pts: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Each point's voxel index (N,) int64 (voxels in the order of their first point: the features do not
    depend on how voxels are numbered) and the points per voxel (float64)."""
    inverse, _, counts = voxel_index(packed_voxel_keys(pts, cell))
    return inverse, counts.astype(np.float64)


@numba.njit(cache=True)
def _voxel_moments(pts, cell, inverse, m, colours):
    """Per voxel the sums (M, 3) of its points' within-voxel coordinates ``p − floor(p / cell)·cell`` (small
    numbers, no cancellation), of their products (M, 6: xx, xy, xz, yy, yz, zz) and of their colours
    (M, 3), in one pass.

    The very sums of ``np.bincount(inverse, weights=...)`` per column: each voxel's terms added one by one
    in point order, each term computed with the same float64 operations (numba contracts no multiply-add
    without fastmath), so the features are bit for bit those of the bincounts this replaces.
    """
    sums = np.zeros((m, 3))
    products = np.zeros((m, 6))
    colour_sums = np.zeros((m, 3))
    local = np.empty(3)
    for i in range(pts.shape[0]):
        v = inverse[i]
        for j in range(3):
            local[j] = pts[i, j] - np.floor(pts[i, j] / cell) * cell
            sums[v, j] += local[j]
            colour_sums[v, j] += np.float64(colours[i, j])
        k = 0
        for a in range(3):
            for b in range(a, 3):
                products[v, k] += local[a] * local[b]
                k += 1
    return sums, products, colour_sums


def _shape_features(sums: np.ndarray, products: np.ndarray, counts: np.ndarray,
                    min_points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eigenvalue features of each voxel (M, 7) float32 (``normal_view`` 0 there: it is per point), each
    voxel's normal (smallest eigenvector, (M, 3)) and whether it has enough points for a covariance (M,),
    from ``_voxel_moments``' sums and the points per voxel."""
    m = len(counts)
    mean = sums / counts[:, None]
    cov = np.empty((m, 3, 3))
    k = 0
    for a in range(3):
        for b in range(a, 3):
            s = products[:, k] / counts
            cov[:, a, b] = cov[:, b, a] = s - mean[:, a] * mean[:, b]
            k += 1
    ok = counts >= min_points
    # Only the voxels with a covariance: the others' eigen features are 0 and their normal unused (each
    # matrix is its own LAPACK call, so the rest come out the same). LAPACK's dsyevd is ~2 µs a 3×3 matrix,
    # a third of the feature time; a Jacobi solver would take a tenth of it, but differs in the last bits.
    evals, evecs = np.linalg.eigh(cov[ok])        # ascending
    evals = np.maximum(evals, 0.0)
    l3, l2, l1 = evals[:, 0], evals[:, 1], evals[:, 2]
    denom = np.maximum(l1, 1e-12)
    feats = np.zeros((m, len(SHAPE_FEATURES)))
    feats[ok, 0] = (l1 - l2) / denom
    feats[ok, 1] = (l2 - l3) / denom
    feats[ok, 2] = l3 / denom
    feats[ok, 3] = np.abs(evecs[:, 2, 2])         # main axis · z
    feats[ok, 4] = np.abs(evecs[:, 2, 0])         # normal · z
    feats[:, 6] = np.log(counts)
    normal = np.zeros((m, 3))
    normal[ok] = evecs[:, :, 0]
    return feats.astype(np.float32), normal, ok
