"""The learned segmenter: the shipped model and its card, the segmenter contract, the workspace gate, typed
errors for unusable models, and `harvest train segmenter` end to end on a tiny budget."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from harvest.app.cli import main
from harvest.core.header import Header
from harvest.perception.learned_segmenter import (
    DEFAULT_MODEL,
    LearnedSegmenter,
    LearnedSegmenterConfig,
    ModelError,
    card_path,
    load_card,
)
from harvest.perception.point_features import PointFeatureConfig, feature_names, point_features
from harvest.perception.segmenters import SEGMENTERS, make_segmenter
from harvest.perception.types import Label, LabelledCloud


def _render(preset="sweet_pepper", seed=777, domain="randomised"):
    from harvest.experiments.bench_perception import render_frame, sensor_clouds
    from harvest.experiments.perception_setup import perception_setup

    setup = perception_setup(preset, domain, n_fruit=6)
    return sensor_clouds(render_frame(setup.row, setup, np.random.default_rng([seed, 0]), 1))


def test_the_shipped_model_is_small_versioned_and_matches_the_features_this_code_computes():
    card = load_card(DEFAULT_MODEL)
    assert DEFAULT_MODEL.stat().st_size <= 20e6
    assert card["format_version"].split(".")[0] == "1"
    assert tuple(card["features"]["names"]) == feature_names(PointFeatureConfig())
    assert set(card["classes"]) == {int(c) for c in (Label.FRUIT, Label.STEM, Label.WIRE, Label.LEAF, Label.OTHER)}
    assert card["train"]["heldout_accuracy"] > 0.9


def test_learned_segmenter_keeps_the_contract_and_is_deterministic():
    cloud, truth = _render()["rgbd"]
    seg = LearnedSegmenter()
    a, b = seg.segment(cloud), seg.segment(cloud)
    assert np.array_equal(a.points, cloud.points) and np.array_equal(a.colours, cloud.colours)
    assert a.header == cloud.header and np.array_equal(a.sensor_origin, cloud.sensor_origin)
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.instances, b.instances)
    soft = (a.labels == Label.LEAF) | (a.labels == Label.OTHER)
    assert np.all(a.instances[soft] == -1)
    assert np.all(a.instances[a.labels == Label.FRUIT] >= 0)
    # It labels this unseen randomised frame mostly right (the bench measures it properly).
    fruit = (a.labels == Label.FRUIT) | (truth == Label.FRUIT)
    assert np.mean(a.labels[fruit] == truth[fruit]) > 0.8


def test_points_beyond_the_workspace_are_never_fruit_stem_or_wire():
    cloud, truth = _render(seed=778)["rgbd"]
    far = np.linalg.norm(cloud.points - cloud.sensor_origin.astype(np.float32), axis=1) > 1.5
    assert far.sum() > 1000       # the randomised domain has a background with depth returns
    out = LearnedSegmenter().segment(cloud)
    assert np.all(out.labels[far] == Label.OTHER)


def test_an_empty_cloud_gives_an_empty_cloud():
    empty = LabelledCloud(Header(1, "world"), np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8),
                          np.zeros(0, np.uint8), np.zeros(0, np.int32), np.zeros(3))
    out = LearnedSegmenter().segment(empty)
    assert len(out) == 0


def test_point_features_are_invariant_to_exposure_and_white_balance_in_their_colour_ratios():
    cloud, _ = _render(seed=779, domain="default")["rgbd"]
    f0 = point_features(cloud.points, cloud.colours, cloud.sensor_origin)
    scaled = np.clip(cloud.colours.astype(float) * np.array([0.7, 0.8, 0.75]), 0, 255).round().astype(np.uint8)
    f1 = point_features(cloud.points, scaled, cloud.sensor_origin)
    names = feature_names(PointFeatureConfig())
    for name in ("r", "g", "b", "fine_r", "coarse_g"):
        k = names.index(name)
        bright = cloud.colours.min(axis=1) > 40       # away from quantisation at the dark end
        assert np.median(np.abs(f0[bright, k] - f1[bright, k])) < 0.05
    k = names.index("val")
    assert np.median(f0[:, k] - f1[:, k]) > 0.05      # brightness itself does change


def test_unusable_models_are_refused_with_a_typed_error(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        LearnedSegmenter(LearnedSegmenterConfig(model_path=str(tmp_path / "none.onnx")))
    model = tmp_path / "m.onnx"
    shutil.copy(DEFAULT_MODEL, model)
    card = json.loads(card_path(DEFAULT_MODEL).read_text())
    card_path(model).write_text(json.dumps({**card, "format_version": "2.0"}))
    with pytest.raises(ModelError, match="format version 2.0"):
        LearnedSegmenter(LearnedSegmenterConfig(model_path=str(model)))
    card_path(model).write_text(json.dumps({**card, "features": {**card["features"], "names": ["log_r"]}}))
    with pytest.raises(ModelError, match="retrain"):
        LearnedSegmenter(LearnedSegmenterConfig(model_path=str(model)))
    card_path(model).write_text(json.dumps(card))
    model.write_bytes(b"not an onnx model")
    with pytest.raises(ModelError, match="onnxruntime cannot load"):
        LearnedSegmenter(LearnedSegmenterConfig(model_path=str(model)))


def test_segmenters_are_chosen_by_name():
    assert SEGMENTERS == ("colour", "learned")
    assert type(make_segmenter("colour")).__name__ == "ColourSegmenter"
    assert type(make_segmenter("learned", stereo=True)).__name__ == "LearnedSegmenter"
    with pytest.raises(ValueError, match="unknown segmenter 'cnn'"):
        make_segmenter("cnn")
    from harvest.app.pipeline import PipelineConfig
    with pytest.raises(ValueError, match="PipelineConfig.segmenter"):
        PipelineConfig(segmenter="cnn")


def test_train_segmenter_writes_a_loadable_model_and_the_same_seed_gives_the_same_model(tmp_path, capsys):
    out = []
    for k in range(2):
        path = tmp_path / f"m{k}" / "seg.onnx"
        assert main(["train", "segmenter", "--frames", "1", "--epochs", "3", "--out", str(path), "--json"]) == 0
        card = json.loads(capsys.readouterr().out)
        assert card["train"]["frames_per_preset"] == 1 and card["train"]["samples"] > 1000
        out.append(path.read_bytes())
    assert out[0] == out[1]
    seg = LearnedSegmenter(LearnedSegmenterConfig(model_path=str(tmp_path / "m0" / "seg.onnx")))
    cloud, _ = _render(seed=780)["rgbd"]
    assert len(seg.segment(cloud)) == len(cloud)
    assert main(["train", "segmenter", "--frames", "0"]) == 2
    assert "--frames must be >= 1" in capsys.readouterr().err


def test_sessions_recorded_before_the_choice_replay_with_the_colour_rules():
    from harvest.app.stage_replay import CONFIG_METADATA_NAME, session_pipeline_config

    old = {CONFIG_METADATA_NAME: {"pipeline": json.dumps({"robot": "r1"})}}
    assert session_pipeline_config(old)[0].segmenter == "colour"
    new = {CONFIG_METADATA_NAME: {"pipeline": json.dumps({"robot": "r1", "segmenter": "learned"})}}
    assert session_pipeline_config(new)[0].segmenter == "learned"
