"""Fused fruit primitives (issue #11): association over views, fragment rejection, confidence, and the metrics."""
import numpy as np
import pytest

from harvest.core.header import InvalidMessage
from harvest.experiments.fruit_truth import fruit_metrics, match_fruit, measure_row, pool_metrics, view_positions
from harvest.mapping.fruit_fusion import FruitFusionConfig, FruitRejection, fuse_fruit, mapped_fruit
from harvest.mapping.obstacle_map_builder import ObstacleMapBuilder
from harvest.mapping.primitive_fitting import PrimitiveFitConfig, fit_spheroid
from harvest.mapping.types import CylinderChain, FruitPrimitive, FruitSide
from harvest.perception.colour_segmenter import ColourSegmenter
from harvest.perception.rgbd_cloud import rgbd_to_cloud
from harvest.perception.types import Label
from harvest.sim.crop_row import CropRowConfig, generate_crop_row
from harvest.sim.rgbd_camera import RgbdScene, SimRgbdCamera, platform_camera_pose

FIT = PrimitiveFitConfig()
EPS = 0.012
CENTRE = np.array([0.0, 0.65, 0.9])
STEM = CylinderChain(Label.STEM, 0, np.array([[0.0, 0.72, 0.0], [0.0, 0.72, 2.0]]), 0.009)


def spheroid_view(rng, origin, centre=CENTRE, r=0.04, b=0.05, n=6000, noise=0.001):
    """Surface points of a vertical spheroid facing ``origin`` (what one camera sees), with depth-like noise."""
    u = rng.uniform(0, 2 * np.pi, n)
    w = rng.uniform(-1, 1, n)
    s = np.sqrt(1 - w**2)
    p = centre + np.column_stack([r * s * np.cos(u), r * s * np.sin(u), b * w])
    normal = np.column_stack([s * np.cos(u) / r, s * np.sin(u) / r, w / b])
    facing = np.sum(normal * (origin - p), axis=1) > 0.25 * np.linalg.norm(normal, axis=1) * np.linalg.norm(
        origin - p, axis=1)
    p = p[facing]
    ray = (p - origin) / np.linalg.norm(p - origin, axis=1)[:, None]
    return p + ray * rng.normal(0, noise, (len(p), 1))


def flat_patch(rng, centre, n=1500, size=0.08, noise=0.001):
    """A flat leaf blade facing the aisle (normal −y)."""
    p = centre + np.column_stack([rng.uniform(-size / 2, size / 2, n), np.zeros(n),
                                  rng.uniform(-size / 4, size / 4, n)])
    p[:, 1] += rng.normal(0, noise, n)
    return p


def view(points_by_label, origin):
    pts = np.concatenate([p for p, _ in points_by_label])
    lab = np.concatenate([np.full(len(p), int(label), np.uint8) for p, label in points_by_label])
    return pts, lab, np.asarray(origin, float)


def origins(k):
    return [np.array([x, -0.25, 0.9]) for x in np.linspace(-0.4, 0.4, k)]


# --------------------------------------------------------------------------- fusion on synthetic views

def test_one_fruit_seen_from_several_views_is_one_map_fruit(rng):
    views = [view([(spheroid_view(rng, o), Label.FRUIT)], o) for o in origins(5)]
    clusters = fuse_fruit(views, [STEM], FIT, EPS)
    fruit = mapped_fruit(clusters)
    assert len(fruit) == 1
    f = fruit[0]
    assert f.views == 5
    assert np.linalg.norm(f.centre - CENTRE) < 0.002
    assert abs(f.width - 0.08) < 0.004 and abs(f.height - 0.10) < 0.006
    assert f.side == FruitSide.FRONT and f.stem_instance == 0
    # Axis gap 0.07 m − fruit radius 0.04 − stem collision radius 0.009.
    assert abs(f.stem_offset_m - 0.021) < 0.003


def test_confidence_rises_with_views(rng):
    all_views = [view([(spheroid_view(rng, o), Label.FRUIT)], o) for o in origins(4)]
    conf = []
    for k in (1, 2, 3):
        fruit = mapped_fruit(fuse_fruit(all_views[:k], [STEM], FIT, EPS))
        assert len(fruit) == 1 and fruit[0].views == k
        conf.append(fruit[0].confidence)
    assert conf[0] < conf[1] < conf[2] <= 1.0
    assert conf[0] > 0.0


def test_a_leaf_taken_for_fruit_in_one_view_is_never_a_fruit(rng):
    """The other views see the same surface as leaf: the cluster is rejected with its reason."""
    leaf_centre = CENTRE + np.array([0.2, 0.0, 0.0])
    views = []
    for k, o in enumerate(origins(3)):
        leaf = flat_patch(rng, leaf_centre)
        views.append(view([(spheroid_view(rng, o), Label.FRUIT), (leaf, Label.FRUIT if k == 0 else Label.LEAF)], o))
    clusters = fuse_fruit(views, [STEM], FIT, EPS)
    fruit = mapped_fruit(clusters)
    assert len(fruit) == 1 and np.linalg.norm(fruit[0].centre - CENTRE) < 0.003
    leaf = [c for c in clusters if np.linalg.norm(c.points.mean(axis=0) - leaf_centre) < 0.03]
    assert len(leaf) == 1 and leaf[0].rejection in (FruitRejection.TOO_FEW_VIEWS, FruitRejection.CONTRADICTED)
    assert leaf[0].contradicting == 2


def test_a_flat_patch_labelled_fruit_in_every_view_is_not_round(rng):
    views = [view([(flat_patch(rng, CENTRE), Label.FRUIT)], o) for o in origins(3)]
    clusters = fuse_fruit(views, [STEM], FIT, EPS)
    assert mapped_fruit(clusters) == ()
    assert [c.rejection for c in clusters] == [FruitRejection.NOT_ROUND]


def test_small_specks_and_implausible_sizes_are_rejected(rng):
    speck = CENTRE + rng.normal(0, 0.002, (25, 3))   # 75 fused points, but fewer than view_min_points per view
    sliver = CENTRE + np.array([0.3, 0, 0]) + np.column_stack([rng.normal(0, 0.001, (400, 2)),
                                                              rng.uniform(-0.05, 0.05, 400)])   # 2 mm wide
    views = [view([(speck, Label.FRUIT), (sliver, Label.FRUIT)], o) for o in origins(3)]
    clusters = fuse_fruit(views, [STEM], FIT, EPS)
    assert mapped_fruit(clusters) == ()
    reasons = sorted(c.rejection.value for c in clusters)
    assert reasons == [FruitRejection.IMPLAUSIBLE_SIZE.value, FruitRejection.TOO_FEW_VIEWS.value], reasons
    # Fewer points than fruit_min_points in all: not even a cluster.
    tiny = [view([(speck, Label.FRUIT)], origins(1)[0])]
    assert fuse_fruit(tiny, [STEM], FIT, EPS) == []


def test_a_fruit_split_in_two_clusters_is_merged_into_one(rng):
    """An occluding stem cuts the visible surface in two pieces: they overlap one cylinder, so one fruit."""
    views = []
    for o in origins(3):
        p = spheroid_view(rng, o)
        views.append(view([(p[np.abs(p[:, 0] - CENTRE[0]) > 0.008], Label.FRUIT)], o))
    clusters = fuse_fruit(views, [STEM], FIT, EPS)
    assert sum(c.rejection == FruitRejection.MERGED for c in clusters) == 1
    fruit = mapped_fruit(clusters)
    assert len(fruit) == 1 and np.linalg.norm(fruit[0].centre - CENTRE) < 0.004


def test_spheroid_fit_recovers_a_half_seen_fruit(rng):
    pts = spheroid_view(rng, np.array([0.0, -0.25, 0.9]), r=0.045, b=0.055)
    centre, r, b = fit_spheroid(pts)
    assert np.linalg.norm(centre - CENTRE) < 0.0015 and abs(r - 0.045) < 0.0015 and abs(b - 0.055) < 0.002


def test_new_fields_default_and_validate():
    f = FruitPrimitive(0, CENTRE.copy(), 0.08, 0.1, 0.0, FruitSide.FRONT, 0)
    assert (f.stem_offset_m, f.confidence, f.views) == (-1.0, 1.0, 0)
    with pytest.raises(InvalidMessage, match="confidence"):
        FruitPrimitive(0, CENTRE.copy(), 0.08, 0.1, 0.0, FruitSide.FRONT, 0, 0.0, 1.5)
    with pytest.raises(InvalidMessage, match="stem_offset_m"):
        FruitPrimitive(0, CENTRE.copy(), 0.08, 0.1, 0.0, FruitSide.FRONT, 0, -0.5)
    with pytest.raises(InvalidMessage, match="views"):
        FruitPrimitive(0, CENTRE.copy(), 0.08, 0.1, 0.0, FruitSide.FRONT, 0, 0.0, 0.5, -1)


# --------------------------------------------------------------------------- rendered row against truth

@pytest.fixture(scope="module")
def rendered():
    row = generate_crop_row(CropRowConfig(n_fruit=4), np.random.default_rng(3))
    scene, cam, seg = RgbdScene(row), SimRgbdCamera(), ColourSegmenter()
    rng = np.random.default_rng(11)
    clouds = [seg.segment(rgbd_to_cloud(cam.render(scene, platform_camera_pose(float(x)), i, rng).frame))
              for i, x in enumerate(view_positions(row.x_range, 5))]
    return row, clouds


def build(clouds):
    b = ObstacleMapBuilder()
    for c in clouds:
        b.insert(c)
    return b.build(0), b


def test_fused_fruit_against_truth(rendered):
    row, clouds = rendered
    omap, builder = build(clouds)
    m = fruit_metrics(omap.fruit, row.fruit, omap.stems, row.stems)
    assert len(omap.fruit) == len(row.fruit) and m["fp"] == 0 and m["fn"] == 0
    assert m["fruit_centre_error_m"]["max"] < 0.004
    assert m["fruit_side_accuracy"] == 1.0
    assert m["fruit_stem_offset_error_m"]["p95"] < 0.005
    for f in omap.fruit:
        assert f.views >= 3 and 0.5 < f.confidence <= 1.0 and f.stem_offset_m >= 0
    # Every rejected cluster is far from any true fruit: rejection never cost a real fruit.
    for c in builder.fruit_clusters:
        if c.rejection not in (None, FruitRejection.MERGED):
            assert min(np.linalg.norm(c.points.mean(axis=0) - t.centre) for t in row.fruit) > 0.03


def test_more_views_raise_the_rendered_fruit_confidence(rendered):
    row, clouds = rendered
    one, _ = build(clouds[2:3])
    all_, _ = build(clouds)
    assert len(one.fruit) >= 2   # the middle view alone sees most fruit
    for truth in row.fruit:
        c1 = [f.confidence for f in one.fruit if np.linalg.norm(f.centre - truth.centre) < 0.02]
        c5 = [f.confidence for f in all_.fruit if np.linalg.norm(f.centre - truth.centre) < 0.02]
        assert len(c5) == 1
        if c1:
            assert c5[0] > c1[0]


def test_measure_row_runs_the_bench_loop():
    out = measure_row(3, views=3)
    assert out["seed"] == 3 and out["n_visible"] >= 1
    pooled = pool_metrics([out, out])
    assert pooled["tp"] == 2 * out["tp"] and pooled["fruit_precision"] == out["fruit_precision"]


# --------------------------------------------------------------------------- metrics

def fp_(x, side=FruitSide.FRONT, width=0.08, instance=0):
    return FruitPrimitive(instance, np.array([x, 0.6, 0.9]), width, 0.1, 0.0, side, 0)


def test_a_duplicate_on_one_true_fruit_is_a_false_positive():
    truth = [fp_(0.0, instance=0), fp_(0.3, instance=1)]
    mapped = [fp_(0.001), fp_(0.004), fp_(0.301)]
    m = fruit_metrics(mapped, truth)
    assert (m["tp"], m["fp"], m["fn"]) == (2, 1, 0)
    assert m["fruit_precision"] == pytest.approx(2 / 3) and m["fruit_recall"] == 1.0
    assert m["fruit_centre_error_m"]["median"] == pytest.approx(0.001)   # the nearer of the two is matched


def test_matching_is_gated_and_one_to_one():
    truth = [fp_(0.0, width=0.08)]
    assert fruit_metrics([fp_(0.041)], truth)["tp"] == 0                   # beyond half the true width
    assert fruit_metrics([fp_(0.039)], truth)["tp"] == 1
    # Greedy would give the first map fruit to the first true fruit and lose the second pair.
    truth = [fp_(0.0, instance=0), fp_(0.05, instance=1)]
    m = match_fruit([fp_(0.026), fp_(-0.01)], truth)
    assert sorted(m.pairs) == [(0, 1), (1, 0)]


def test_recall_is_over_the_visible_fruit_and_sides_are_scored():
    truth = [fp_(0.0, FruitSide.FRONT, instance=0), fp_(0.3, FruitSide.BACK, instance=1),
             fp_(0.6, instance=2)]
    mapped = [fp_(0.0, FruitSide.FRONT), fp_(0.3, FruitSide.LEFT)]
    m = fruit_metrics(mapped, truth, visible={0, 1})
    assert m["fruit_recall"] == 1.0 and m["n_visible"] == 2
    assert m["fruit_side_accuracy"] == 0.5
    assert fruit_metrics(mapped, truth)["fruit_recall"] == pytest.approx(2 / 3)
    # A map fruit on a fruit the camera did not see well is neither a hit nor a false positive.
    m = fruit_metrics(mapped + [fp_(0.6)], truth, visible={0, 1})
    assert (m["tp"], m["fp"], m["ignored"]) == (2, 0, 1)


def test_stem_radius_error_and_empty_inputs():
    true_stem = CylinderChain(Label.STEM, 0, np.array([[0.0, 0.7, 0.2], [0.0, 0.7, 1.6]]), 0.006)
    mapped = CylinderChain(Label.STEM, 5, np.array([[0.002, 0.7, 0.0], [0.002, 0.7, 2.0]]), 0.010)
    far = CylinderChain(Label.STEM, 6, np.array([[0.2, 0.7, 0.0], [0.2, 0.7, 2.0]]), 0.02)
    m = fruit_metrics([], [], [far, mapped], [true_stem], stem_radius_allowance_m=0.003)
    assert m["stem_radius_error_m"]["median"] == pytest.approx(0.001) and m["stem_matched"] == 1
    m = fruit_metrics([], [fp_(0.0)])
    assert m["fruit_recall"] == 0.0 and m["fruit_precision"] == 1.0 and np.isnan(m["fruit_side_accuracy"])


def test_the_fusion_thresholds_are_config_fields():
    """A stricter view requirement rejects a fruit seen once: the criteria are the config's, not constants."""
    rng = np.random.default_rng(0)
    views = [view([(spheroid_view(rng, o), Label.FRUIT)], o) for o in origins(3)]
    views[1] = view([(np.zeros((0, 3)), Label.FRUIT)], origins(3)[1])
    views[2] = view([(np.zeros((0, 3)), Label.FRUIT)], origins(3)[2])
    assert len(mapped_fruit(fuse_fruit(views, [STEM], FIT, EPS))) == 0          # 1 of 3 views: too few
    assert len(mapped_fruit(fuse_fruit(views, [STEM], FIT, EPS, FruitFusionConfig(min_views=1)))) == 1
