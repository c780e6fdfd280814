"""Clutter of issue 11 (stubs, a stray wire, a box): off by default, placed with its clearances, rendered
with its labels, and the row's hard truth (``hard_distance``, ``unexplained_obstacles``) against brute force."""
import dataclasses
import hashlib

import numpy as np
import pytest

from harvest.core.config_file import build_config
from harvest.mapping.types import CylinderChain
from harvest.perception.colour_segmenter import ColourSegmenter
from harvest.perception.rgbd_cloud import rgbd_to_sensor_cloud
from harvest.perception.types import Label
from harvest.sim.clutter import (
    BoxObstacle,
    ClutterConfig,
    ClutterError,
    RowClutter,
    box_distance,
    chain_distance,
    chain_surface_points,
    fruit_distance,
)
from harvest.sim.crop_row import PRESETS, CropRowConfig, generate_crop_row
from harvest.sim.rgbd_camera import RgbdScene, SimRgbdCamera, platform_camera_pose
from harvest.sim.stereo_camera import SimStereoCamera

# Fingerprints of rows generated before clutter existed (n_fruit=8): clutter off must keep them.
TODAY = {("sweet_pepper", 7): "90b8f49ac3d1938b", ("tomato", 0): "01f6c25d78d7f8ee",
         ("cucumber", 7): "7577065dae63cc42"}


def _fingerprint(row) -> str:
    parts = [s.points for s in row.stems] + [w.points for w in row.wires] + [f.centre for f in row.fruit]
    parts += [np.array([f.width, f.height, f.azimuth, f.stem_instance]) for f in row.fruit]
    parts += [np.concatenate([lf.centre, lf.normal, lf.major, [lf.length, lf.width, lf.stem_instance]])
              for lf in row.leaves]
    h = hashlib.sha256()
    for p in parts:
        h.update(np.round(np.asarray(p, float), 9).tobytes())
    h.update(",".join(c.value for c in row.fruit_colours).encode())
    return h.hexdigest()[:16]


def _row(preset="sweet_pepper", seed=3, **clutter):
    return generate_crop_row(PRESETS[preset](n_fruit=8, clutter=ClutterConfig(**clutter)), np.random.default_rng(seed))


def _same_hard_row(a, b):
    for x, y in zip((*a.stems, *a.wires), (*b.stems, *b.wires), strict=True):
        np.testing.assert_array_equal(x.points, y.points)
        assert (x.label, x.instance, x.radius) == (y.label, y.instance, y.radius)
    for x, y in zip(a.fruit, b.fruit, strict=True):
        np.testing.assert_array_equal(x.centre, y.centre)
        assert (x.width, x.height, x.azimuth, x.stem_instance) == (y.width, y.height, y.azimuth, y.stem_instance)
    for x, y in zip(a.leaves, b.leaves, strict=True):
        np.testing.assert_array_equal(x.centre, y.centre)
        np.testing.assert_array_equal(x.normal, y.normal)
    assert a.fruit_colours == b.fruit_colours and a.x_range == b.x_range


@pytest.mark.parametrize("preset,seed", sorted(TODAY))
def test_clutter_off_is_todays_row_and_on_changes_nothing_else(preset, seed):
    assert CropRowConfig().clutter is None
    off = generate_crop_row(PRESETS[preset](n_fruit=8), np.random.default_rng(seed))
    assert _fingerprint(off) == TODAY[(preset, seed)]
    assert off.clutter == RowClutter() and off.unexplained_obstacles() == ()
    rng = np.random.default_rng(seed)
    on = generate_crop_row(PRESETS[preset](n_fruit=8, clutter=ClutterConfig()), rng)
    _same_hard_row(off, on)
    assert len(on.clutter) == 4
    # The primitives map is the perfect fitter's: the clutter stays out of it.
    m_off, m_on = off.as_obstacle_map(), on.as_obstacle_map()
    assert len(m_on.stems) == len(m_off.stems) and len(m_on.wires) == len(m_off.wires)
    assert len(m_on.fruit) == len(m_off.fruit)
    assert {c.instance for c in m_on.stems} == {s.instance for s in off.stems}
    # A zero-count config draws nothing: same row and same stream afterwards.
    rng_off, rng_zero = np.random.default_rng(seed), np.random.default_rng(seed)
    generate_crop_row(PRESETS[preset](n_fruit=8), rng_off)
    generate_crop_row(PRESETS[preset](n_fruit=8, clutter=ClutterConfig(n_stubs=0, n_wires=0, n_boxes=0)), rng_zero)
    assert rng_off.random() == rng_zero.random()


@pytest.mark.parametrize("preset", sorted(PRESETS))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_clutter_exists_and_keeps_its_clearances(preset, seed):
    row = _row(preset, seed)
    cfg, c = row.config, row.clutter
    assert (len(c.stubs), len(c.wires), len(c.boxes)) == (2, 1, 1)
    hard = (*row.stems, *row.wires)
    instances = [o.instance for _, o in c.named()]
    assert len(set(instances)) == 4 and min(instances) >= len(row.stems)   # no clash with the row's chains
    zlo, zhi = ClutterConfig().z_range_m
    for stub in c.stubs:
        assert stub.label == Label.STEM and stub.radius == cfg.stem_radius_m and len(stub.points) == 2
        axis = stub.points[1] - stub.points[0]
        assert 0.05 - 1e-9 <= np.linalg.norm(axis) <= 0.12 + 1e-9
        assert np.degrees(np.arccos(axis[2] / np.linalg.norm(axis))) <= 20.0 + 1e-9
        assert zlo <= stub.points[:, 2].min() and stub.points[:, 2].max() <= zhi + 1e-9
        assert chain_distance(chain_surface_points(stub), hard).min() >= 0.02 - 1e-9
    for wire in c.wires:
        assert wire.label == Label.WIRE and wire.radius == cfg.wire_radius_m
        length = np.linalg.norm(np.diff(wire.points, axis=0), axis=1).sum()
        assert 0.10 - 1e-9 <= length <= 0.20 + 1e-9
        assert chain_distance(chain_surface_points(wire), hard).min() >= 0.05 - 1e-9   # a stray: no stem near
    for box in c.boxes:
        assert box.label == Label.OTHER
        assert np.all((box.half_extents >= 0.015 - 1e-12) & (box.half_extents <= 0.03 + 1e-12))
        assert zlo <= box.centre[2] - box.half_extents[2] and box.centre[2] + box.half_extents[2] <= zhi + 1e-9
        # In front of the stems: nearer the aisle (−y) than the stem axes at its height.
        stem_y = [np.interp(box.centre[2], s.points[:, 2], s.points[:, 1]) for s in row.stems]
        assert box.centre[1] < max(stem_y)
    named = dict(c.named())
    for name, pts in row.unexplained_obstacles(0.003):
        assert fruit_distance(pts, row.fruit).min() >= 0.01 - 1e-9, name   # fruit stay reachable
        rest = [o for n, o in named.items() if n != name]
        chains = tuple(o for o in rest if isinstance(o, CylinderChain))
        boxes = tuple(o for o in rest if isinstance(o, BoxObstacle))
        assert len(chains) + len(boxes) == 3
        assert np.minimum(chain_distance(pts, chains), box_distance(pts, boxes)).min() >= 0.01 - 1e-9, name


def test_same_seed_same_clutter_other_seed_other_clutter():
    a, b, c = _row(seed=5), _row(seed=5), _row(seed=6)
    for (na, oa), (nb, ob) in zip(a.clutter.named(), b.clutter.named(), strict=True):
        assert na == nb
        np.testing.assert_array_equal(getattr(oa, "points", getattr(oa, "centre", None)),
                                      getattr(ob, "points", getattr(ob, "centre", None)))
    assert not np.allclose(a.clutter.boxes[0].centre, c.clutter.boxes[0].centre)


def _brute_distance(query: np.ndarray, surface: np.ndarray) -> np.ndarray:
    return np.min(np.linalg.norm(query[:, None] - surface[None], axis=2), axis=1)


def test_signed_distances_match_brute_force_on_dense_surface_samples(rng):
    """Twin test of the vectorised distances: outside, the nearest of dense surface samples (within the
    sampling step); inside, negative exactly where an independent inside test says so."""
    chain = CylinderChain(Label.WIRE, 0, np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.02], [0.06, 0.04, 0.05]]), 0.004)
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    rot *= np.sign(np.linalg.det(rot))
    box = BoxObstacle(0, np.array([0.1, -0.05, 0.02]), np.array([0.02, 0.015, 0.025]), rot)
    fruit = generate_crop_row(CropRowConfig(n_fruit=2), np.random.default_rng(0)).fruit
    from harvest.sim.clutter import box_surface_points

    # Fruit cylinder surface: wall rings and two discs.
    f = fruit[0]
    ang = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    zs = np.linspace(-0.5 * f.height, 0.5 * f.height, 120)
    wall = np.stack([f.radius * np.cos(ang)[None].repeat(len(zs), 0), f.radius * np.sin(ang)[None].repeat(len(zs), 0),
                     zs[:, None].repeat(len(ang), 1)], axis=2).reshape(-1, 3)
    rr = np.linspace(0, f.radius, 40)
    disc = np.stack([rr[:, None] * np.cos(ang)[None], rr[:, None] * np.sin(ang)[None], np.zeros((40, len(ang)))],
                    axis=2).reshape(-1, 3)
    fruit_surface = f.centre + np.concatenate([wall, disc + [0, 0, 0.5 * f.height], disc - [0, 0, 0.5 * f.height]])
    cases = [(lambda q: chain_distance(q, (chain,)), chain_surface_points(chain, 0.0005), 0.004, False),
             (lambda q: box_distance(q, (box,)), box_surface_points(box, 0.001), 0.01, True),
             (lambda q: fruit_distance(q, (f,)), fruit_surface, 0.015, True)]
    for dist, surface, spread, convex in cases:
        q = surface[rng.integers(len(surface), size=600)] + rng.normal(0.0, spread, size=(600, 3))
        d = dist(q)
        brute = _brute_distance(q, surface)
        outside = d > 0
        assert outside.sum() > 100 and (~outside).sum() > 100
        np.testing.assert_allclose(d[outside], brute[outside], atol=0.0015)
        if convex:   # the depth below a convex surface (a union's inside is not a plain nearest sample)
            np.testing.assert_allclose(-d[~outside], brute[~outside], atol=0.0015)
    # Independent inside tests.
    local = (centre_q := box.centre + rng.uniform(-0.05, 0.05, (2000, 3))) - box.centre
    inside = np.all(np.abs(local @ rot) < box.half_extents, axis=1)
    assert np.array_equal(box_distance(centre_q, (box,)) < 0, inside)
    q = f.centre + rng.uniform(-0.07, 0.07, (2000, 3))
    inside = (np.linalg.norm(q[:, :2] - f.centre[:2], axis=1) < f.radius) \
        & (np.abs(q[:, 2] - f.centre[2]) < 0.5 * f.height)
    assert np.array_equal(fruit_distance(q, (f,)) < 0, inside)
    q = chain.points[1] + rng.uniform(-0.01, 0.01, (2000, 3))
    a, b = chain.points[:-1], chain.points[1:]
    u = (b - a) / np.linalg.norm(b - a, axis=1)[:, None]
    t = np.einsum("nsk,sk->ns", q[:, None] - a[None], u)
    radial = np.linalg.norm(q[:, None] - a[None] - t[..., None] * u[None], axis=2)
    inside = np.any((radial < chain.radius) & (t > 0) & (t < np.linalg.norm(b - a, axis=1)[None]), axis=1)
    assert inside.sum() > 100 and np.array_equal(chain_distance(q, (chain,)) < 0, inside)


def test_hard_distance_is_zero_on_surfaces_and_grows_away():
    row = _row(seed=4)
    # On every clutter object, stem and fruit surface: 0 (a bent wire's inner joint points lie inside the
    # next segment, so <= 0 there).
    for name, pts in row.unexplained_obstacles():
        d = row.hard_distance(pts)
        assert len(pts) > 50 and np.all(d <= 1e-9) and np.all(d >= -row.config.stem_radius_m), name
        assert np.median(np.abs(d)) < 1e-9, name
    d = row.hard_distance(chain_surface_points(row.stems[0]))   # <= 0 where its wire wraps it
    assert np.all(d <= 1e-9) and np.median(np.abs(d)) < 1e-9
    f = row.fruit[0]
    rim = f.centre + np.array([[f.radius * np.cos(a), f.radius * np.sin(a), 0.0] for a in np.linspace(0, 6, 7)])
    assert np.abs(row.hard_distance(rim)).max() < 1e-9
    # Away from a box face along its normal the distance is the offset (clutter is >= 1 cm from anything).
    box = row.clutter.boxes[0]
    normal = box.rotation[:, 1]
    face = box.centre + box.half_extents[1] * normal
    d = row.hard_distance(face[None] + np.array([0.0, 0.002, 0.005, 0.009])[:, None] * normal[None])
    np.testing.assert_allclose(d, [0.0, 0.002, 0.005, 0.009], atol=1e-9)
    assert row.hard_distance(box.centre[None])[0] == pytest.approx(-box.half_extents.min())
    # Radially out of a stub's mid-point.
    stub = row.clutter.stubs[0]
    mid = stub.points.mean(axis=0)
    axis = (stub.points[1] - stub.points[0]) / np.linalg.norm(stub.points[1] - stub.points[0])
    out = np.cross(axis, [1.0, 0.0, 0.0])
    out /= np.linalg.norm(out)
    d = row.hard_distance(mid + (stub.radius + np.array([0.0, 0.004, 0.008]))[:, None] * out)
    np.testing.assert_allclose(d, [0.0, 0.004, 0.008], atol=1e-9)
    # Without clutter the same points are far from hard truth (the clutter is what made them hard).
    plain = generate_crop_row(CropRowConfig.sweet_pepper(n_fruit=8), np.random.default_rng(4))
    for name, pts in row.unexplained_obstacles():
        assert plain.hard_distance(pts).min() >= 0.01 - 1e-9, name
    assert row.hard_distance(np.zeros((0, 3))).shape == (0,)


def test_render_shows_clutter_with_its_labels_and_what_the_segmenter_makes_of_it():
    row = _row(seed=0)
    scene = RgbdScene(row)
    plain_scene = RgbdScene(generate_crop_row(CropRowConfig(n_fruit=8), np.random.default_rng(0)))
    # The row's own colours are unchanged by clutter; clutter entries sit before the no-hit entry.
    n_row = len(plain_scene.geometry_label) - 1
    np.testing.assert_array_equal(scene.geometry_colour[:n_row], plain_scene.geometry_colour[:n_row])
    assert len(scene.geometry_label) == n_row + 1 + len(row.clutter)
    cam, seg = SimRgbdCamera(), ColourSegmenter()
    for name, obj in row.clutter.named():
        x = float(obj.centre[0]) if isinstance(obj, BoxObstacle) else float(obj.points[:, 0].mean())
        r = cam.render(scene, platform_camera_pose(x), 0, np.random.default_rng(1))
        seen = (r.true_labels == int(obj.label)) & (r.true_instances == obj.instance)
        assert seen.sum() >= 40, name
        sc = rgbd_to_sensor_cloud(r.frame)
        mine = seen.reshape(-1)[sc.pixel_index]
        colour = np.bincount(seg.classify(sc.cloud.colours[mine]), minlength=5) / mine.sum()
        final = np.bincount(seg.segment(sc.cloud).labels[mine], minlength=5) / mine.sum()
        if name.startswith("stub"):
            # Stem-coloured, too short for a stem fit, elongated: OTHER (hard, unexplained), never a soft LEAF.
            assert colour[Label.STEM] > 0.9 and final[Label.OTHER] + final[Label.STEM] > 0.95, (name, final)
        elif name.startswith("wire"):
            # Wire-coloured, but no stem axis within 3 cm: OTHER.
            assert colour[Label.WIRE] > 0.9 and final[Label.OTHER] > 0.9, (name, final)
        else:
            assert colour[Label.OTHER] > 0.95 and final[Label.OTHER] > 0.95, (name, final)
    # The stereo pair shares the scene, so it sees the box as well.
    box = row.clutter.boxes[0]
    st = SimStereoCamera().render(scene, platform_camera_pose(float(box.centre[0])), 0, np.random.default_rng(2))
    assert ((st.true_labels == Label.OTHER) & (st.true_instances == box.instance)).sum() >= 40


def test_config_validation_crowding_and_the_file_loader():
    with pytest.raises(ValueError, match="n_stubs"):
        ClutterConfig(n_stubs=-1)
    with pytest.raises(ValueError, match="stub_height_range_m"):
        ClutterConfig(stub_height_range_m=(0.1, 0.05))
    # A stray wire 50 cm from every stem cannot hang within 16 cm of one.
    with pytest.raises(ClutterError, match="wire 0"):
        _row(wire_stem_clearance_m=0.5, max_attempts=20)
    cfg = build_config(CropRowConfig, {"n_fruit": 4, "clutter": {"n_stubs": 3, "box_rgb": [10, 20, 200]}})
    assert cfg.clutter == ClutterConfig(n_stubs=3, box_rgb=(10, 20, 200))
    assert build_config(CropRowConfig, {"n_fruit": 4}).clutter is None
    assert dataclasses.replace(cfg, clutter=None) == CropRowConfig(n_fruit=4)
