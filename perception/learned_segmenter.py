"""Learned segmenter: a small neural network labels each point from its colour, its local shape and its
neighbourhood in the image, then the colour segmenter's geometric steps give stems, wires and fruit their
instances.

The network (``point_features`` in, one of FRUIT/STEM/WIRE/LEAF/OTHER out) is trained by `harvest
train segmenter` on randomised renders with their truth labels (``harvest.experiments.train_segmenter``)
and shipped as ONNX beside a JSON card naming its format version, its feature columns and its classes;
it runs through onnxruntime on one thread. Bac 2015 used a trained pixel classifier and Chen 2023
Mask R-CNN; this is the per-point analogue, small enough for a CPU.

After the network: scores are averaged with their fine voxel's mean (speckle), FRUIT specks smaller than
``min_fruit_points`` take their next-best class, points beyond the workspace gate are OTHER. Then the
geometric steps (``ColourSegmenter.group``): stem axes, wires on them, fruit balls; LEAF clusters the
network thinks could hold fruit are still searched for a ball or a vertical rod (a green fruit wholly
taken for a leaf), a FRUIT cluster shaped as a vertical rod is one cucumber, rod pieces cut apart by
a leaf are joined, and on RGB-D a small fruit instance not curved as a fruit is a leaf's edge.
Leaf points are not absorbed into fruit balls (the network has told them apart).

On stereo the image network (``perception.image_network``) joins in: its class scores over the left image,
per 4 px cell, are averaged with the point network's before the smoothing (``image_weight`` for FRUIT, LEAF
and OTHER, ``image_weight_thin`` for STEM and WIRE). Block matching's depth noise hides a fruit's ball from
the point features; the picture still shows a shaded disc. ``segment(cloud, image)`` then needs the image the
cloud's pixels index (``SensorCloud.image``; ``segmentation.segment_sensor_cloud`` passes it).

Issue 14's 50 ms RGB-D frame on one core. Every step but one gives the same numbers as before, faster
(features, scores, smoothing and clusters bit for bit; see the functions). The one DEPARTURE, a
principled approximation: the network scores every ``network_stride``-th point of each fine voxel (15 mm,
in pixel order) and the points between take the score of the scored point before them in their voxel;
a voxel whose scored points disagree on the class, or where one is a stem or a wire (thin classes a
voxel's few scored points may miss), is scored in full, so class boundaries keep their resolution. About
half the points are scored. Measured on 36 frames of the tuning seeds: 99.98–99.995 % of the labels are
those of scoring every point (0.003–0.02 % of the points change to or from a hard class); on the bench's
report seeds the RGB-D IoUs move by −0.001..+0.021 and fruit precision by one false positive either way
(the green-fruit search's RANSAC is sensitive to a few changed points). With the model retrained on the
image columns, on 24 frames of seeds 5555 and 7070: 99.94–100 % (0–0.05 % to or from a hard class). ``network_stride=1`` scores every
point and reproduces the former labels bit for bit; stereo keeps it (no frame-time target there).

Deterministic: onnxruntime's CPU kernels on one thread, then the colour segmenter's seeded RANSAC.
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numba
import numpy as np

from harvest.perception.clustering import voxel_dbscan
from harvest.perception.colour_segmenter import ColourSegmenter, ColourSegmenterConfig, within_range
from harvest.perception.point_features import PointFeatureConfig, feature_names, feature_tables
from harvest.perception.types import InvalidMessage, Label, LabelledCloud

log = logging.getLogger(__name__)

#: The shipped model, beside this module.
MODEL_DIR = Path(__file__).resolve().parent / "models"
DEFAULT_MODEL = MODEL_DIR / "segmenter.onnx"
#: Major version of the model card this code reads; a card of another major version is refused.
MODEL_FORMAT_MAJOR = 1


#: The colour segmenter's geometric steps as the learned one uses them: the network has already told leaves
#: from fruit, so leaf points inside a fruit's ball stay leaves; its FRUIT clusters get the shape checks.
LEARNED_GROUPING_CHANGES = {"absorb_leaf_in_fruit": False, "fruit_shape_checks": True, "fruit_ball_check": True,
                            "fragment_curvature_check": True}
LEARNED_GROUPING = ColourSegmenterConfig(**LEARNED_GROUPING_CHANGES)


#: The image network's weights on stereo. ASSUMED, chosen on tomato seeds 1212, 7373 and 6464 (6 randomised
#: frames each; weights 0.3–0.8 for FRUIT, LEAF and OTHER, 0.1–0.3 for STEM and WIRE): stereo fruit IoU
#: 0.644 → 0.84, 0.769 → 0.95 and 0.756 → 0.73; stem and wire IoU kept (at 0.7 for the thin classes too, wire
#: IoU fell 0.77 → 0.48). On seeds never used before see the README (Perception in a greenhouse).
STEREO_IMAGE_WEIGHTS = {"image_weight": 0.7, "image_weight_thin": 0.1}


class ModelError(ValueError):
    """A segmenter model that cannot be used: missing, unreadable, or made for other features."""


def card_path(model_path: Path) -> Path:
    return Path(model_path).with_suffix(".json")


@dataclass(frozen=True, slots=True)
class LearnedSegmenterConfig:
    """Where the model is and the geometric steps after it (the colour segmenter's, leaf absorption off)."""

    model_path: str = ""                 # "" = the shipped model
    stereo: bool = False                 # the clouds come from the stereo path (a feature column says so)
    grouping: ColourSegmenterConfig = field(default_factory=lambda: LEARNED_GROUPING)
    threads: int = 1                     # onnxruntime intra-op threads: one core, as the frame targets say
    smoothing: float = 0.5               # weight of the fine voxel's mean score against the point's own
    fruit_hint_score: float = 0.1        # a leaf point this likely fruit hints a green fruit worth a shape search
    min_fruit_points: int = 150          # a FRUIT cluster smaller than this is a speck. ASSUMPTION: the smallest
    #                                      fruit (a 5 cm tomato) half visible at 1.05 m (a back fruit) covers
    #                                      π·2.5²/2 cm² over (1.05 m / 460 px)² ≈ 190 px, one point each
    network_stride: int = 4              # the network scores every this-many-th point of each fine voxel (in
    #                                      pixel order), the others take the score of the scored one before them
    #                                      in their voxel (issue 14's 50 ms frame: the network and the per-point
    #                                      features were half of it); 1 = every point, the exact labels
    refine_mixed_voxels: bool = True     # a fine voxel whose scored points disagree on the best class is scored
    #                                      in full: class boundaries keep the full resolution
    thin_classes: tuple[int, ...] = (int(Label.STEM), int(Label.WIRE))   # ... and one where a scored point is
    #                                      of these: a stem is about one fine voxel wide, a wire a few mm, so a
    #                                      voxel's other points may be of another class its few scored ones missed
    image_weight: float = 0.0            # weight of the image network's scores against the point network's
    #                                      (``perception.image_network``), for FRUIT, LEAF and OTHER; 0 = off
    image_weight_thin: float = 0.0       # ... for the ``thin_classes``: the image network scores 4 px cells,
    #                                      coarse for a wire a few pixels wide
    image_model_path: str = ""           # "" = the one trained beside the point model (``image_model_path``)

    def __post_init__(self):
        stride = self.network_stride
        if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
            raise ValueError(f"LearnedSegmenterConfig.network_stride: must be an integer >= 1, got "
                             f"{self.network_stride!r}")
        for name in ("image_weight", "image_weight_thin"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ValueError(f"LearnedSegmenterConfig.{name}: a weight from 0 to 1, got {value!r}")

    @classmethod
    def for_stereo(cls, **overrides) -> "LearnedSegmenterConfig":
        # No green-fruit search on stereo: its noisy leaves pass for balls more often than not; nor the ball
        # check or the fragment curvature check, whose millimetre residuals and curvatures stereo's depth noise
        # swamps. Nor the flat-blade test: block matching smooths a 3–4 cm fruit's disparity over its window,
        # so whole fruit came out flatter (1.5–2.0 mm RMS) than its 2.5 mm, while the false fruit on leaves lay
        # 2.3–8.2 mm off their plane (24 frames of tomato 1212, 7373 and 6464 and cucumber 5656: it fired on 3
        # true fruit of 328–2293 points and 1 false cluster). Every point scored (network_stride 1):
        # stereo has no frame-time target, so its labels stay exactly as they were.
        # The image network joins in at STEREO_IMAGE_WEIGHTS: stereo's depth noise hides a fruit's shape from
        # the point features, the left image does not.
        return cls(grouping=replace(ColourSegmenterConfig.for_stereo(),
                                    **{**LEARNED_GROUPING_CHANGES, "fruit_ball_check": False,
                                       "fragment_curvature_check": False, "flat_blade_check": False},
                                    green_fruit_search=False), stereo=True,
                   **{"network_stride": 1, **STEREO_IMAGE_WEIGHTS, **overrides})


class LearnedSegmenter:
    """Per-point network labels, then stem axes, wires and fruit instances (see the module docstring)."""

    def __init__(self, config: LearnedSegmenterConfig = LearnedSegmenterConfig()):
        self.config = config
        path = Path(config.model_path) if config.model_path else DEFAULT_MODEL
        self.card = load_card(path)
        self.features = PointFeatureConfig(**self.card["features"]["config"])
        self.classes = np.asarray(self.card["classes"], np.uint8)
        self._session = _session(path, config.threads)
        self._input = self._session.get_inputs()[0].name
        self._scores = [self._session.get_outputs()[-1].name]    # the class scores only: the label is argmax
        # The graph's input scaler in numpy, the rest in onnxruntime (same float32 results, a third of the time).
        self._scaler = _split_input_scaler(path.read_bytes(), self._input, self._scores[0])
        if self._scaler is not None:
            self._session = _session(self._scaler[0], config.threads, path)
        self._grouping = ColourSegmenter(config.grouping)
        self._image = None
        if config.image_weight > 0 or config.image_weight_thin > 0:
            from harvest.perception.image_network import ImageNetwork, image_model_path

            image_path = Path(config.image_model_path) if config.image_model_path else image_model_path(path)
            self._image = ImageNetwork(image_path, config.threads)      # ImageModelError is a ModelError
            missing = sorted(set(self.classes.tolist()) - set(self._image.classes.tolist()))
            if missing:
                raise ModelError(f"image network {image_path}: scores classes {self._image.classes.tolist()}, not "
                                 f"the point network's {missing}; train them together")
            # The image network's score columns in the point network's class order.
            self._image_columns = np.array([int(np.flatnonzero(self._image.classes == k)[0]) for k in self.classes])
            thin = np.isin(self.classes, np.asarray(config.thin_classes, np.uint8))
            self._image_weights = np.where(thin, config.image_weight_thin, config.image_weight)

    @property
    def needs_image(self) -> bool:
        """Whether ``segment`` needs the colour image the cloud's pixels index (the image network is on)."""
        return self._image is not None

    def classify(self, cloud: LabelledCloud, image: np.ndarray | None = None) -> np.ndarray:
        """Per-point Label (N uint8): the network's scores (joined by the image network's on ``image``, when
        on), smoothed over each fine voxel, their best class; FRUIT specks too small to be a fruit take their
        next-best class; points beyond the workspace gate OTHER."""
        return self._classify(cloud, image)[0]

    def _classify(self, cloud: LabelledCloud, image: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """``classify``, the points whose fruit score is at least ``fruit_hint_score`` (N bool), and the
        cluster id of each FRUIT point in index order (what the grouping's FRUIT clustering would find
        again: the specks are gone, whole clusters of the same DBSCAN), or None if that does not hold."""
        c = self.config
        if self._image is not None:
            image = self._check_image(cloud, image)
        labels = np.full(len(cloud), int(Label.OTHER), np.uint8)
        hint = np.zeros(len(cloud), bool)
        near, pts, colours = within_range(cloud, c.grouping.max_range_m)     # pts float64
        if not len(near):
            return labels, hint, np.zeros(0, np.int32)
        pixels = None
        if self.features.image_windows_cells or self._image is not None:
            if not cloud.has_pixels:
                raise InvalidMessage("LabelledCloud", "pixels", f"{len(cloud.pixels)} rows for {len(cloud)} points: "
                                     f"the learned segmenter's model pools colour over each point's image "
                                     f"neighbourhood, so the cloud must come from an image (rgbd_to_cloud, "
                                     f"stereo_to_cloud); the colour segmenter needs no pixels")
            pixels = cloud.pixels[near]
        tables = feature_tables(pts, colours, cloud.sensor_origin, self.features, c.stereo, pixels)
        voxel, counts = tables.fine, tables.fine_counts
        scores = self._strided_scores(tables) if c.network_stride > 1 else self._scores_of(tables.rows())
        if self._image is not None:
            # Before the smoothing, so that the voxel means average the joined scores.
            w = self._image_weights
            image_scores = self._image.at_pixels(self._image.scores(image), pixels)[:, self._image_columns]
            scores = (1.0 - w) * scores + w * image_scores
        if c.smoothing > 0:
            scores = _smooth_scores(scores, voxel, counts, float(c.smoothing))
        best = self.classes[_argmax_rows(scores)]
        fruit = np.flatnonzero(best == Label.FRUIT)
        clusters = np.zeros(0, np.int32)
        if len(fruit):
            ids = voxel_dbscan(pts[fruit], c.grouping.fruit_cluster_eps_m, c.min_fruit_points)
            clusters = ids[ids >= 0]
            speck = fruit[ids < 0]
            if len(speck):
                other = scores[speck].copy()
                other[:, self.classes == Label.FRUIT] = -np.inf
                best[speck] = self.classes[np.argmax(other, axis=1)]
        labels[near] = best
        hint[near] = scores[:, int(np.flatnonzero(self.classes == Label.FRUIT)[0])] >= c.fruit_hint_score
        # The grouping's own clustering (min fruit_min_points) would split off nothing more only when
        # its minimum is no larger than the speck size here.
        return labels, hint, (clusters if c.grouping.fruit_min_points <= c.min_fruit_points else None)

    def _strided_scores(self, tables) -> np.ndarray:
        """Class scores (N, classes) of every point from the network run on every ``network_stride``-th point
        of each fine voxel, and on every point of a voxel whose scored points disagree (with
        ``refine_mixed_voxels``); an unscored point takes its voxel's scored point before it."""
        c = self.config
        voxel, counts = tables.fine, tables.fine_counts
        n, m = len(voxel), len(counts)
        scored, source = stride_sample(voxel, counts, c.network_stride)
        scores = np.empty((n, len(self.classes)), np.float64)
        first = np.flatnonzero(scored)
        part = self._scores_of(tables.rows(first))
        _put_rows(scores, first, part)
        if c.refine_mixed_voxels:
            best = _argmax_rows(part)
            votes = np.bincount(voxel[first] * len(self.classes) + best,
                                minlength=m * len(self.classes)).reshape(m, len(self.classes))
            mixed = np.count_nonzero(votes, axis=1) > 1
            thin = np.isin(self.classes, np.asarray(c.thin_classes, np.uint8))
            if thin.any():
                mixed |= votes[:, thin].any(axis=1)
            more = np.flatnonzero(mixed[voxel] & ~scored)
            if len(more):
                _put_rows(scores, more, self._scores_of(tables.rows(more)))
                scored[more] = True
        _copy_unscored(scores, scored, source)
        return scores

    def _scores_of(self, x: np.ndarray) -> np.ndarray:
        """Class scores (N, classes) float64 of features ``x`` (N, F) float32 (scaled in place when the
        scaler runs here)."""
        if self._scaler is not None:
            _, offset, scale = self._scaler
            np.subtract(x, offset, out=x)
            np.multiply(x, scale, out=x)
        return np.asarray(self._session.run(self._scores, {self._input: x})[0], np.float64)

    def _check_image(self, cloud: LabelledCloud, image) -> np.ndarray:
        if image is None:
            raise InvalidMessage("LearnedSegmenter", "image", "this segmenter's image network needs the colour "
                                 "image the cloud's pixels index (SensorCloud.image; the rectified left image "
                                 "for stereo); image_weight 0 runs without it")
        if not (isinstance(image, np.ndarray) and image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3):
            raise InvalidMessage("LearnedSegmenter", "image", f"must be an (H, W, 3) uint8 RGB image, got "
                                 f"{getattr(image, 'shape', None)} {getattr(image, 'dtype', type(image).__name__)}")
        if len(cloud) and cloud.has_pixels:
            top = cloud.pixels.max(axis=0)
            if top[0] >= image.shape[1] or top[1] >= image.shape[0]:
                raise InvalidMessage("LearnedSegmenter", "image", f"{image.shape[1]}x{image.shape[0]} px, but the "
                                     f"cloud's pixels reach column {int(top[0])}, row {int(top[1])}")
        return image

    def segment(self, cloud: LabelledCloud, image: np.ndarray | None = None) -> LabelledCloud:
        """Labels and instances (the ``Segmenter`` contract); ``image``: the colour image the cloud's pixels
        index, needed when the image network is on (``needs_image``), else unused."""
        labels, hint, clusters = self._classify(cloud, image)
        return self._grouping.group(cloud, labels, fruit_hint=hint, fruit_clusters=clusters)


@numba.njit(cache=True)
def _smooth_scores(scores, voxel, counts, weight):
    """``(1 − weight)·scores + weight·(mean score of the point's fine voxel)`` (N, C): the voxel sums added
    in point order, as ``np.bincount`` adds them, and the same float64 operations, so the same numbers."""
    n, k = scores.shape
    sums = np.zeros((counts.shape[0], k))
    for i in range(n):
        for j in range(k):
            sums[voxel[i], j] += scores[i, j]
    keep = 1.0 - weight
    out = np.empty((n, k))
    for i in range(n):
        v = voxel[i]
        for j in range(k):
            out[i, j] = keep * scores[i, j] + weight * (sums[v, j] / counts[v])
    return out


@numba.njit(cache=True)
def _put_rows(out, index, rows):
    """``out[index] = rows`` in one pass."""
    for r in range(index.shape[0]):
        for j in range(rows.shape[1]):
            out[index[r], j] = rows[r, j]


@numba.njit(cache=True)
def _copy_unscored(scores, scored, source):
    """``scores[i] = scores[source[i]]`` for every unscored point i (its source is a scored point)."""
    for i in range(scores.shape[0]):
        if not scored[i]:
            for j in range(scores.shape[1]):
                scores[i, j] = scores[source[i], j]


@numba.njit(cache=True)
def _argmax_rows(a):
    """``np.argmax(a, axis=1)`` (the first maximum; the first NaN if any) without numpy's per-row overhead
    on a handful of columns."""
    n, k = a.shape
    out = np.zeros(n, np.int64)
    for i in range(n):
        best = a[i, 0]
        if np.isnan(best):
            continue
        for j in range(1, k):
            x = a[i, j]
            if np.isnan(x):
                out[i] = j
                break
            if x > best:
                best = x
                out[i] = j
    return out


def stride_sample(voxel: np.ndarray, counts: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Which points (N bool) are every ``stride``-th of their voxel in index order (the first of each voxel
    always), and for each point the index (N,) of the nearest such point at or before it in its voxel.
    ``voxel`` (N,) holds voxel ids 0..M-1, ``counts`` (M,) the points of each."""
    return _stride_sample(np.asarray(voxel, np.int64), len(counts), int(stride))


@numba.njit(cache=True)
def _stride_sample(voxel, m, stride):
    seen = np.zeros(m, np.int64)          # points of each voxel so far
    last = np.zeros(m, np.int64)          # its latest scored point
    scored = np.zeros(voxel.shape[0], np.bool_)
    source = np.empty(voxel.shape[0], np.int64)
    for i in range(voxel.shape[0]):
        v = voxel[i]
        if seen[v] % stride == 0:
            scored[i] = True
            last[v] = i
        source[i] = last[v]
        seen[v] += 1
    return scored, source


def read_card(model_path: Path, what: str, major: int, error: type[ModelError] = ModelError) -> tuple[dict, Path]:
    """(the JSON card beside ``model_path``, its path), checked to exist, to parse and to be of format ``major``.x;
    ``error`` (a ModelError) names ``what`` the model is otherwise."""
    model_path = Path(model_path)
    if not model_path.is_file():
        raise error(f"{what} {model_path} not found (make one with `harvest train segmenter`)")
    card_file = card_path(model_path)
    try:
        card = json.loads(card_file.read_text())
    except (OSError, ValueError) as exc:
        raise error(f"{what} card {card_file}: cannot read it ({exc})") from None
    version = str(card.get("format_version", "")) if isinstance(card, dict) else ""
    if version.split(".")[0] != str(major):
        raise error(f"{what} card {card_file}: format version {version or 'missing'}, this code reads {major}.x")
    return card, card_file


def load_card(model_path: Path) -> dict:
    """The model's JSON card, checked against this code: format major version and feature columns."""
    card, card_file = read_card(model_path, "segmenter model", MODEL_FORMAT_MAJOR)
    try:
        config = PointFeatureConfig(**card["features"]["config"])
        names = tuple(card["features"]["names"])
        classes = [int(Label(c)) for c in card["classes"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"segmenter model card {card_file}: malformed ({exc})") from None
    if names != feature_names(config):
        raise ModelError(f"segmenter model card {card_file}: trained on features {names}, this code computes "
                         f"{feature_names(config)}; retrain with `harvest train segmenter`")
    card["classes"] = classes
    return card


def _split_input_scaler(model: bytes, graph_input: str, output: str):
    """(model bytes without its input scaler, offset (F,) float32, scale (F,) float32), or None when the graph
    does not start with one.

    skl2onnx puts the standard scaler first as an ``ai.onnx.ml`` Scaler, ``(x - offset) * scale`` in float32
    (onnxruntime's kernel takes a modulo per element: half the network's time), then a Cast to float. The
    same two float32 operations in numpy give the same numbers, so the graph is cut after them, and pruned
    to ``output`` (the label nodes after the scores are not needed). Edited at the protobuf wire level: the
    ``onnx`` package is a training dependency only. Field numbers are onnx.proto's (ModelProto.graph 7;
    GraphProto node 1, input 11, output 12; NodeProto input 1, output 2, op_type 4, attribute 5, domain 7;
    AttributeProto name 1, i 3, floats 7; ValueInfoProto name 1).
    """
    try:
        model_fields = _pb_fields(model)
        graph_at = [k for k, (f, wt, _) in enumerate(model_fields) if f == 7 and wt == 2]
        if len(graph_at) != 1:
            return None
        graph = _pb_fields(model_fields[graph_at[0]][2])
        nodes = [(k, _pb_fields(v)) for k, (f, _, v) in enumerate(graph) if f == 1]
        if not nodes:
            return None

        def strings(fields, number):
            return [v.decode() for f, wt, v in fields if f == number and wt == 2]

        def attributes(fields):
            out = {}
            for f, wt, v in fields:
                if f == 5 and wt == 2:
                    a = _pb_fields(v)
                    out[strings(a, 1)[0]] = a
            return out

        first = nodes[0][1]
        if strings(first, 4) != ["Scaler"] or strings(first, 7) != ["ai.onnx.ml"] or strings(first, 1) != [graph_input]:
            return None
        attrs = attributes(first)
        offset, scale = (_pb_floats(attrs.get(name, [])) for name in ("offset", "scale"))
        alias = set(strings(first, 2))
        drop = {nodes[0][0]}
        for k, fields in nodes[1:]:
            to = [v for f, wt, v in attributes(fields).get("to", []) if f == 3 and wt == 0]
            if strings(fields, 4) == ["Cast"] and to == [1] and set(strings(fields, 1)) <= alias:   # 1 = FLOAT
                alias |= set(strings(fields, 2))
                drop.add(k)
        kept = [(k, fields) for k, fields in nodes if k not in drop]
        needed, keep = {output}, set()
        for k, fields in reversed(kept):           # nodes come in topological order: prune backwards
            if needed & set(strings(fields, 2)):
                keep.add(k)
                needed |= set(strings(fields, 1))
        out_graph = []
        for k, (f, wt, v) in enumerate(graph):
            if f == 1:
                if k not in keep:
                    continue
                fields = [(ff, w, (graph_input.encode() if ff == 1 and w == 2 and vv.decode() in alias else vv))
                          for ff, w, vv in _pb_fields(v)]
                v = _pb_encode(fields)
            elif f == 12 and strings(_pb_fields(v), 1) != [output]:
                continue
            out_graph.append((f, wt, v))
        model_fields[graph_at[0]] = (7, 2, _pb_encode(out_graph))
    except (IndexError, KeyError, UnicodeDecodeError, ValueError):
        return None
    if not len(offset) or len(offset) != len(scale):
        return None
    return _pb_encode(model_fields), np.asarray(offset, np.float32), np.asarray(scale, np.float32)


def _pb_varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7


def _pb_fields(buf: bytes) -> list[tuple[int, int, object]]:
    """A protobuf message as (field number, wire type, int or raw bytes) in order."""
    out, i = [], 0
    while i < len(buf):
        key, i = _pb_varint(buf, i)
        number, wt = key >> 3, key & 7
        if wt == 0:
            value, i = _pb_varint(buf, i)
        elif wt in (1, 5):
            size = 8 if wt == 1 else 4
            value, i = buf[i:i + size], i + size
        elif wt == 2:
            size, i = _pb_varint(buf, i)
            value, i = buf[i:i + size], i + size
        else:
            raise ValueError(f"protobuf wire type {wt}")
        if i > len(buf):
            raise ValueError("truncated protobuf")
        out.append((number, wt, value))
    return out


def _pb_encode_varint(value: int) -> bytes:
    out = bytearray()
    while True:
        b, value = value & 0x7F, value >> 7
        out.append(b | 0x80 if value else b)
        if not value:
            return bytes(out)


def _pb_encode(fields) -> bytes:
    out = bytearray()
    for number, wt, value in fields:
        out += _pb_encode_varint((number << 3) | wt)
        if wt == 0:
            out += _pb_encode_varint(value)
        elif wt == 2:
            out += _pb_encode_varint(len(value)) + value
        else:
            out += value
    return bytes(out)


def _pb_floats(attribute) -> list[float]:
    """AttributeProto.floats (field 7), packed or not."""
    out = []
    for f, wt, v in attribute:
        if f == 7 and wt == 5:
            out.append(np.frombuffer(v, "<f4")[0])
        elif f == 7 and wt == 2:
            out.extend(np.frombuffer(v, "<f4").tolist())
    return out


def _session(source: Path | bytes, threads: int, path: Path | None = None):
    """An onnxruntime session of the model file (or bytes of ``path``'s model) on ``threads`` threads."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = max(1, int(threads))
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.log_severity_level = 3
    try:
        return ort.InferenceSession(source if isinstance(source, bytes) else str(source), options, providers=["CPUExecutionProvider"])
    except Exception as exc:   # onnxruntime raises its own types for unreadable models
        raise ModelError(f"segmenter model {path or source}: onnxruntime cannot load it ({exc})") from None


def warm_up() -> float:
    """Compile every compiled (numba) kernel of the segmentation paths, or load them from numba's cache next
    to their modules, on a small synthetic scene; returns the seconds it took.

    From a cold cache the kernels take about 25 s to compile, which would otherwise fall on the first frame
    of a session (or the first test); ``planning.warmup`` does the same for the planning kernels.
    """
    import time

    from harvest.core.header import Header
    from harvest.perception.colour_segmenter import beyond_range
    from harvest.perception.rgbd_cloud import rgbd_to_sensor_cloud
    from harvest.perception.types import CameraModel, RgbdFrame

    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    pose = np.eye(4)
    pose[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]      # looking along +y
    pose[:3, 3] = [0.0, -0.3, 0.9]
    cam = CameraModel(Header(0, "camera"), 32, 24, 26.0, 26.0, 15.5, 11.5, pose)
    frame = RgbdFrame(Header(0, "camera"), cam, rng.integers(0, 256, (24, 32, 3), dtype=np.uint8),
                      rng.uniform(0.5, 2.0, (24, 32)).astype(np.float32))
    rgbd_to_sensor_cloud(frame)
    # A scene of every kind of cluster the grouping looks at: two stems with a wire, a vertical rod in two
    # pieces (a cucumber), a ball, a flat blade, and leaf points hinted as fruit.
    parts, labels = [], []

    def add(points, label):
        parts.append(points)
        labels.append(np.full(len(points), int(label), np.uint8))

    for x in (-0.1, 0.25):
        z = rng.uniform(0.5, 1.3, 1500)
        a = rng.uniform(np.pi, 2 * np.pi, 1500)
        add(np.column_stack([x + 0.006 * np.cos(a), 0.6 + 0.006 * np.sin(a), z]), Label.STEM)
        add(np.column_stack([x + 0.009 * np.cos(4 * z), 0.6 - 0.009 * np.abs(np.sin(4 * z)), z]), Label.WIRE)
    for z0, z1 in ((0.7, 0.82), (0.88, 1.0)):
        z = rng.uniform(z0, z1, 1200)
        a = rng.uniform(np.pi, 2 * np.pi, 1200)
        add(np.column_stack([0.05 + 0.02 * np.cos(a), 0.6 + 0.02 * np.sin(a), z]), Label.FRUIT)
    v = rng.normal(size=(3000, 3))
    v = v[v[:, 1] < 0][:1200] / np.linalg.norm(v[v[:, 1] < 0][:1200], axis=1, keepdims=True)
    add(np.array([0.15, 0.6, 0.7]) + 0.04 * v, Label.FRUIT)
    add(np.column_stack([rng.uniform(-0.3, -0.2, 800), np.full(800, 0.62), rng.uniform(0.9, 1.0, 800)]), Label.FRUIT)
    add(np.array([0.15, 0.55, 1.1]) + 0.04 * v[:600], Label.LEAF)
    points = np.concatenate(parts).astype(np.float32)
    labels = np.concatenate(labels)
    colours = rng.integers(0, 256, (len(points), 3), dtype=np.uint8)
    pixels = rng.integers(0, 640, (len(points), 2)).astype(np.uint16)     # any pixels: the kernels compile
    cloud = LabelledCloud(Header(0, "world"), points, colours, labels, np.full(len(points), -1, np.int32),
                          pose[:3, 3].copy(), pixels=pixels)
    image = rng.integers(0, 256, (640, 640, 3), dtype=np.uint8)          # the image the pixels index
    for config in (LearnedSegmenterConfig(), LearnedSegmenterConfig.for_stereo()):
        segmenter = LearnedSegmenter(config)
        segmenter.segment(cloud, image=image)
        segmenter._grouping.group(cloud, labels, fruit_hint=labels == Label.LEAF)
    voxel_dbscan(points.astype(np.float64), 0.012, 10)
    beyond_range(cloud, 1.0)
    return time.perf_counter() - t0
