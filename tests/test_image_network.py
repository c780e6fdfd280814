"""The image network beside the point network (issue 14's stereo fruit): its input, its cells, the shipped
model and its card, the learned segmenter's use of it on stereo, and its trainer's ONNX export."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from harvest.core.header import InvalidMessage
from harvest.perception.image_network import (
    INPUT_SPEC,
    OUTPUT_CELL_PX,
    ImageModelError,
    ImageNetwork,
    image_input,
    image_model_path,
    load_image_card,
)
from harvest.perception.learned_segmenter import DEFAULT_MODEL, LearnedSegmenter, LearnedSegmenterConfig, ModelError
from harvest.perception.segmentation import segment_sensor_cloud
from harvest.perception.types import Label

SHIPPED_IMAGE = image_model_path(DEFAULT_MODEL)


def _stereo(preset="tomato", seed=791):
    from harvest.experiments.bench_perception import render_frame
    from harvest.experiments.perception_setup import perception_setup
    from harvest.perception.stereo_cloud import StereoCloud

    setup = perception_setup(preset, "randomised", n_fruit=6)
    rendered = render_frame(setup.row, setup, np.random.default_rng([seed, 0]), 1)
    return StereoCloud()(rendered.stereo.frame), rendered


def test_the_input_cancels_exposure_and_white_balance_and_is_padded_to_whole_cells():
    rng = np.random.default_rng(0)
    img = rng.integers(40, 200, (30, 50, 3), dtype=np.uint8)
    x = image_input(img)
    assert x.shape == (3, 16, 28) and x.dtype == np.float32          # 32 x 56 px padded, at half resolution
    assert np.all(x[:, 15:, :] == 0) and np.all(x[:, :, 25:] == 0)   # the padding is the reference colour
    gain = np.array([0.5, 0.6, 0.45])                                # a darker frame with another balance
    dim = np.round(img * gain).astype(np.uint8)
    assert np.abs(image_input(dim) - x).max() < 0.02                  # only uint8 rounding differs
    assert np.abs(x).max() > 0.1                                      # ... and the input is not all zero


def test_a_point_takes_the_scores_of_its_pixels_four_pixel_cell():
    scores = np.arange(2 * 3 * 4, dtype=np.float32).reshape(2, 3, 4)
    pixels = np.array([[0, 0], [3, 3], [4, 0], [15, 11], [9, 6]], np.uint16)     # (u, v)
    at = ImageNetwork.at_pixels(scores, pixels)
    cells = [(0, 0), (0, 0), (0, 1), (2, 3), (1, 2)]                               # (row, column)
    assert at.shape == (5, 2) and at.dtype == np.float64
    for k, (r, c) in enumerate(cells):
        assert at[k].tolist() == scores[:, r, c].tolist()
    assert OUTPUT_CELL_PX == 4


def test_the_shipped_image_network_is_small_versioned_and_scores_the_point_networks_classes():
    card = load_image_card(SHIPPED_IMAGE)
    assert card["input"] == INPUT_SPEC and card["format_version"].startswith("1.")
    assert SHIPPED_IMAGE.stat().st_size < 20e6
    assert card["classes"] == json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())["classes"]
    assert card["train"]["heldout_cell_iou"]["1"] > 0.5                 # fruit cells, held-out images
    net = ImageNetwork(SHIPPED_IMAGE)
    scores = net.scores(np.full((48, 64, 3), 90, np.uint8))
    assert scores.shape == (5, 12, 16)
    assert np.allclose(scores.sum(axis=0), 1.0, atol=1e-5)


def test_an_image_network_made_for_another_input_is_refused_by_name(tmp_path):
    model = tmp_path / "seg.onnx"
    shutil.copy(DEFAULT_MODEL, model)
    shutil.copy(DEFAULT_MODEL.with_suffix(".json"), model.with_suffix(".json"))
    with pytest.raises(ModelError, match="image network .* not found"):
        LearnedSegmenter(LearnedSegmenterConfig.for_stereo(model_path=str(model)))
    image = image_model_path(model)
    shutil.copy(SHIPPED_IMAGE, image)
    card = json.loads(SHIPPED_IMAGE.with_suffix(".json").read_text())
    card["input"]["channels"] = 5
    image.with_suffix(".json").write_text(json.dumps(card))
    with pytest.raises(ImageModelError, match="retrain"):
        load_image_card(image)
    with pytest.raises(ModelError, match="retrain"):
        LearnedSegmenter(LearnedSegmenterConfig.for_stereo(model_path=str(model)))
    LearnedSegmenter(LearnedSegmenterConfig(model_path=str(model)))      # RGB-D does not use it: loads
    with pytest.raises(ValueError, match="image_weight"):
        LearnedSegmenterConfig(image_weight=1.5)


def test_stereo_needs_the_image_its_pixels_index_and_says_so():
    sensor, _ = _stereo()
    seg = LearnedSegmenter(LearnedSegmenterConfig.for_stereo())
    assert seg.needs_image and not LearnedSegmenter().needs_image
    with pytest.raises(InvalidMessage, match="image"):
        seg.segment(sensor.cloud)
    with pytest.raises(InvalidMessage, match="reach column"):
        seg.segment(sensor.cloud, image=sensor.image[:100, :100])
    with pytest.raises(InvalidMessage, match="uint8"):
        seg.segment(sensor.cloud, image=sensor.image.astype(np.float32))
    a = segment_sensor_cloud(seg, sensor)
    b = seg.segment(sensor.cloud, image=sensor.image.copy())
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.instances, b.instances)    # deterministic
    assert np.array_equal(a.points, sensor.cloud.points)                                       # the contract


def test_the_image_networks_scores_join_the_point_networks_by_their_weights(monkeypatch):
    sensor, _ = _stereo(seed=792)
    stem_everywhere = np.zeros((5, 120, 160), np.float32)
    stem_everywhere[int(Label.STEM)] = 1.0
    monkeypatch.setattr(ImageNetwork, "scores", lambda self, image: stem_everywhere)
    near = np.linalg.norm(sensor.cloud.points - sensor.cloud.sensor_origin, axis=1) <= 1.5
    only_image = LearnedSegmenter(LearnedSegmenterConfig.for_stereo(image_weight=1.0, image_weight_thin=1.0))
    labels = only_image.classify(sensor.cloud, sensor.image)
    assert np.all(labels[near] == Label.STEM)                 # weight 1: the image network's scores alone
    seg = LearnedSegmenter(LearnedSegmenterConfig.for_stereo())
    joined = seg.classify(sensor.cloud, sensor.image)
    alone = LearnedSegmenter(LearnedSegmenterConfig.for_stereo(image_weight=0.0, image_weight_thin=0.0)).classify(
        sensor.cloud)
    # At the shipped weights a STEM vote of 1 from the image adds only 0.1 to a point's stem score: most points
    # keep the point network's class, and none becomes FRUIT for it.
    changed = joined != alone
    assert 0 < np.count_nonzero(changed) < 0.5 * np.count_nonzero(near)
    assert not np.any(changed & (joined == Label.FRUIT))


def test_the_onnx_export_computes_what_the_trained_net_computes(tmp_path):
    # In a child process: JAX starts threads that a later test's fork (with a preexec_fn) must not inherit.
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", _EXPORT_CHECK, str(tmp_path)], capture_output=True, text=True,
                         timeout=600)
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["same_bytes"]                       # the same seed, the same model
    assert result["images"] == 4
    assert result["shape"] == [1, 5, 12, 16]
    assert result["max_difference"] < 1e-4            # ONNX computes what the JAX net computes


_EXPORT_CHECK = """
import json, shutil, sys
from pathlib import Path
import jax
import numpy as np
import onnx
import onnxruntime as ort
from onnx import numpy_helper
from harvest.experiments.train_image_network import ImageTrainConfig, _forward, train_image_network
from harvest.perception.image_network import image_input, load_image_card

tmp = Path(sys.argv[1])
rng = np.random.default_rng(3)
images = [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(4)]
labels = [rng.integers(0, 5, (48, 64)).astype(np.uint8) for _ in range(4)]
for k in range(2):
    train_image_network(images, labels, ImageTrainConfig(width=4, epochs=2), tmp / f"net{k}.onnx")
out = tmp / "net0.onnx"
params = {}
for init in onnx.load(out).graph.initializer:
    name, _, kind = init.name.rpartition("_")
    if kind in ("w", "b"):
        params.setdefault(name, {})[kind] = jax.numpy.asarray(numpy_helper.to_array(init))
x = image_input(images[0])[None]
want = np.asarray(_forward(params, jax.numpy.asarray(x), 4))
got = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"]).run(["logits"], {"image": x})[0]
print(json.dumps({"same_bytes": out.read_bytes() == (tmp / "net1.onnx").read_bytes(),
                  "images": load_image_card(out)["train"]["images"], "shape": list(got.shape),
                  "max_difference": float(np.abs(got - want).max())}))
"""
