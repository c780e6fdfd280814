"""Issue 14, item 1: the randomised sensor domain (camera and row knobs), off by default, bit for bit."""
import hashlib
from dataclasses import replace

import cv2
import numpy as np
import pytest

from harvest.core.config_file import ConfigError, build_config
from harvest.experiments.study_azimuth_config import AzimuthStudyConfig
from harvest.perception.types import Label
from harvest.sim.background import BackgroundConfig
from harvest.sim.clutter import ClutterConfig
from harvest.sim.crop_row import CropRowConfig, FruitColour, generate_crop_row
from harvest.sim.rgbd_camera import (
    Lighting,
    RgbdCameraConfig,
    RgbdScene,
    SimRgbdCamera,
    cast_view,
    look_at_pose,
    platform_camera_pose,
    shade,
)
from harvest.sim.sensor_domain import randomised_domain, randomised_row
from harvest.sim.stereo_camera import SimStereoCamera, StereoCameraConfig


def _sha(a) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


# Recorded before issue 14's knobs existed: sweet-pepper row of 6 fruit from seed 3, the platform camera at
# x = 0.3, frame generator seed 5 (RGB-D and stereo each from a fresh generator).
PIN_ROW = {"stems": "2587884ee062ce8183b355f1289f428f650894fe0cacae66341dbf2c58737a8a",
           "fruit": "1fae18a482be363aa550d0219ba003d4b9c18db42d6a6386553400f797a50011",
           "leaf_centres": "235a92a5bbf1a49302d64d5d0b544b9521e24ca3b993acf440e348a96b7ef020",
           "scene_colour": "aa6e5bd88f013e49fa766610adb8dfb16bc155f242c69abff05994ada615a2ac"}
# The leaf normals by a checksum (Σ value × its 1-based place), not a hash: they are divided by their norm,
# whose last bit a numpy upgrade changed (2.4, 2026-12-25) while every draw and every render stayed the same.
PIN_LEAF_NORMALS_CHECKSUM = 497.9027736992485
PIN_RGBD = {"colour_sum": 25616619.0, "depth_sum": 28510.982378423214,
            "colour": "2eb03a48ff261dcc4ebbd1e0228e01634d1b2e7d425bbb496ff88fca65b37b6a",
            "depth": "b45fb21daacea0a48fb3ac39dc737534c95eead8fb4f8148a9d8c5dbf033b149",
            "labels": "3a99e8c571eb3ed033e20710a952404ab7cdd26329c9d2e0ce41daf20722823a",
            "instances": "463501fd23d687826540b27262106b62c1cf04f78a84a48bc42318abf0cce2ff",
            "true_depth": "fda6a499ef536a35b432861ad24ae54ee11b8711ae722eb5a46505b0707ee9fc"}
PIN_STEREO = {"left_sum": 25795557.0, "true_depth_sum": 29460.232905507088,
              "left": "2b6fda656ad043e285dca525d72cf0caeca6fec6d9a6930743fe01a618028c9c",
              "right": "04144023a6bcc218fd164143d20c3ea1c340276438e40b2e6023452a5823ef29"}
# The same row with clutter on (issue 11): the scene's colours and the RGB-D frame.
PIN_CLUTTER = {"scene_colour": "6a49a3a87ae889bc1856e53994f76cd26380d7a09b7e3071999a7c3e06ae2763",
               "colour": "3c6293dd3585a2094e05dbac2a1fef19d337bd14d40d7f02cc26bc3f56b7d9ef",
               "depth": "36b63f9653255b9e7ddec31596599a0b28ff9e138c303764a3f557b777c73dd7"}

POSE = platform_camera_pose(0.3)


@pytest.fixture(scope="module")
def default_row():
    row = generate_crop_row(CropRowConfig(n_fruit=6), np.random.default_rng(3))
    return row, RgbdScene(row)


@pytest.fixture(scope="module")
def domain_row():
    """The same row in the randomised domain (all row knobs on)."""
    row = generate_crop_row(CropRowConfig.randomised(CropRowConfig(n_fruit=6)), np.random.default_rng(3))
    return row, RgbdScene(row)


# ---------------------------------------------------------------- defaults unchanged, bit for bit

def test_default_row_is_bit_identical(default_row):
    row, scene = default_row
    assert _sha(np.concatenate([s.points for s in row.stems])) == PIN_ROW["stems"]
    assert _sha(np.array([f.centre for f in row.fruit])) == PIN_ROW["fruit"]
    assert _sha(np.array([leaf.centre for leaf in row.leaves])) == PIN_ROW["leaf_centres"]
    normals = np.array([leaf.normal for leaf in row.leaves])
    places = np.arange(1, normals.size + 1, dtype=np.float64).reshape(normals.shape)
    assert float((normals * places).sum()) == pytest.approx(PIN_LEAF_NORMALS_CHECKSUM, rel=1e-12, abs=0)
    assert _sha(scene.geometry_colour) == PIN_ROW["scene_colour"]
    assert row.fruit_ripeness == () and len(row.background) == 0 and row.n_occluding_leaves == 0
    assert not scene.geometry_background.any()


def test_default_rgbd_and_stereo_renders_are_bit_identical(default_row):
    _, scene = default_row
    r = SimRgbdCamera().render(scene, POSE, 0, np.random.default_rng(5))
    assert float(r.frame.colour.sum(dtype=np.float64)) == PIN_RGBD["colour_sum"]
    assert float(r.frame.depth.sum(dtype=np.float64)) == PIN_RGBD["depth_sum"]
    assert _sha(r.frame.colour) == PIN_RGBD["colour"] and _sha(r.frame.depth) == PIN_RGBD["depth"]
    assert _sha(r.true_labels) == PIN_RGBD["labels"] and _sha(r.true_instances) == PIN_RGBD["instances"]
    assert _sha(r.true_depth) == PIN_RGBD["true_depth"]
    assert r.true_background.shape == r.true_labels.shape and not r.true_background.any()
    s = SimStereoCamera().render(scene, POSE, 0, np.random.default_rng(5))
    assert float(s.frame.left.sum(dtype=np.float64)) == PIN_STEREO["left_sum"]
    assert float(s.true_depth.sum(dtype=np.float64)) == PIN_STEREO["true_depth_sum"]
    assert _sha(s.frame.left) == PIN_STEREO["left"] and _sha(s.frame.right) == PIN_STEREO["right"]
    assert _sha(s.true_labels) == PIN_RGBD["labels"] and not s.true_background.any()


def test_default_clutter_row_render_is_bit_identical():
    row = generate_crop_row(CropRowConfig(n_fruit=6, clutter=ClutterConfig()), np.random.default_rng(3))
    scene = RgbdScene(row)
    assert _sha(scene.geometry_colour) == PIN_CLUTTER["scene_colour"]
    r = SimRgbdCamera().render(scene, POSE, 0, np.random.default_rng(5))
    assert _sha(r.frame.colour) == PIN_CLUTTER["colour"] and _sha(r.frame.depth) == PIN_CLUTTER["depth"]


def test_row_knobs_never_move_the_row(default_row, domain_row):
    (row, scene), (dom, dscene) = default_row, domain_row
    for a, b in ((row.stems, dom.stems), (row.wires, dom.wires)):
        assert all(np.array_equal(x.points, y.points) for x, y in zip(a, b, strict=True))
    assert all(np.array_equal(x.centre, y.centre) for x, y in zip(row.fruit, dom.fruit, strict=True))
    assert dom.fruit_colours == row.fruit_colours
    n = len(row.leaves)
    assert all(np.array_equal(x.centre, y.centre) and x.instance == y.instance for x, y in zip(row.leaves, dom.leaves))
    assert dom.n_occluding_leaves == len(dom.leaves) - n
    # The row's tints too: the extra leaves and the background are tinted from streams of their own.
    k = len(row.stems) + len(row.wires) + len(row.fruit) + n
    np.testing.assert_array_equal(dscene.geometry_tint[:k], scene.geometry_tint[:k])
    np.testing.assert_array_equal(dscene.geometry_label[:k], scene.geometry_label[:k])
    # The background is not an obstacle of the row.
    a, b = row.as_obstacle_map(), dom.as_obstacle_map()
    assert (len(a.stems), len(a.wires), len(a.fruit)) == (len(b.stems), len(b.wires), len(b.fruit))
    pts = np.array([[p.centre_xy[0], p.centre_xy[1], 1.0] for p in dom.background.posts])
    np.testing.assert_array_equal(dom.hard_distance(pts), row.hard_distance(pts))


# ---------------------------------------------------------------- camera knobs

def _frames(scene, config, seeds, pose=POSE):
    cam = SimRgbdCamera(config)
    return [cam.render(scene, pose, 0, np.random.default_rng(s)) for s in seeds]


def test_exposure_and_white_balance_ranges_spread_brightness_and_channel_ratios(default_row):
    _, scene = default_row
    small = RgbdCameraConfig(width=160, height=120, fx=115.0, fy=115.0)
    wide = replace(small, light_gain_range=(0.3, 1.7), light_balance_sigma=0.15)
    stats = {}
    for name, cfg in (("default", small), ("wide", wide)):
        frames = _frames(scene, cfg, range(8))
        on = frames[0].true_labels != Label.OTHER
        rgb = np.array([f.frame.colour[on].astype(float).mean(axis=0) for f in frames])
        stats[name] = (rgb.mean(axis=1).std(), (rgb[:, 0] / rgb[:, 1]).std())
    assert stats["wide"][0] > 2.0 * stats["default"][0]
    assert stats["wide"][1] > 2.0 * stats["default"][1]


def test_noise_sigma_max_draws_a_per_frame_noise_level(default_row):
    _, scene = default_row
    cfg = RgbdCameraConfig(width=160, height=120, fx=115.0, fy=115.0, colour_noise_sigma=2.0,
                           colour_noise_sigma_max=12.0)
    hits = cast_view(scene, np.array([[115.0, 0, 79.5], [0, 115.0, 59.5], [0, 0, 1]]), POSE, 160, 120)
    sigmas = []
    for seed in range(6):
        light = Lighting.draw(cfg, POSE, np.random.default_rng(seed))
        assert 2.0 <= light.noise_sigma <= 12.0
        a = shade(scene, hits, light, cfg, np.random.default_rng(100)).astype(float)
        b = shade(scene, hits, light, cfg, np.random.default_rng(101)).astype(float)
        measured = (a - b)[hits.valid].std() / np.sqrt(2)
        assert measured == pytest.approx(light.noise_sigma, rel=0.15)
        sigmas.append(light.noise_sigma)
    assert np.ptp(sigmas) > 3.0
    assert Lighting.draw(RgbdCameraConfig(), POSE, np.random.default_rng(0)).noise_sigma is None


def _glare_on_fruit(render) -> int:
    hsv = cv2.cvtColor(render.frame.colour, cv2.COLOR_RGB2HSV)
    return int(np.count_nonzero((render.true_labels == Label.FRUIT) & (hsv[..., 1] < 60) & (hsv[..., 2] > 200)))


def test_specular_highlights_give_bright_unsaturated_fruit_pixels(default_row):
    _, scene = default_row
    seeds = range(3)
    without = _frames(scene, RgbdCameraConfig(), seeds)
    with_ = _frames(scene, RgbdCameraConfig(specular_strength_max=0.8), seeds)
    assert sum(_glare_on_fruit(r) for r in without) == 0
    assert sum(_glare_on_fruit(r) for r in with_) > 0
    # Highlights only add light, on the same draws otherwise.
    for a, b in zip(without, with_):
        assert np.array_equal(a.frame.depth, b.frame.depth)


def test_cast_shadows_darken_some_lit_pixels_and_never_brighten(default_row):
    _, scene = default_row
    base = RgbdCameraConfig(light_direction_sigma=0.8, light_above_horizon=True)
    a = _frames(scene, base, [7])[0].frame.colour.astype(int)
    b = _frames(scene, replace(base, cast_shadows=True), [7])[0].frame.colour.astype(int)
    assert np.all(b <= a)
    assert np.count_nonzero((a - b).sum(axis=-1) > 30) > 500
    # Stereo: both views share the light, so the shadow of one surface point agrees in both images.
    s = SimStereoCamera(StereoCameraConfig(cast_shadows=True)).render(scene, POSE, 0, np.random.default_rng(7))
    assert s.frame.left.shape == s.frame.right.shape


def test_randomised_camera_presets_are_seeded():
    row_cfg, rgbd_cfg, stereo_cfg = randomised_domain("sweet_pepper", n_fruit=6)
    assert rgbd_cfg.light_gain_range == (0.3, 1.7) and rgbd_cfg.light_balance_sigma == 0.15
    assert (rgbd_cfg.width, rgbd_cfg.fx) == (RgbdCameraConfig().width, RgbdCameraConfig().fx)
    assert stereo_cfg.colour_noise_sigma_max == 12.0 and stereo_cfg.baseline_m == StereoCameraConfig().baseline_m
    scene = RgbdScene(generate_crop_row(row_cfg, np.random.default_rng(3)))
    cam, st = SimRgbdCamera(rgbd_cfg), SimStereoCamera(stereo_cfg)
    a, b, c = (cam.render(scene, POSE, 0, np.random.default_rng(s)) for s in (1, 1, 2))
    assert np.array_equal(a.frame.colour, b.frame.colour) and np.array_equal(a.frame.depth, b.frame.depth)
    assert not np.array_equal(a.frame.colour, c.frame.colour)
    x, y = (st.render(scene, POSE, 0, np.random.default_rng(s)) for s in (1, 2))
    assert not np.array_equal(x.frame.left, y.frame.left)
    assert np.array_equal(x.frame.left, st.render(scene, POSE, 0, np.random.default_rng(1)).frame.left)
    np.testing.assert_array_equal(x.true_background, a.true_background)
    with pytest.raises(ValueError, match="specular_shininess"):
        RgbdCameraConfig(specular_shininess=0.0)
    with pytest.raises(ValueError, match="StereoCameraConfig.colour_noise_sigma_max"):
        StereoCameraConfig(colour_noise_sigma_max=-1.0)


# ---------------------------------------------------------------- row knobs

def test_partly_ripe_fruit_are_green_on_one_side_and_ripe_on_the_other():
    row = generate_crop_row(CropRowConfig(n_fruit=6, partly_ripe_fraction=1.0), np.random.default_rng(3))
    assert len(row.fruit_ripeness) == len(row.fruit)
    for colour, ripeness in zip(row.fruit_colours, row.fruit_ripeness):
        assert (ripeness is not None) == (colour in (FruitColour.RED, FruitColour.YELLOW))
    scene = RgbdScene(row)
    cfg = RgbdCameraConfig(texture_amplitude=0.0)
    mixed = 0
    for f, colour, ripeness in zip(row.fruit, row.fruit_colours, row.fruit_ripeness):
        if colour != FruitColour.RED:
            continue
        # Look at the fruit across its ripeness direction, from the aisle side, 0.4 m away.
        d = ripeness.direction
        view = np.cross(d, [0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        view = view / np.linalg.norm(view) * (1.0 if view[1] > 0 else -1.0)
        pose = look_at_pose(f.centre - 0.4 * view, f.centre)
        r = SimRgbdCamera(cfg).render(scene, pose, 0, np.random.default_rng(0))
        hue = cv2.cvtColor(r.frame.colour, cv2.COLOR_RGB2HSV)[..., 0]
        mine = (r.true_labels == Label.FRUIT) & (r.true_instances == f.instance)
        red = np.count_nonzero(mine & ((hue < 8) | (hue > 172)))
        green = np.count_nonzero(mine & (hue > 35) & (hue < 85))
        mixed += red > 50 and green > 50
    assert mixed >= 1


def test_occluding_leaves_hang_in_front_of_fruit_and_hide_part_of_them(default_row):
    row, scene = default_row
    occ = generate_crop_row(CropRowConfig(n_fruit=6, occluding_leaves_per_fruit=1.0), np.random.default_rng(3))
    extra = occ.leaves[len(row.leaves):]
    assert len(extra) == occ.n_occluding_leaves >= 3
    assert [leaf.instance for leaf in occ.leaves] == list(range(len(occ.leaves)))
    fruit_y = {f.stem_instance: [] for f in occ.fruit}
    for f in occ.fruit:
        fruit_y[f.stem_instance].append(f)
    for leaf in extra:
        # Each lies on the aisle side of a fruit of its stem, within that fruit's outline seen from the aisle.
        near = [f for f in fruit_y[leaf.stem_instance]
                if abs(leaf.centre[0] - f.centre[0]) < f.radius + leaf.length
                and abs(leaf.centre[2] - f.centre[2]) < 0.5 * f.height + leaf.length]
        assert any(leaf.centre[1] < f.centre[1] - f.radius for f in near)
    oscene = RgbdScene(occ)
    x = float(np.mean(row.x_range))
    visible = []
    for sc in (scene, oscene):
        r = SimRgbdCamera().render(sc, platform_camera_pose(x), 0, np.random.default_rng(0))
        visible.append(np.count_nonzero(r.true_labels == Label.FRUIT))
    assert visible[1] < 0.9 * visible[0]


@pytest.mark.parametrize("floor", [False, True])
def test_background_gives_depth_returns_far_behind_the_row_with_background_truth(floor):
    cfg = CropRowConfig(n_fruit=6, background=BackgroundConfig(floor=floor))
    row = generate_crop_row(cfg, np.random.default_rng(3))
    bg = row.background
    assert bg.stems and bg.fruit and bg.leaves and 2 <= len(bg.pipes) <= 4 and bg.posts
    assert (bg.floor is not None) == floor
    assert FruitColour.RED in bg.fruit_colours
    row_y = cfg.row_y_m
    assert all(1.2 <= s.points[0, 1] - row_y <= 2.0 + cfg.stem_lean_max_m for s in bg.stems)
    assert all(1.0 <= p.start[1] - row_y <= 2.0 for p in bg.pipes)
    assert all(1.0 <= p.centre_xy[1] - row_y <= 2.0 for p in bg.posts)
    scene = RgbdScene(row)
    x = float(np.mean(row.x_range))
    r = SimRgbdCamera().render(scene, platform_camera_pose(x), 0, np.random.default_rng(0))
    back = r.true_background
    assert np.count_nonzero(back) > 5000
    assert np.all(r.true_labels[back] == Label.OTHER) and np.all(r.true_instances[back] == -1)
    returns = back & (r.frame.depth > 0)
    assert np.count_nonzero(returns) > 0.5 * np.count_nonzero(back & (r.true_depth <= 3.0))
    if not floor:
        assert r.true_depth[back].min() >= 1.8
    else:   # the floor comes nearer at the bottom of the image (0.9 m below the camera)
        assert np.median(r.true_depth[back]) >= 1.8
    # Without the background the same pixels see the dark void, with no return.
    plain = RgbdScene(generate_crop_row(CropRowConfig(n_fruit=6), np.random.default_rng(3)))
    p = SimRgbdCamera().render(plain, platform_camera_pose(x), 0, np.random.default_rng(0))
    assert np.all(p.true_depth[back] == 0)


@pytest.mark.parametrize("preset", ["sweet_pepper", "tomato", "cucumber"])
def test_randomised_domain_builds_and_renders_every_preset(preset):
    row_cfg, rgbd_cfg, stereo_cfg = randomised_domain(preset, n_fruit=6)
    assert row_cfg == randomised_row(getattr(CropRowConfig, preset)(n_fruit=6))
    assert row_cfg.partly_ripe_fraction == 0.3 and row_cfg.background == BackgroundConfig()
    row = generate_crop_row(row_cfg, np.random.default_rng(1))
    scene = RgbdScene(row)
    pose = platform_camera_pose(float(np.mean(row.x_range)))
    r = SimRgbdCamera(rgbd_cfg).render(scene, pose, 0, np.random.default_rng(2))
    s = SimStereoCamera(stereo_cfg).render(scene, pose, 0, np.random.default_rng(2))
    for truth in (r.true_background, s.true_background):
        assert truth.any() and (~truth & (r.true_labels != Label.OTHER)).any()
    assert (r.frame.depth[r.true_background] > 1.5).any()
    with pytest.raises(ValueError, match="unknown preset"):
        randomised_domain("banana")


def test_config_values_are_checked_and_the_background_loads_from_a_config_file():
    with pytest.raises(ValueError, match="BackgroundConfig.pipe_radius_m"):
        BackgroundConfig(pipe_radius_m=0.0)
    with pytest.raises(ValueError, match="BackgroundConfig.second_row_offset_range_m"):
        BackgroundConfig(second_row_offset_range_m=(2.0, 1.0))
    with pytest.raises(ValueError, match="CropRowConfig.partly_ripe_fraction"):
        CropRowConfig(partly_ripe_fraction=1.5)
    with pytest.raises(ValueError, match="CropRowConfig.occluding_leaves_per_fruit"):
        CropRowConfig(occluding_leaves_per_fruit=-1.0)
    cfg = build_config(AzimuthStudyConfig, {"row": {"background": {"second_row_offset_range_m": [1.5, 2.0]},
                                                    "partly_ripe_fraction": 0.3}})
    assert cfg.row.background == BackgroundConfig(second_row_offset_range_m=(1.5, 2.0))
    assert cfg.row.partly_ripe_fraction == 0.3
    assert build_config(AzimuthStudyConfig, {"row": {"background": {}}}).row.background == BackgroundConfig()
    with pytest.raises(ConfigError, match=r"unknown key 'row\.background\.second_row_offset'"):
        build_config(AzimuthStudyConfig, {"row": {"background": {"second_row_offset": [1.5, 2.0]}}})
