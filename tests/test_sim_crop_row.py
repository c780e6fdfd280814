"""Crop-row presets against the statistics of the papers, and the renderer's truth for leaves."""
import dataclasses

import numpy as np
import pytest

from harvest.mapping.types import FruitSide
from harvest.perception.types import Label
from harvest.sim.crop_row import PRESETS, SIDE_COUNTS, CropRowConfig, FruitColour, generate_crop_row, leaf_outline
from harvest.sim.rgbd_camera import RgbdCameraConfig, RgbdScene, SimRgbdCamera, platform_camera_pose


def _pair_gaps(row):
    xs = np.array([s.points[0, 0] for s in row.stems])
    return xs[1::2] - xs[0::2]


def test_sweet_pepper_is_the_default_and_keeps_every_field():
    assert CropRowConfig.sweet_pepper() == CropRowConfig()
    wide = CropRowConfig.sweet_pepper_wide(n_fruit=7)
    assert wide.spacing_scale == 1.5 and wide.n_fruit == 7
    assert set(PRESETS) == {"sweet_pepper", "sweet_pepper_wide", "tomato", "cucumber"}


@pytest.mark.parametrize("preset,mean_gap", [("sweet_pepper", 0.2), ("sweet_pepper_wide", 0.3)])
def test_stem_spacing_and_plant_spacing_follow_bac_2015(preset, mean_gap):
    row = generate_crop_row(PRESETS[preset](n_fruit=1200, leaves_per_stem=0), np.random.default_rng(1))
    gaps = _pair_gaps(row)                        # two stems per plant (§4)
    scale = row.config.spacing_scale
    # §2.2.1: 165 fruit on 60 stems, 2.75 per stem.
    assert len(row.stems) == 2 * int(np.ceil(1200 / (2 * 2.75)))
    per_stem = np.bincount([f.stem_instance for f in row.fruit], minlength=len(row.stems))
    assert abs(per_stem.mean() - 2.75) < 0.02 and per_stem.max() <= 6
    assert gaps.min() >= 0.1 * scale - 1e-9 and gaps.max() <= 0.3 * scale + 1e-9
    assert abs(gaps.mean() - mean_gap) < 0.01
    centres = 0.5 * (np.array([s.points[0, 0] for s in row.stems])[0::2] + np.array([s.points[0, 0] for s in row.stems])[1::2])
    np.testing.assert_allclose(np.diff(centres), 0.4 * scale, atol=1e-9)


def test_fruit_sides_heights_and_stem_offsets():
    cfg = CropRowConfig(n_fruit=600, leaves_per_stem=0, fruit_min_separation_m=0.0)
    row = generate_crop_row(cfg, np.random.default_rng(2))
    sides = np.bincount([int(f.side) for f in row.fruit], minlength=4)[:4] / len(row.fruit)
    want = np.array([SIDE_COUNTS[s] for s in (FruitSide.FRONT, FruitSide.RIGHT, FruitSide.BACK, FruitSide.LEFT)], float)
    want /= want.sum()
    # Rejection of overlapping fruit perturbs the proportions a little; 600 draws: σ ≈ 2 %.
    assert np.all(np.abs(sides - want) < 0.06), (sides, want)
    z = np.array([f.centre[2] for f in row.fruit])
    assert z.min() >= 0.55 and z.max() <= 1.25 and z.max() - z.min() <= 1.0
    stems = {s.instance: s for s in row.stems}
    for f in row.fruit:
        s = stems[f.stem_instance]
        axis = np.array([np.interp(f.centre[2], s.points[:, 2], s.points[:, k]) for k in (0, 1)])
        gap = np.linalg.norm(f.centre[:2] - axis) - f.radius - s.radius
        assert 2 * cfg.wire_radius_m - 1e-9 <= gap <= 2 * cfg.wire_radius_m + 0.02 + 1e-9


def test_leaves_do_not_change_the_hard_obstacles_and_stay_out_of_fruit():
    a = generate_crop_row(CropRowConfig(n_fruit=8), np.random.default_rng(3))
    b = generate_crop_row(CropRowConfig(n_fruit=8, leaves_per_stem=0), np.random.default_rng(3))
    assert all(np.array_equal(x.centre, y.centre) for x, y in zip(a.fruit, b.fruit))
    assert all(np.array_equal(x.points, y.points) for x, y in zip(a.stems, b.stems))
    assert len(a.leaves) > 0 and b.leaves == ()
    assert a.as_obstacle_map().stems == a.stems    # leaves are soft: not in the obstacle map
    for leaf in a.leaves:
        outline = leaf_outline(leaf, 32)
        for f in a.fruit:
            inside = np.sum(((outline - f.centre) / np.array([f.radius, f.radius, 0.5 * f.height])) ** 2, axis=1)
            assert inside.min() > 1.0


def test_cucumber_and_tomato_presets():
    cu = generate_crop_row(CropRowConfig.cucumber(n_fruit=6), np.random.default_rng(4))
    xs = np.array([s.points[0, 0] for s in cu.stems])
    np.testing.assert_allclose(np.diff(xs), 0.35, atol=1e-9)                # Van Henten 2009 §3
    assert set(cu.fruit_colours) == {FruitColour.GREEN}
    for f in cu.fruit:
        assert f.height > 4 * f.width                                       # long, thin cucumbers
        assert all(abs(leaf.centre[2] - f.centre[2]) >= 0.25 for leaf in cu.leaves)   # de-leafed band
    to = generate_crop_row(CropRowConfig.tomato(n_fruit=6), np.random.default_rng(5))
    assert len(to.stems) == 3 and all(0.05 <= f.width <= 0.07 for f in to.fruit)


def test_fruit_colours_follow_their_weights():
    row = generate_crop_row(CropRowConfig(n_fruit=300, leaves_per_stem=0, fruit_min_separation_m=0.0),
                            np.random.default_rng(6))
    share = np.array([row.fruit_colours.count(c) for c in FruitColour]) / 300
    assert np.all(np.abs(share - np.array(CropRowConfig().fruit_colour_weights)) < 0.08)


def test_renderer_labels_leaves_and_drops_depth_at_edges():
    row = generate_crop_row(CropRowConfig(n_fruit=6), np.random.default_rng(7))
    rs = RgbdScene(row)
    r = SimRgbdCamera().render(rs, platform_camera_pose(0.3), 0, np.random.default_rng(0))
    leaf = r.true_labels == Label.LEAF
    assert leaf.sum() > 500 and set(np.unique(r.true_instances[leaf])) <= {l.instance for l in row.leaves}
    no_drop = SimRgbdCamera(dataclasses.replace(RgbdCameraConfig(), edge_dropout_p=0.0)).render(
        rs, platform_camera_pose(0.3), 0, np.random.default_rng(0))
    assert np.count_nonzero(r.frame.depth > 0) < np.count_nonzero(no_drop.frame.depth > 0)


def test_depth_noise_grows_with_distance():
    """Nguyen 2012: σ_z = 1.2 mm + 1.9 mm·(z − 0.4)²: measured σ at 0.5 m and 1.5 m."""
    row = generate_crop_row(CropRowConfig(n_fruit=4, leaves_per_stem=0), np.random.default_rng(8))
    rs = RgbdScene(row)
    sig = []
    for y in (0.65 - 0.5, 0.65 - 1.5):
        r = SimRgbdCamera().render(rs, platform_camera_pose(0.1, y=y), 0, np.random.default_rng(1))
        ok = r.frame.depth > 0
        sig.append(np.std(r.frame.depth[ok] - r.true_depth[ok]))
    assert 0.0008 < sig[0] < 0.0025 and 0.0025 < sig[1] < 0.0055 and sig[1] > 2 * sig[0]


def test_what_if_statistics_flush_heights_and_stem_depth():
    """Flush-set fruit sit near their stem's flush height; shifted stems leave the straight line."""
    rng = np.random.default_rng(5)
    base = generate_crop_row(CropRowConfig(n_fruit=60), np.random.default_rng(5))
    flush = generate_crop_row(CropRowConfig(n_fruit=60, fruit_cluster_sd_m=0.04), rng)
    def spread(row):
        by_stem = {}
        for f in row.fruit:
            by_stem.setdefault(f.stem_instance, []).append(f.centre[2])
        return np.median([np.ptp(z) for z in by_stem.values() if len(z) > 1])
    assert spread(flush) < 0.5 * spread(base)
    deep = generate_crop_row(CropRowConfig(n_fruit=60, stem_depth_offset_max_m=0.05), np.random.default_rng(5))
    y0 = np.array([s.points[0, 1] for s in deep.stems]) - deep.config.row_y_m
    assert np.all(np.abs(y0) <= 0.05 + 1e-12) and np.std(y0) > 0.01
    assert np.ptp([s.points[0, 1] for s in base.stems]) == 0.0


@pytest.mark.parametrize("bad", [{"fruit_cluster_sd_m": -0.1}, {"fruit_z_range_m": (1.2, 0.6)}, {"plant_spacing_m": 0.0}])
def test_crop_row_config_refuses_bad_values(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        CropRowConfig(**bad)
