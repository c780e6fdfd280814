"""The learned segmenter: the shipped model and its card, the segmenter contract, the workspace gate, typed
errors for unusable models, and `harvest train segmenter` end to end on a tiny budget."""
from __future__ import annotations

import functools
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
    f0 = point_features(cloud.points, cloud.colours, cloud.sensor_origin, pixels=cloud.pixels)
    scaled = np.clip(cloud.colours.astype(float) * np.array([0.7, 0.8, 0.75]), 0, 255).round().astype(np.uint8)
    f1 = point_features(cloud.points, scaled, cloud.sensor_origin, pixels=cloud.pixels)
    names = feature_names(PointFeatureConfig())
    for name in ("r", "g", "b", "fine_r", "coarse_g", "image9_r", "image33_g"):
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
    import subprocess
    import sys

    out = []
    for k in range(2):
        path = tmp_path / f"m{k}" / "seg.onnx"
        # In a child process: JAX starts threads that a later test's fork (with a preexec_fn) must not inherit.
        run = subprocess.run([sys.executable, "-m", "harvest.app.cli", "train", "segmenter", "--frames", "1",
                              "--epochs", "3", "--image-epochs", "2", "--out", str(path), "--json"],
                             capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stderr
        card = json.loads(run.stdout)
        assert card["train"]["frames_per_preset"] == 1 and card["train"]["samples"] > 1000
        assert card["image_network"]["model"] == "seg_image.onnx"
        out.append((path.read_bytes(), path.with_name("seg_image.onnx").read_bytes()))
    assert out[0] == out[1]                  # both networks, byte for byte
    seg = LearnedSegmenter(LearnedSegmenterConfig(model_path=str(tmp_path / "m0" / "seg.onnx")))
    cloud, _ = _render(seed=780)["rgbd"]
    assert len(seg.segment(cloud)) == len(cloud)
    from harvest.perception.image_network import load_image_card
    assert load_image_card(tmp_path / "m0" / "seg_image.onnx")["train"]["images"] == 3     # one per preset
    stereo = LearnedSegmenter(LearnedSegmenterConfig.for_stereo(model_path=str(tmp_path / "m0" / "seg.onnx")))
    assert stereo.needs_image
    assert main(["train", "segmenter", "--frames", "0"]) == 2
    assert "--frames must be >= 1" in capsys.readouterr().err


def test_sessions_recorded_before_the_choice_replay_with_the_colour_rules():
    from harvest.app.stage_replay import CONFIG_METADATA_NAME, session_pipeline_config

    old = {CONFIG_METADATA_NAME: {"pipeline": json.dumps({"robot": "r1"})}}
    assert session_pipeline_config(old)[0].segmenter == "colour"
    new = {CONFIG_METADATA_NAME: {"pipeline": json.dumps({"robot": "r1", "segmenter": "learned"})}}
    assert session_pipeline_config(new)[0].segmenter == "learned"


# --- issue 14's frame time: the same features and scores by faster means, and the strided network

@functools.lru_cache(maxsize=1)
def _tomato_frame():
    return _render("tomato", seed=783)["rgbd"]     # a small frame with fruit, stems, wires and leaves


def _plain_point_features(points, colours, origin, pixels, config=PointFeatureConfig()):
    """The features by their definition (numpy only, as ``point_features`` computed them before issue 14's
    frame time; the image columns by brute-force sums over each point's window of pixel cells)."""
    import cv2

    from harvest.perception.clustering import voxel_keys

    def colour(rgb, median):
        hsv = cv2.cvtColor(np.clip(rgb, 0, 255).astype(np.uint8).reshape(-1, 1, 3), cv2.COLOR_RGB2HSV)
        hsv = hsv.reshape(-1, 3).astype(np.float32)
        angle = hsv[:, 0] * (np.pi / 90.0)
        return np.column_stack([rgb / median, np.cos(angle), np.sin(angle), hsv[:, 1] / 255.0, hsv[:, 2] / 255.0])

    pts = np.asarray(points, np.float64)
    rgb = np.asarray(colours, np.float32)
    median = np.maximum(np.median(rgb, axis=0), 1.0)
    view = pts - origin
    view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-9)
    columns = [np.zeros((len(pts), 1), np.float32), colour(rgb, median)]
    for cell in (config.fine_cell_m, config.coarse_cell_m):
        _, inverse, counts = np.unique(voxel_keys(pts, cell), return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        m = len(counts)
        local = pts - np.floor(pts / cell) * cell
        mean = np.stack([np.bincount(inverse, weights=local[:, j], minlength=m) for j in range(3)], axis=1) / counts[:, None]
        cov = np.empty((m, 3, 3))
        for a in range(3):
            for b in range(a, 3):
                s = np.bincount(inverse, weights=local[:, a] * local[:, b], minlength=m) / counts
                cov[:, a, b] = cov[:, b, a] = s - mean[:, a] * mean[:, b]
        evals, evecs = np.linalg.eigh(cov)
        evals = np.maximum(evals, 0.0)
        l3, l2, l1 = evals[:, 0], evals[:, 1], evals[:, 2]
        denom = np.maximum(l1, 1e-12)
        ok = counts >= config.min_voxel_points
        feats = np.zeros((m, 7))
        feats[:, 0], feats[:, 1], feats[:, 2] = (l1 - l2) / denom, (l2 - l3) / denom, l3 / denom
        feats[:, 3], feats[:, 4] = np.abs(evecs[:, 2, 2]), np.abs(evecs[:, 2, 0])
        feats[~ok, :5] = 0.0
        feats[:, 6] = np.log(counts)
        shape = feats[inverse]
        shape[:, 5] = np.where(ok[inverse], np.abs(np.sum(evecs[:, :, 0][inverse] * view, axis=1)), 0.0)
        mean_rgb = np.stack([np.bincount(inverse, weights=rgb[:, j]) for j in range(3)], axis=1) / counts[:, None]
        columns += [colour(mean_rgb.astype(np.float32), median)[inverse], shape.astype(np.float32)]
    cell = config.image_cell_px
    cu, cv = pixels[:, 0].astype(np.int64) // cell, pixels[:, 1].astype(np.int64) // cell
    s = colours.astype(np.int64).sum(axis=1)
    values = np.column_stack([colours.astype(np.int64), np.ones(len(s), np.int64), s, s * s])
    for w, k in enumerate(config.image_windows_cells):
        h = k // 2
        sums = np.zeros((len(pts), 6), np.int64)
        for i in range(len(pts)):
            inside = (np.abs(cu - cu[i]) <= h) & (np.abs(cv - cv[i]) <= h)
            sums[i] = values[inside].sum(axis=0)
        count = sums[:, 3].astype(np.float64)
        columns += [colour((sums[:, :3] / count[:, None]).astype(np.float32), median),
                    (count / float(k * cell) ** 2)[:, None].astype(np.float32)]
        if w == 0:
            spread = np.sqrt((sums[:, 3] * sums[:, 5] - sums[:, 4] ** 2).astype(np.float64))
            first = (spread / (sums[:, 4] + 12.0 * sums[:, 3]))[:, None].astype(np.float32)
    columns.append(first)
    return np.concatenate(columns, axis=1).astype(np.float32)


def test_point_features_are_bit_for_bit_their_plain_definition_and_rows_of_a_subset_the_same():
    from harvest.perception.point_features import feature_tables

    cloud, _ = _tomato_frame()
    near = np.linalg.norm(cloud.points - cloud.sensor_origin, axis=1) <= 1.5
    args = (cloud.points[near], cloud.colours[near], cloud.sensor_origin)
    x = point_features(*args, pixels=cloud.pixels[near])
    assert x.shape[1] == len(feature_names(PointFeatureConfig())) == 53
    # The brute-force image sums are slow: a slice of the frame (its own cloud) is compared whole.
    part = slice(0, 4000)
    sub = (cloud.points[near][part], cloud.colours[near][part], cloud.sensor_origin)
    assert np.array_equal(point_features(*sub, pixels=cloud.pixels[near][part]),
                          _plain_point_features(*sub, cloud.pixels[near][part]))
    some = np.random.default_rng(0).choice(len(x), 500, replace=False)
    assert x.dtype == np.float32 and np.array_equal(feature_tables(*args, pixels=cloud.pixels[near]).rows(some),
                                                    x[some])


def test_the_input_scaler_run_in_numpy_gives_the_whole_models_very_scores():
    from harvest.perception.learned_segmenter import _session, _split_input_scaler

    seg = LearnedSegmenter()
    assert seg._scaler is not None              # the shipped model starts with skl2onnx's Scaler
    cloud, _ = _tomato_frame()
    x = point_features(cloud.points[:3000], cloud.colours[:3000], cloud.sensor_origin, pixels=cloud.pixels[:3000])
    whole = _session(DEFAULT_MODEL, 1).run(["probabilities"], {"features": x})[0]
    assert np.array_equal(seg._scores_of(x.copy()), whole.astype(np.float64))
    assert _split_input_scaler(b"not a model", "features", "probabilities") is None
    assert _split_input_scaler(seg._scaler[0], "features", "probabilities") is None     # no scaler left in it


def test_stride_sample_scores_every_kth_point_of_a_voxel_and_points_the_others_at_one_before_them():
    from harvest.perception.learned_segmenter import stride_sample

    voxel = np.random.default_rng(3).integers(0, 7, 400)
    scored, source = stride_sample(voxel, np.bincount(voxel, minlength=7), 3)
    for v in range(7):
        members = np.flatnonzero(voxel == v)
        assert np.array_equal(np.flatnonzero(scored[members]), np.arange(0, len(members), 3))
        assert np.array_equal(source[members], members[np.arange(len(members)) // 3 * 3])


def test_the_strided_network_labels_almost_every_point_as_scoring_every_point_does():
    cloud, truth = _tomato_frame()
    exact = LearnedSegmenter(LearnedSegmenterConfig(network_stride=1)).segment(cloud)
    fast = LearnedSegmenter().segment(cloud)
    assert LearnedSegmenterConfig().network_stride > 1
    assert np.mean(fast.labels == exact.labels) > 0.995
    for c in (Label.FRUIT, Label.STEM, Label.WIRE):
        a, b = fast.labels == c, exact.labels == c
        assert np.count_nonzero(a & b) >= 0.97 * np.count_nonzero(a | b)
    fruit = (exact.labels == Label.FRUIT) | (truth == Label.FRUIT)
    assert np.mean(fast.labels[fruit] == truth[fruit]) > 0.8
    with pytest.raises(ValueError, match="network_stride"):
        LearnedSegmenterConfig(network_stride=0)


def test_warm_up_compiles_every_kernel_a_frame_needs():
    import numba

    from harvest.perception import (
        clustering,
        colour_segmenter,
        geometry_fits,
        image_features,
        learned_segmenter,
        point_features,
        rgbd_cloud,
    )

    def compiled():
        return {(module.__name__, name): len(obj.signatures)
                for module in (clustering, colour_segmenter, geometry_fits, image_features, learned_segmenter,
                               point_features, rgbd_cloud)
                for name, obj in vars(module).items()
                if isinstance(obj, numba.core.registry.CPUDispatcher) and obj.__module__ == module.__name__}

    assert learned_segmenter.warm_up() > 0
    before = compiled()
    from harvest.experiments.bench_perception import render_frame
    from harvest.experiments.perception_setup import perception_setup
    from harvest.perception.rgbd_cloud import rgbd_to_sensor_cloud
    from harvest.perception.segmentation import segment_sensor_cloud
    from harvest.perception.stereo_cloud import StereoCloud

    setup = perception_setup("cucumber", "randomised", n_fruit=6)
    rendered = render_frame(setup.row, setup, np.random.default_rng([784, 0]), 1)
    LearnedSegmenter().segment(rgbd_to_sensor_cloud(rendered.rgbd.frame).cloud)
    segment_sensor_cloud(LearnedSegmenter(LearnedSegmenterConfig.for_stereo()), StereoCloud()(rendered.stereo.frame))
    assert compiled() == before          # nothing left to compile for a real frame of either sensor


# --- issue 14's stereo fruit: colour and texture over each point's image neighbourhood

def test_image_columns_pool_over_the_pixels_round_a_point_whatever_depth_it_was_given():
    """A smooth red patch beside a striped green one, the red patch's points given three depths (stereo's
    scattered depth): its points' image columns are alike, the stripes have the contrast, and a point at a
    hole's edge sees fewer of its window's pixels filled."""
    u, v = np.meshgrid(np.arange(60), np.arange(30))
    u, v = u.reshape(-1), v.reshape(-1)
    keep = ~((u >= 40) & (v < 15))                       # a hole in the top of the green patch
    u, v = u[keep], v[keep]
    red = u < 30
    colours = np.where(red[:, None], np.where((u % 3 == 0)[:, None], [196, 30, 30], [200, 30, 30]),   # faint grain, alike in every cell
                       np.where((u % 4 < 2)[:, None], [40, 160, 40], [20, 90, 20]))
    colours = colours.astype(np.uint8)
    depth = np.where(red, 0.8 + 0.05 * (u % 3), 0.8)    # three depths 5 cm apart across the red patch
    points = np.column_stack([u * 0.002, depth, v * 0.002]).astype(np.float32)
    pixels = np.column_stack([u, v]).astype(np.uint16)
    names = feature_names(PointFeatureConfig())
    x = point_features(points, colours, np.zeros(3), pixels=pixels)
    col = {n: x[:, names.index(n)] for n in ("image9_r", "image9_contrast", "image9_fill", "fine_r")}
    inner_red = red & (u >= 5) & (u < 25)
    assert np.ptp(col["image9_r"][inner_red]) == 0.0          # the same pixels round them, whatever the depth,
    assert np.ptp(col["fine_r"][inner_red]) > 0.01            # while their voxels pool each depth's points apart
    flat = point_features(np.column_stack([u * 0.002, np.full(len(u), 0.8), v * 0.002]).astype(np.float32),
                          colours, np.zeros(3), pixels=pixels)
    image = [names.index(n) for n in names if n.startswith("image")]
    assert np.array_equal(flat[:, image], x[:, image])       # the image columns do not see depth at all
    stripes = ~red & (u >= 35) & (v >= 20)
    assert col["image9_contrast"][inner_red].min() > 0
    assert col["image9_contrast"][stripes].min() > 5 * col["image9_contrast"][inner_red].max()
    edge = ~red & (v == 16) & (u >= 45) & (u < 55)           # just below the hole
    assert np.all(col["image9_fill"][edge] < 1.0) and np.all(col["image9_fill"][inner_red & (v > 10) & (v < 20)] == 1.0)


def test_a_cloud_without_pixels_is_refused_by_the_learned_segmenter_by_name_and_kept_by_the_colour_one():
    from harvest.core.header import InvalidMessage
    from harvest.perception.colour_segmenter import ColourSegmenter

    cloud, _ = _tomato_frame()
    assert cloud.has_pixels
    bare = LabelledCloud(cloud.header, cloud.points, cloud.colours, cloud.labels, cloud.instances,
                         cloud.sensor_origin, cloud.free_beam_ends)
    assert not bare.has_pixels
    with pytest.raises(InvalidMessage, match="LabelledCloud.pixels: 0 rows for .* image neighbourhood"):
        LearnedSegmenter().segment(bare)
    assert len(ColourSegmenter().segment(bare)) == len(bare)
    out = LearnedSegmenter().segment(cloud)
    assert np.array_equal(out.pixels, cloud.pixels)            # the segmenter keeps the points' pixels
    some = np.random.default_rng(1).random(len(cloud)) < 0.3
    assert np.array_equal(cloud.select(some).pixels, cloud.pixels[some]) and 0 < some.sum() < len(cloud)
    with pytest.raises(InvalidMessage, match="LabelledCloud.pixels: 3 rows for"):
        LabelledCloud(cloud.header, cloud.points, cloud.colours, cloud.labels, cloud.instances,
                      cloud.sensor_origin, cloud.free_beam_ends, cloud.pixels[:3])
    with pytest.raises(ValueError, match="need each point's pixel"):
        point_features(cloud.points, cloud.colours, cloud.sensor_origin)
    from harvest.perception.rgbd_cloud import pixel_coordinates
    with pytest.raises(ValueError, match="at most 65536"):
        pixel_coordinates(np.array([0]), 70000, 10)
    corrupt = cloud.pixels.copy()
    corrupt[0] = 65535                                          # a corrupt coordinate: no gigabyte table
    with pytest.raises(ValueError, match="pixels span"):
        point_features(cloud.points, cloud.colours, cloud.sensor_origin, pixels=corrupt)


def test_image_windows_must_be_odd_whole_cells():
    assert PointFeatureConfig(image_windows_cells=[3, 5]).image_windows_cells == (3, 5)    # a card's JSON list
    for bad in ((4,), (0,), (True,), "3"):
        with pytest.raises(ValueError, match="image_windows_cells"):
            PointFeatureConfig(image_windows_cells=bad)
    with pytest.raises(ValueError, match="image_cell_px"):
        PointFeatureConfig(image_cell_px=0)
    assert "image9_r" not in feature_names(PointFeatureConfig(image_windows_cells=()))
