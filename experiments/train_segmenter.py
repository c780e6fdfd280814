"""`harvest train segmenter`: train the learned segmenter's network on randomised renders and their truth.

Each training frame is a fresh row of one of the crop presets (sweet pepper, tomato, cucumber, in turn)
in the randomised sensor domain (every other one with issue 11's clutter), seen by the platform camera
from a random place; its RGB-D cloud and its stereo cloud both go in, every point labelled from the
renderer's truth (boxes OTHER; the background lies beyond the workspace gate and is left out). A sample of each cloud's points (every point of the rare classes, at most
``max_per_class`` of each class) with ``point_features`` trains a scikit-learn multi-layer perceptron
behind a standard scaler; the pair is exported to ONNX (skl2onnx) with a JSON card: format version,
feature columns, classes, this config, held-out accuracy and the training time.

The same frames' stereo left images, with their truth label images, then train the image network
(``train_image_network``, JAX), written beside the point network as ``<name>_image.onnx`` with its card.

Seeds: frame k of preset p draws from ``default_rng([seed, p, k])``, the network from ``seed``; the
benches draw rows from ``default_rng([seed, frame])``, so the training rows are never the bench's.
Reproducible: the same seed and library versions give the same model (one BLAS thread).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

#: The presets trained on, in turn.
TRAIN_PRESETS = ("sweet_pepper", "tomato", "cucumber")
#: Card format written (``perception.learned_segmenter.MODEL_FORMAT_MAJOR`` reads the major part).
CARD_FORMAT = "1.0"


@dataclass(frozen=True, slots=True)
class TrainConfig:
    """What the shipped model was trained with (the defaults)."""

    seed: int = 1
    frames_per_preset: int = 50
    n_fruit: int = 8
    max_per_class: int = 1000          # points per class per cloud at most (rare classes keep all theirs):
    #                                    many frames of few points each teach more than the reverse (more lights)
    hidden_layers: tuple[int, ...] = (64, 32)
    epochs: int = 60
    batch_size: int = 2048
    learning_rate: float = 0.003
    l2: float = 1e-4
    holdout_fraction: float = 0.1
    domain: str = "randomised"
    sensors: tuple[str, ...] = ("rgbd", "stereo")
    image_epochs: int = 30             # the image network's (``train_image_network``), on the stereo left images
    image_width: int = 16


def _frames(cfg: TrainConfig, progress=None, images: list | None = None):
    """Yield (features (M, F), labels (M,)) per cloud of every training frame; append (stereo left image,
    its truth label image) of each frame to ``images`` when given."""
    from harvest.experiments.bench_perception import render_frame, sensor_clouds
    from harvest.experiments.perception_setup import perception_setup
    from harvest.perception.colour_segmenter import ColourSegmenterConfig, beyond_range
    from harvest.perception.point_features import PointFeatureConfig, point_features
    from harvest.perception.types import Label
    from harvest.sim.clutter import ClutterConfig

    total = len(TRAIN_PRESETS) * cfg.frames_per_preset
    done = 0
    for p, preset in enumerate(TRAIN_PRESETS):
        setup = perception_setup(preset, cfg.domain, n_fruit=cfg.n_fruit)
        for k in range(cfg.frames_per_preset):
            rng = np.random.default_rng([cfg.seed, p, k])
            # Every other frame with issue 11's clutter, so that boxes and stray wires are seen as OTHER.
            row_config = replace(setup.row, clutter=ClutterConfig()) if k % 2 else setup.row
            rendered = render_frame(row_config, setup, rng, k)
            clouds = sensor_clouds(rendered)
            if images is not None:
                images.append((rendered.stereo.frame.left, rendered.stereo.true_labels))
            for sensor in cfg.sensors:
                cloud, truth = clouds[sensor]
                near = ~beyond_range(cloud, ColourSegmenterConfig().max_range_m)
                # Features pooled over what the segmenter pools over at run time: every point within range.
                feats = point_features(cloud.points[near], cloud.colours[near], cloud.sensor_origin,
                                       PointFeatureConfig(), stereo=sensor == "stereo", pixels=cloud.pixels[near])
                labels = truth[near]
                if sensor == "stereo":
                    # Background pixels that stereo matched to the crop's depth (the halo block matching
                    # leaves round foreground edges) look like the background but sit in the crop: no
                    # label is right for them, so they do not teach the network anything.
                    keep = labels != Label.OTHER
                    feats, labels = feats[keep], labels[keep]
                pick = _balanced(labels, cfg.max_per_class, rng)
                yield feats[pick], labels[pick]
            done += 1
            if progress:
                progress(done, total)


def _balanced(labels: np.ndarray, cap: int, rng: np.random.Generator) -> np.ndarray:
    """Indices: every point of a class with at most ``cap`` points, else ``cap`` drawn without replacement."""
    out = []
    for c in np.unique(labels):
        idx = np.flatnonzero(labels == c)
        out.append(idx if len(idx) <= cap else rng.choice(idx, cap, replace=False))
    return np.sort(np.concatenate(out)) if out else np.zeros(0, np.int64)


def train(cfg: TrainConfig, out: Path, progress=None, image_progress=None) -> dict:
    """Render, train the point network and export ``out`` (.onnx) and its card (.json), then the image network
    beside it (``image_network.image_model_path``); returns the point network's card, which names the other.
    ``progress(frame, frames)`` while rendering, ``image_progress(epoch, epochs)`` while training the image
    network."""
    from skl2onnx import convert_sklearn
    from skl2onnx.common.data_types import FloatTensorType
    from sklearn.neural_network import MLPClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    from harvest.experiments.train_image_network import ImageTrainConfig, train_image_network
    from harvest.perception.image_network import image_model_path
    from harvest.perception.learned_segmenter import card_path
    from harvest.perception.point_features import PointFeatureConfig, feature_names

    t0 = time.perf_counter()
    xs, ys, images = [], [], []
    for x, y in _frames(cfg, progress, images):
        xs.append(x)
        ys.append(y)
    x, y = np.concatenate(xs), np.concatenate(ys)
    render_s = time.perf_counter() - t0
    rng = np.random.default_rng(cfg.seed)
    held = rng.random(len(y)) < cfg.holdout_fraction
    model = make_pipeline(StandardScaler(), MLPClassifier(
        hidden_layer_sizes=cfg.hidden_layers, max_iter=cfg.epochs, batch_size=cfg.batch_size,
        learning_rate_init=cfg.learning_rate, alpha=cfg.l2, random_state=cfg.seed, shuffle=True,
        early_stopping=False, n_iter_no_change=cfg.epochs, tol=0.0))
    import warnings

    from sklearn.exceptions import ConvergenceWarning
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)   # a fixed epoch budget, not a tolerance
        model.fit(x[~held], y[~held])
    fit_s = time.perf_counter() - t0 - render_s
    pred = model.predict(x[held])
    classes = [int(c) for c in model.classes_]
    per_class = {str(c): float(np.mean(pred[y[held] == c] == c)) for c in classes if np.any(y[held] == c)}
    onnx = convert_sklearn(model, initial_types=[("features", FloatTensorType([None, x.shape[1]]))],
                           options={id(model.steps[-1][1]): {"zipmap": False}}, target_opset=17,
                           name="harvest-segmenter")   # a fixed name: the default is a random UUID
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(onnx.SerializeToString())
    card = {"format_version": CARD_FORMAT, "model": out.name, "classes": classes,
            "features": {"names": list(feature_names(PointFeatureConfig())), "config": asdict(PointFeatureConfig())},
            "train": {**asdict(cfg), "presets": list(TRAIN_PRESETS), "samples": int(len(y)),
                      "heldout_accuracy": float(np.mean(pred == y[held])), "heldout_recall": per_class,
                      "render_s": round(render_s, 1), "fit_s": round(fit_s, 1),
                      "model_bytes": out.stat().st_size}}
    image_out = image_model_path(out)
    image_card = train_image_network([im for im, _ in images], [lab for _, lab in images],
                                     ImageTrainConfig(seed=cfg.seed, width=cfg.image_width, epochs=cfg.image_epochs),
                                     image_out, image_progress)
    card["image_network"] = {"model": image_out.name, "model_bytes": image_out.stat().st_size,
                             "train_s": image_card["train"]["train_s"],
                             "heldout_cell_iou": image_card["train"]["heldout_cell_iou"]}
    card_path(out).write_text(json.dumps(card, indent=1) + "\n")
    return card


def run(args: argparse.Namespace) -> int:
    from harvest.experiments.progress import eta_progress
    from harvest.perception.learned_segmenter import DEFAULT_MODEL

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    cfg = TrainConfig(**{k: v for k, v in (("seed", args.seed), ("frames_per_preset", args.frames),
                                           ("epochs", args.epochs), ("image_epochs", args.image_epochs))
                         if v is not None})
    for name, flag in (("frames_per_preset", "frames"), ("epochs", "epochs"), ("image_epochs", "image-epochs")):
        if getattr(cfg, name) < 1:
            print(f"harvest train segmenter: --{flag} must be >= 1", file=sys.stderr)
            return 2
    out = Path(args.out) if args.out else DEFAULT_MODEL
    try:
        card = train(cfg, out, eta_progress("rendering frame", args.json, " (then fitting)"),
                     eta_progress("image network epoch", args.json))
    except ImportError as exc:
        print(f"harvest train segmenter: {exc.name} is not installed: pip install 'harvest-stack[train]'",
              file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(card))
    else:
        t = card["train"]
        im = card["image_network"]
        print(f"wrote {out} ({t['model_bytes'] / 1e3:.0f} kB) and its card: {t['samples']} samples, held-out "
              f"accuracy {t['heldout_accuracy']:.3f}, {t['render_s'] + t['fit_s']:.0f} s; and the image network "
              f"{out.with_name(im['model'])} ({im['model_bytes'] / 1e3:.0f} kB), held-out fruit cell IoU "
              f"{im['heldout_cell_iou'].get('1', float('nan')):.3f}, {im['train_s']:.0f} s")
    return 0


def register(subparsers) -> None:
    d = TrainConfig()
    p = subparsers.add_parser("segmenter", help="train the learned segmenter on randomised renders",
                              description="Render randomised frames of every crop preset with their truth "
                                          "labels, train the per-point network and the image network on the "
                                          "stereo left images, and write both as ONNX with their JSON cards "
                                          "(the image network beside the other, as NAME_image.onnx). The "
                                          "defaults reproduce the shipped models.")
    p.add_argument("--out", metavar="PATH", help="model file to write (default: the shipped perception/models/"
                                                 "segmenter.onnx)")
    p.add_argument("--seed", type=int, help=f"seed of the rows and the network (default {d.seed})")
    p.add_argument("--frames", type=int, help=f"frames per preset (default {d.frames_per_preset})")
    p.add_argument("--epochs", type=int, help=f"the point network's training epochs (default {d.epochs})")
    p.add_argument("--image-epochs", type=int, help=f"the image network's training epochs (default {d.image_epochs})")
    p.add_argument("--json", action="store_true", help="print the model card as JSON")
    p.set_defaults(func=run)

