"""Learned segmenter: a small neural network labels each point from its colour and local shape, then the
colour segmenter's geometric steps give stems, wires and fruit their instances.

The network (``point_features`` in, one of FRUIT/STEM/WIRE/LEAF/OTHER out) is trained by `harvest
train segmenter` on randomised renders with their truth labels (``harvest.experiments.train_segmenter``)
and shipped as ONNX beside a JSON card naming its format version, its feature columns and its classes;
it runs through onnxruntime on one thread. Bac 2015 used a trained pixel classifier and Chen 2023
Mask R-CNN; this is the per-point analogue, small enough for a CPU.

After the network: scores are averaged with their fine voxel's mean (speckle), FRUIT specks smaller than
``min_fruit_points`` take their next-best class, points beyond the workspace gate are OTHER. Then the
geometric steps (``ColourSegmenter.group``): stem axes, wires on them, fruit balls; LEAF clusters the
network thinks could hold fruit are still searched for a ball or a vertical rod (a green fruit wholly
taken for a leaf), a FRUIT cluster shaped as a vertical rod is one cucumber, and rod pieces cut apart by
a leaf are joined. Leaf points are not absorbed into fruit balls (the network has told them apart).

Deterministic: onnxruntime's CPU kernels on one thread, then the colour segmenter's seeded RANSAC.
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from harvest.perception.clustering import voxel_dbscan
from harvest.perception.colour_segmenter import ColourSegmenter, ColourSegmenterConfig, beyond_range
from harvest.perception.point_features import PointFeatureConfig, feature_names, point_features_and_voxels
from harvest.perception.types import Label, LabelledCloud

log = logging.getLogger(__name__)

#: The shipped model, beside this module.
MODEL_DIR = Path(__file__).resolve().parent / "models"
DEFAULT_MODEL = MODEL_DIR / "segmenter.onnx"
#: Major version of the model card this code reads; a card of another major version is refused.
MODEL_FORMAT_MAJOR = 1


#: The colour segmenter's geometric steps as the learned one uses them: the network has already told leaves
#: from fruit, so leaf points inside a fruit's ball stay leaves; its FRUIT clusters get the shape checks.
LEARNED_GROUPING_CHANGES = {"absorb_leaf_in_fruit": False, "fruit_shape_checks": True}
LEARNED_GROUPING = ColourSegmenterConfig(**LEARNED_GROUPING_CHANGES)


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

    @classmethod
    def for_stereo(cls, **overrides) -> "LearnedSegmenterConfig":
        # No green-fruit search on stereo: its noisy leaves pass for balls more often than not.
        return cls(grouping=replace(ColourSegmenterConfig.for_stereo(), **LEARNED_GROUPING_CHANGES,
                                    green_fruit_search=False), stereo=True, **overrides)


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
        self._grouping = ColourSegmenter(config.grouping)

    def classify(self, cloud: LabelledCloud) -> np.ndarray:
        """Per-point Label (N uint8): the network's scores, smoothed over each fine voxel, their best class;
        FRUIT specks too small to be a fruit take their next-best class; points beyond the workspace gate
        OTHER."""
        return self._classify(cloud)[0]

    def _classify(self, cloud: LabelledCloud) -> tuple[np.ndarray, np.ndarray]:
        """``classify`` and the points whose fruit score is at least ``fruit_hint_score`` (N bool)."""
        c = self.config
        labels = np.full(len(cloud), int(Label.OTHER), np.uint8)
        hint = np.zeros(len(cloud), bool)
        near = np.flatnonzero(~beyond_range(cloud, c.grouping.max_range_m))
        if not len(near):
            return labels, hint
        pts = cloud.points[near]
        x, voxel = point_features_and_voxels(pts, cloud.colours[near], cloud.sensor_origin, self.features, c.stereo)
        scores = np.asarray(self._session.run(self._scores, {self._input: x})[0], np.float64)
        if c.smoothing > 0:
            counts = np.bincount(voxel).astype(np.float64)
            mean = np.stack([np.bincount(voxel, weights=scores[:, j]) for j in range(scores.shape[1])], 1)
            scores = (1.0 - c.smoothing) * scores + c.smoothing * (mean / counts[:, None])[voxel]
        best = self.classes[np.argmax(scores, axis=1)]
        fruit = np.flatnonzero(best == Label.FRUIT)
        if len(fruit):
            ids = voxel_dbscan(pts[fruit].astype(np.float64), c.grouping.fruit_cluster_eps_m, c.min_fruit_points)
            speck = fruit[ids < 0]
            if len(speck):
                other = scores[speck].copy()
                other[:, self.classes == Label.FRUIT] = -np.inf
                best[speck] = self.classes[np.argmax(other, axis=1)]
        labels[near] = best
        hint[near] = scores[:, self.classes == Label.FRUIT][:, 0] >= c.fruit_hint_score
        return labels, hint

    def segment(self, cloud: LabelledCloud) -> LabelledCloud:
        labels, hint = self._classify(cloud)
        return self._grouping.group(cloud, labels, fruit_hint=hint)


def load_card(model_path: Path) -> dict:
    """The model's JSON card, checked against this code: format major version and feature columns."""
    model_path = Path(model_path)
    if not model_path.is_file():
        raise ModelError(f"segmenter model {model_path} not found (make one with `harvest train segmenter`)")
    card_file = card_path(model_path)
    try:
        card = json.loads(card_file.read_text())
    except (OSError, ValueError) as exc:
        raise ModelError(f"segmenter model card {card_file}: cannot read it ({exc})") from None
    version = str(card.get("format_version", ""))
    major = version.split(".")[0]
    if major != str(MODEL_FORMAT_MAJOR):
        raise ModelError(f"segmenter model card {card_file}: format version {version or 'missing'}, this code "
                         f"reads {MODEL_FORMAT_MAJOR}.x")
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


def _session(path: Path, threads: int):
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = max(1, int(threads))
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as exc:   # onnxruntime raises its own types for unreadable models
        raise ModelError(f"segmenter model {path}: onnxruntime cannot load it ({exc})") from None
