"""Segmentation pieces on synthetic clouds with known truth: colour classes, shape fits, instances."""
from dataclasses import replace

import numpy as np
import pytest

from harvest.core.header import Header
from harvest.perception.colour_segmenter import ColourSegmenter
from harvest.perception.geometry_fits import ransac_line, ransac_sphere
from harvest.perception.segmentation import Segmenter
from harvest.perception.types import Label, LabelledCloud

STEM_RGB, LEAF_RGB, WIRE_RGB = (90, 150, 45), (35, 95, 65), (150, 150, 155)
RED_RGB, YELLOW_RGB, GREEN_FRUIT_RGB = (200, 30, 25), (230, 180, 20), (40, 105, 55)
ORIGIN = np.array([0.0, -0.3, 0.9])     # sensor looking along +y


def _cap(rng, centre, radius, n=1500, noise=0.001, vertical_scale=1.0):
    """Points on the half of an ellipsoid facing the sensor at ORIGIN."""
    v = rng.normal(size=(4 * n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    toward = ORIGIN - centre
    v = v[v @ toward > 0][:n]
    p = centre + radius * v * np.array([1.0, 1.0, vertical_scale])
    return p + rng.normal(0.0, noise, p.shape)


def _stem(rng, x, y, radius=0.006, z=(0.5, 1.3), n=3000, lean=(0.0, 0.0)):
    zz = rng.uniform(*z, n)
    ang = rng.uniform(np.pi, 2 * np.pi, n)   # the half facing -y (the sensor)
    frac = (zz - z[0]) / (z[1] - z[0])
    ax = np.stack([x + lean[0] * frac, y + lean[1] * frac], axis=1)
    return np.column_stack([ax[:, 0] + radius * np.cos(ang), ax[:, 1] + radius * np.sin(ang), zz])


def _disc(rng, centre, normal, radius, n=1500, noise=0.001):
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    a = np.cross(normal, [0.0, 0.0, 1.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(normal, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    r = radius * np.sqrt(rng.uniform(0, 1, n))
    t = rng.uniform(0, 2 * np.pi, n)
    return centre + np.outer(r * np.cos(t), a) + np.outer(r * np.sin(t), b) + np.outer(rng.normal(0, noise, n), normal)


def _cloud(parts):
    pts = np.concatenate([p for p, _ in parts]).astype(np.float32)
    cols = np.concatenate([np.tile(np.array(c, np.uint8), (len(p), 1)) for p, c in parts])
    n = len(pts)
    return LabelledCloud(Header(0, "world"), pts, cols, np.zeros(n, np.uint8), np.full(n, -1, np.int32), ORIGIN.copy())


def _spans(parts):
    out, start = [], 0
    for p, _ in parts:
        out.append(slice(start, start + len(p)))
        start += len(p)
    return out


def test_colour_classes():
    seg = ColourSegmenter()
    cols = np.array([RED_RGB, YELLOW_RGB, STEM_RGB, LEAF_RGB, GREEN_FRUIT_RGB, WIRE_RGB, (20, 20, 25)], np.uint8)
    got = seg.classify(cols).tolist()
    # Colour alone cannot tell green fruit from leaves: both LEAF here; geometry decides later.
    assert got == [Label.FRUIT, Label.FRUIT, Label.STEM, Label.LEAF, Label.LEAF, Label.WIRE, Label.OTHER]


def test_ransac_line_recovers_a_leaning_stem_axis(rng):
    pts = _stem(rng, 0.1, 0.6, lean=(0.03, -0.02))
    outliers = rng.uniform([0.0, 0.5, 0.5], [0.3, 0.7, 1.3], (300, 3))
    fit = ransac_line(np.concatenate([pts, outliers]), rng, 0.012)
    assert fit is not None
    true_dir = np.array([0.03, -0.02, 0.8]) / np.linalg.norm([0.03, -0.02, 0.8])
    assert np.degrees(np.arccos(min(1.0, abs(fit.direction @ true_dir)))) < 1.0
    # The line runs through the visible surface: within one radius of the true axis at mid-height.
    z = 0.9
    p = fit.point + fit.direction * (z - fit.point[2]) / fit.direction[2]
    true_xy = np.array([0.1 + 0.03 * 0.5, 0.6 - 0.02 * 0.5])
    assert np.linalg.norm(p[:2] - true_xy) < 0.006
    assert fit.inliers[:len(pts)].mean() > 0.98 and fit.inliers[len(pts):].mean() < 0.2


def test_ransac_sphere_finds_a_fruit_next_to_a_leaf(rng):
    centre = np.array([0.05, 0.6, 0.9])
    cap = _cap(rng, centre, 0.04)
    leaf = _disc(rng, np.array([0.14, 0.58, 0.92]), [0.3, -1.0, 0.4], 0.05)
    fit = ransac_sphere(np.concatenate([cap, leaf]), rng, (0.015, 0.065), 0.005)
    assert fit is not None
    assert np.linalg.norm(fit.centre - centre) < 0.003 and abs(fit.radius - 0.04) < 0.003
    assert fit.inliers[:len(cap)].mean() > 0.95 and fit.inliers[len(cap):].mean() < 0.1


def test_green_fruit_is_told_from_leaves_by_shape(rng):
    parts = [(_cap(rng, np.array([0.0, 0.6, 0.9]), 0.042), GREEN_FRUIT_RGB),
             (_disc(rng, np.array([0.15, 0.6, 0.95]), [0.2, -1.0, 0.3], 0.06), LEAF_RGB),
             (_disc(rng, np.array([-0.15, 0.62, 0.8]), [-0.4, -1.0, -0.5], 0.05), LEAF_RGB)]
    out = ColourSegmenter().segment(_cloud(parts))
    fruit, leaf_a, leaf_b = _spans(parts)
    assert (out.labels[fruit] == Label.FRUIT).mean() > 0.97
    assert (out.labels[leaf_a] == Label.LEAF).mean() > 0.97 and (out.labels[leaf_b] == Label.LEAF).mean() > 0.97
    assert len(np.unique(out.instances[fruit])) == 1 and out.instances[fruit][0] >= 0


def test_touching_fruit_are_two_instances_and_a_split_fruit_is_one(rng):
    a, b = np.array([0.0, 0.6, 0.9]), np.array([0.087, 0.6, 0.9])    # surfaces 7 mm apart
    c = np.array([0.3, 0.6, 0.9])
    cap_c = _cap(rng, c, 0.04)
    keep = np.abs(cap_c[:, 0] - c[0]) > 0.008                         # a stem hides a 16 mm band
    parts = [(_cap(rng, a, 0.04), RED_RGB), (_cap(rng, b, 0.04), YELLOW_RGB), (cap_c[keep], RED_RGB)]
    out = ColourSegmenter().segment(_cloud(parts))
    sa, sb, sc = _spans(parts)
    ia, ib, ic = (np.bincount(out.instances[s][out.instances[s] >= 0]).argmax() for s in (sa, sb, sc))
    assert len({ia, ib, ic}) == 3
    for s, i in ((sa, ia), (sb, ib), (sc, ic)):
        assert (out.instances[s] == i).mean() > 0.95
    assert np.all(out.labels[: sc.stop] == Label.FRUIT)


def test_stems_get_an_instance_each_and_wire_joins_its_stem(rng):
    s1, s2 = _stem(rng, 0.0, 0.6), _stem(rng, 0.2, 0.62, lean=(0.02, 0.0))
    z = rng.uniform(0.5, 1.3, 800)
    ang = np.pi + np.pi * ((z * 4.0) % 1.0)                          # a helix round stem 2, front half
    wire = np.column_stack([0.2 + 0.02 * (z - 0.5) / 0.8 + 0.0075 * np.cos(ang), 0.62 + 0.0075 * np.sin(ang), z])
    stray = rng.uniform([0.5, 0.5, 0.5], [0.6, 0.6, 0.6], (100, 3))  # grey clutter far from stems
    parts = [(s1, STEM_RGB), (s2, STEM_RGB), (wire - np.array([0, 0.002, 0]), WIRE_RGB), (stray, WIRE_RGB)]
    out = ColourSegmenter().segment(_cloud(parts))
    p1, p2, pw, ps = _spans(parts)
    assert (out.labels[p1] == Label.STEM).mean() > 0.98 and (out.labels[p2] == Label.STEM).mean() > 0.98
    i1, i2 = np.bincount(out.instances[p1] + 1).argmax() - 1, np.bincount(out.instances[p2] + 1).argmax() - 1
    assert i1 >= 0 and i2 >= 0 and i1 != i2
    assert (out.labels[pw] == Label.WIRE).mean() > 0.95 and (out.instances[pw] == i2).mean() > 0.95
    assert np.all(out.labels[ps] == Label.OTHER)


def test_the_learned_segmenters_checks_are_on_where_they_were_measured():
    """The fragment curvature check on RGB-D only, the wire's lateral limit on stereo only."""
    from harvest.perception.learned_segmenter import LearnedSegmenterConfig

    rgbd, stereo = LearnedSegmenterConfig().grouping, LearnedSegmenterConfig.for_stereo().grouping
    assert rgbd.fragment_curvature_check and not stereo.fragment_curvature_check
    assert rgbd.wire_lateral_max_m == 0 and stereo.wire_lateral_max_m == pytest.approx(0.012)
    assert rgbd.fruit_shape_checks and stereo.fruit_shape_checks
    assert rgbd.flat_blade_check and not stereo.flat_blade_check


def test_a_flat_fruit_cluster_is_a_leaf_only_where_the_flat_blade_test_is_on(rng):
    """A classifier's FRUIT cluster 7 cm across lying within 1.5 mm of a plane: a leaf blade where the test
    is on (RGB-D); stereo's grouping keeps it fruit (block matching flattens a small fruit that much), and
    turns it to leaf with only the test turned back on."""
    from harvest.perception.learned_segmenter import LEARNED_GROUPING, LearnedSegmenterConfig

    blade = _disc(rng, np.array([0.0, 0.6, 0.9]), [0.2, -1.0, 0.1], 0.035, n=600, noise=0.0015)
    cloud = _cloud([(blade, RED_RGB)])
    labels = np.full(len(cloud), int(Label.FRUIT), np.uint8)
    stereo = LearnedSegmenterConfig.for_stereo().grouping
    assert np.all(ColourSegmenter(LEARNED_GROUPING).group(cloud, labels).labels == Label.LEAF)
    on = ColourSegmenter(replace(stereo, flat_blade_check=True)).group(cloud, labels)
    off = ColourSegmenter(stereo).group(cloud, labels)
    assert np.all(on.labels == Label.LEAF) and np.all(on.instances == -1)
    assert np.all(off.labels == Label.FRUIT) and np.all(off.instances == 0)


def test_on_stereo_a_wire_point_must_hug_its_stem_across_the_view(rng):
    """Grey background that block matching gave a stem's depth sits beside the stem, 13–20 mm from its axis
    across the view: wire on RGB-D rules, OTHER on stereo's; the helix round the stem stays wire on both."""
    from harvest.perception.colour_segmenter import ColourSegmenterConfig

    stem = _stem(rng, 0.0, 0.6)
    z = rng.uniform(0.5, 1.3, 800)
    ang = np.pi + np.pi * ((z * 4.0) % 1.0)                          # a helix round the stem, front half
    wire = np.column_stack([0.0075 * np.cos(ang), 0.6 + 0.0075 * np.sin(ang) - 0.002, z])
    zh = rng.uniform(0.5, 1.3, 400)
    halo = np.column_stack([rng.choice([-1.0, 1.0], 400) * rng.uniform(0.013, 0.02, 400), np.full(400, 0.594), zh])
    parts = [(stem, STEM_RGB), (wire, WIRE_RGB), (halo, WIRE_RGB)]
    cloud = _cloud(parts)
    _, pw, ph = _spans(parts)
    rgbd = ColourSegmenter().segment(cloud)
    assert (rgbd.labels[pw] == Label.WIRE).mean() > 0.95 and (rgbd.labels[ph] == Label.WIRE).mean() > 0.95
    stereo = ColourSegmenter(ColourSegmenterConfig.for_stereo()).segment(cloud)
    assert (stereo.labels[pw] == Label.WIRE).mean() > 0.95
    assert np.all(stereo.labels[ph] == Label.OTHER) and np.all(stereo.instances[ph] == -1)


def test_a_leaf_patch_of_stem_colour_is_not_a_stem(rng):
    """A short, flat blade that happens to be yellow-green: too short to be a stem, so LEAF."""
    parts = [(_disc(rng, np.array([0.0, 0.6, 0.9]), [0.0, -1.0, 0.2], 0.04), STEM_RGB)]
    out = ColourSegmenter().segment(_cloud(parts))
    assert np.all(out.labels == Label.LEAF) and np.all(out.instances == -1)


def test_segmentation_is_deterministic_and_keeps_points(rng):
    parts = [(_cap(rng, np.array([0.0, 0.6, 0.9]), 0.04), GREEN_FRUIT_RGB), (_stem(rng, 0.1, 0.6), STEM_RGB)]
    cloud = _cloud(parts)
    seg = ColourSegmenter()
    assert isinstance(seg, Segmenter)
    a, b = seg.segment(cloud), seg.segment(cloud)
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.instances, b.instances)
    assert np.array_equal(a.points, cloud.points) and np.array_equal(a.colours, cloud.colours)


def test_empty_cloud_segments_to_empty():
    empty = LabelledCloud(Header(0, "world"), np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8),
                          np.zeros(0, np.uint8), np.zeros(0, np.int32), ORIGIN.copy())
    out = ColourSegmenter().segment(empty)
    assert len(out) == 0 and out.labels.dtype == np.uint8


@pytest.mark.parametrize("n", [1, 5, 29])
def test_a_few_points_never_crash(rng, n):
    parts = [(_cap(rng, np.array([0.0, 0.6, 0.9]), 0.04, n=n), RED_RGB),
             (_stem(rng, 0.1, 0.6, n=n), STEM_RGB), (_cap(rng, np.array([0.2, 0.6, 0.9]), 0.04, n=n), LEAF_RGB)]
    out = ColourSegmenter().segment(_cloud(parts))
    assert len(out) == sum(len(p) for p, _ in parts)


def test_pixel_mask_adapter_labels_points_from_their_pixels():
    from harvest.perception.segmentation import PixelMaskSegmenter
    from harvest.perception.types import SensorCloud

    h, w = 4, 5
    pix = np.array([0, 3, 7, 19], np.int64)
    n = len(pix)
    cloud = LabelledCloud(Header(0, "world"), np.zeros((n, 3), np.float32), np.zeros((n, 3), np.uint8),
                          np.zeros(n, np.uint8), np.full(n, -1, np.int32), ORIGIN.copy())
    labels = np.zeros((h, w), np.uint8)
    labels.flat[[3, 19]] = [Label.FRUIT, Label.LEAF]
    inst = np.full((h, w), 2, np.int32)
    out = PixelMaskSegmenter(lambda img: (labels, inst)).segment_image(np.zeros((h, w, 3), np.uint8),
                                                                      SensorCloud(cloud, pix))
    assert out.labels.tolist() == [Label.OTHER, Label.FRUIT, Label.OTHER, Label.LEAF]
    assert out.instances.tolist() == [-1, 2, -1, -1]
    with pytest.raises(Exception, match="model must return"):
        PixelMaskSegmenter(lambda img: (labels.astype(np.int64), inst)).segment_image(
            np.zeros((h, w, 3), np.uint8), SensorCloud(cloud, pix))


def test_a_short_stem_coloured_stub_is_a_hard_unexplained_obstacle_not_a_leaf(rng):
    """A stub (8 cm of stem, standing alone or beside a real stem) is too short to be a stem; elongated and
    solid, it is OTHER (the collision world blocks it), never LEAF (soft, pushed through)."""
    stub = _stem(rng, 0.3, 0.6, z=(0.9, 0.98), n=600)
    stem = _stem(rng, 0.0, 0.6)
    side = _stem(rng, 0.025, 0.58, z=(0.8, 0.88), n=600)   # a side stub 2.5 cm from the stem axis
    parts = [(stub, STEM_RGB), (stem, STEM_RGB), (side, STEM_RGB)]
    out = ColourSegmenter().segment(_cloud(parts))
    ps, pm, pd = _spans(parts)
    assert (out.labels[ps] == Label.OTHER).mean() > 0.95
    assert (out.labels[pm] == Label.STEM).mean() > 0.95
    assert (out.labels[pd] == Label.OTHER).mean() + (out.labels[pd] == Label.STEM).mean() > 0.95
    assert (out.labels[pd] == Label.LEAF).mean() < 0.05


# --- the compiled and grid versions of the segmentation steps against their plain definitions (issue 14)

def _open3d_voxel_dbscan(points, eps, min_points):
    """``voxel_dbscan`` as it was: Open3D's DBSCAN on the voxel centres, clusters renumbered by size."""
    from harvest.perception.clustering import voxel_keys
    from harvest.perception.open3d_loader import o3d

    cell = 0.5 * eps
    _, first, inverse, counts = np.unique(voxel_keys(points, cell), return_index=True, return_inverse=True,
                                          return_counts=True)
    centres = (np.floor(points[first] / cell) + 0.5) * cell
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centres.astype(np.float64)))
    ids = np.asarray(pcd.cluster_dbscan(eps=eps, min_points=1, print_progress=False), np.int32)
    sizes = np.bincount(ids, weights=counts).astype(np.int64)
    order = np.argsort(-sizes, kind="stable")
    remap = np.full(len(sizes), -1, np.int32)
    big = sizes[order] >= min_points
    remap[order[big]] = np.arange(int(big.sum()), dtype=np.int32)
    return remap[ids][inverse.reshape(-1)]


@pytest.mark.parametrize("case", range(8))
def test_voxel_dbscan_gives_open3ds_clusters_in_open3ds_order(case):
    from harvest.perception.clustering import voxel_dbscan

    rng = np.random.default_rng(case)
    eps = (0.012, 0.02, 0.01)[case % 3]
    blobs = rng.uniform(-0.2, 0.4, (int(rng.integers(4, 12)), 3))      # blobs of various sizes, and noise
    pts = np.concatenate([b + rng.normal(0.0, rng.uniform(0.005, 0.03), (int(rng.integers(20, 600)), 3))
                          for b in blobs] + [rng.uniform(-0.2, 0.4, (100, 3))])
    if case % 2:     # on the voxel grid: neighbours exactly eps apart, the borderline case
        pts = np.round(pts / (0.5 * eps)) * (0.5 * eps)
    if case % 4 == 3:
        pts = pts.astype(np.float32)
    min_points = int(rng.integers(1, 40))
    got = voxel_dbscan(pts, eps, min_points)
    assert got.dtype == np.int32 and got.max() >= 1      # several clusters, so that their order is tested
    assert np.array_equal(got, _open3d_voxel_dbscan(pts, eps, min_points))


def test_beyond_range_is_the_float64_distance_test(rng):
    from harvest.perception.colour_segmenter import beyond_range

    pts = rng.uniform(-2.0, 2.0, (20000, 3)).astype(np.float32)
    cloud = LabelledCloud(Header(0, "world"), pts, np.zeros((len(pts), 3), np.uint8), np.zeros(len(pts), np.uint8),
                          np.full(len(pts), -1, np.int32), ORIGIN.copy())
    rel = pts.astype(np.float64) - ORIGIN
    assert np.array_equal(beyond_range(cloud, 1.5), np.einsum("ij,ij->i", rel, rel) > 1.5 ** 2)


def test_back_projection_gives_open3ds_points(rng):
    from harvest.perception.open3d_loader import o3d
    from harvest.perception.rgbd_cloud import rgbd_to_sensor_cloud
    from harvest.perception.types import CameraModel, RgbdFrame

    h, w = 48, 64
    pose = np.eye(4)
    pose[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])   # looking along +y
    pose[:3, 3] = [0.3, -0.4, 0.9]
    cam = CameraModel(Header(0, "camera"), w, h, 52.5, 52.0, 31.7, 24.2, pose)
    depth = rng.uniform(0.3, 2.0, (h, w)).astype(np.float32)
    depth[rng.random((h, w)) < 0.2] = 0.0
    colour = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    sc = rgbd_to_sensor_cloud(RgbdFrame(Header(5, "camera"), cam, colour, depth))
    keep = np.where((depth >= 0.2) & (depth <= 2.5), depth, 0.0).astype(np.float32)
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(colour), o3d.geometry.Image(keep), depth_scale=1.0, depth_trunc=3.5,
        convert_rgb_to_intensity=False)
    pcd = o3d.geometry.PointCloud.create_from_rgbd_image(
        rgbd, o3d.camera.PinholeCameraIntrinsic(w, h, cam.fx, cam.fy, cam.cx, cam.cy), np.linalg.inv(pose))
    assert np.array_equal(sc.cloud.points, np.asarray(pcd.points, np.float32))
    assert np.array_equal(sc.cloud.colours, np.rint(np.asarray(pcd.colors) * 255.0).astype(np.uint8))
    assert np.array_equal(sc.pixel_index, np.flatnonzero(keep > 0))


def _rod(rng, x, y, radius=0.02, z=(0.7, 1.0), n=2500, noise=0.0008):
    """The half of a vertical cylinder (a cucumber) facing the sensor at ORIGIN."""
    zz = rng.uniform(*z, n)
    ang = rng.uniform(np.pi, 2 * np.pi, n)
    r = radius + rng.normal(0.0, noise, n)
    return np.column_stack([x + r * np.cos(ang), y + r * np.sin(ang), zz])


def test_a_classifiers_fruit_rod_cut_by_a_leaf_is_one_fruit_and_a_fruit_coloured_blade_a_leaf(rng):
    from harvest.perception.learned_segmenter import LEARNED_GROUPING

    rod = _rod(rng, 0.0, 0.6)
    lower, upper = rod[rod[:, 2] < 0.82], rod[rod[:, 2] > 0.88]      # a leaf hides 6 cm of it
    blade = _disc(rng, np.array([0.25, 0.6, 0.9]), [0.1, -1.0, 0.2], 0.05)
    parts = [(lower, RED_RGB), (upper, RED_RGB), (blade, RED_RGB)]
    cloud = _cloud(parts)
    labels = np.full(len(cloud), int(Label.FRUIT), np.uint8)          # what a classifier said
    out = ColourSegmenter(LEARNED_GROUPING).group(cloud, labels)
    sl, su, sb = _spans(parts)
    rod_ids = out.instances[sl.start:su.stop]
    assert np.all(out.labels[sl.start:su.stop] == Label.FRUIT) and (rod_ids == rod_ids[0]).mean() > 0.98
    assert rod_ids[0] >= 0
    assert (out.labels[sb] == Label.LEAF).mean() > 0.95


def test_two_small_round_fruit_one_above_the_other_stay_two_fruit(rng):
    """Two tomatoes on one stem, 4 cm apart, are thin enough for the rod merge's width test and together
    tall enough for its aspect test; neither is elongated itself, so they stay two fruit (seen merged on
    seed 4545 before the piece test)."""
    from harvest.perception.learned_segmenter import LEARNED_GROUPING

    lower = _cap(rng, np.array([0.0, 0.6, 0.80]), 0.027)
    upper = _cap(rng, np.array([0.0, 0.6, 0.91]), 0.027)
    parts = [(lower, RED_RGB), (upper, RED_RGB)]
    cloud = _cloud(parts)
    out = ColourSegmenter(LEARNED_GROUPING).group(cloud, np.full(len(cloud), int(Label.FRUIT), np.uint8))
    sl, su = _spans(parts)
    ids_l, ids_u = out.instances[sl], out.instances[su]
    assert (ids_l == ids_l[0]).mean() > 0.95 and (ids_u == ids_u[0]).mean() > 0.95
    assert ids_l[0] >= 0 and ids_u[0] >= 0 and ids_l[0] != ids_u[0]


def test_a_classifiers_fruit_that_is_neither_ball_nor_rod_is_a_leaf(rng):
    """Two crossed blades the network called fruit fit no ball, are not elongated upright, and the green
    search finds none in them: leaves. A green ball and a piece of a cucumber stay fruit."""
    from harvest.perception.learned_segmenter import LEARNED_GROUPING

    crossed = np.concatenate([_disc(rng, np.array([0.3, 0.6, 0.9]), [0.3, -1.0, 0.4], 0.04, n=800),
                              _disc(rng, np.array([0.3, 0.61, 0.9]), [-0.5, -1.0, -0.3], 0.04, n=800)])
    ball = _cap(rng, np.array([0.0, 0.6, 0.9]), 0.04)
    piece = _rod(rng, -0.3, 0.6, z=(0.82, 0.97), n=1200)                 # 15 cm of a 2 cm-radius cucumber
    parts = [(crossed, GREEN_FRUIT_RGB), (ball, GREEN_FRUIT_RGB), (piece, GREEN_FRUIT_RGB)]
    cloud = _cloud(parts)
    labels = np.full(len(cloud), int(Label.FRUIT), np.uint8)
    sc, sb, sp = _spans(parts)
    out = ColourSegmenter(LEARNED_GROUPING).group(cloud, labels)
    assert (out.labels[sc] == Label.LEAF).mean() > 0.95
    assert (out.labels[sb] == Label.FRUIT).mean() > 0.95 and (out.labels[sp] == Label.FRUIT).mean() > 0.95
    off = ColourSegmenter(replace(LEARNED_GROUPING, fruit_ball_check=False)).group(cloud, labels)
    assert (off.labels[sc] == Label.FRUIT).mean() > 0.95                 # what the check changes


def _patch(rng, surface, n=220, noise=0.0015):
    """``n`` points of ``surface(u, v)`` over u in ±1, v in ±1, with depth noise along y (the view)."""
    u, v = rng.uniform(-1.0, 1.0, (2, n))
    p = surface(u, v)
    p[:, 1] += rng.normal(0.0, noise, n)
    return p


def test_a_small_fruit_instance_must_be_curved_like_a_fruit(rng):
    """Fragments of ~200 points that joined no fruit (seen on RGB-D as leaf edges and curls the network called
    fruit): a ball's cap and a cucumber's sliver stay fruit; a flat strip and a strip bent about a horizontal
    line become leaf, and only with the check on."""
    from harvest.perception.learned_segmenter import LEARNED_GROUPING

    def on_ball(cx, r=0.03):        # 2.4 by 1.6 cm of a 3 cm-radius ball facing the sensor
        return lambda u, v: np.column_stack([cx + 0.012 * u, 0.6 - np.sqrt(r * r - (0.012 * u) ** 2
                                                                              - (0.008 * v) ** 2), 0.9 + 0.008 * v])

    def on_rod(cx, r=0.02):         # 3 cm across, 6 cm up a vertical 2 cm-radius cylinder
        return lambda u, v: np.column_stack([cx + 0.015 * u, 0.6 - np.sqrt(r * r - (0.015 * u) ** 2), 0.9 + 0.03 * v])

    def flat(cx):                   # a leaf's edge: 4 cm by 1.5 cm, flat
        return lambda u, v: np.column_stack([cx + 0.02 * u, 0.6 + 0.2 * 0.02 * u, 0.9 + 0.0075 * v])

    def curl(cx, r=0.03):           # 4 by 1.6 cm of a leaf curled about a horizontal line: bent one way only
        return lambda u, v: np.column_stack([cx + 0.02 * u, 0.6 - np.sqrt(r * r - (0.008 * v) ** 2), 0.9 + 0.008 * v])

    # The flat edge first: its id (0 before the check) is dropped, so the ids after it must move down.
    parts = [(_patch(rng, flat(-0.45)), GREEN_FRUIT_RGB), (_patch(rng, on_ball(-0.15)), RED_RGB),
             (_patch(rng, on_rod(0.15)), GREEN_FRUIT_RGB), (_patch(rng, curl(0.45)), GREEN_FRUIT_RGB)]
    cloud = _cloud(parts)
    labels = np.full(len(cloud), int(Label.FRUIT), np.uint8)
    edge, ball, rod, curled = _spans(parts)
    # The ball check off: these leaves fail its sphere test too (the real ones fitted 12–17 mm balls).
    base = replace(LEARNED_GROUPING, fruit_ball_check=False)
    off = ColourSegmenter(replace(base, fragment_curvature_check=False)).group(cloud, labels)
    assert all((off.labels[s] == Label.FRUIT).mean() == 1.0 for s in (ball, rod, edge, curled))
    assert off.instances[edge][0] == 0 and off.instances[ball][0] == 1
    out = ColourSegmenter(base).group(cloud, labels)
    assert (out.labels[ball] == Label.FRUIT).mean() > 0.95 and (out.labels[rod] == Label.FRUIT).mean() > 0.95
    assert np.all(out.labels[edge] == Label.LEAF) and np.all(out.labels[curled] == Label.LEAF)
    assert np.all(out.instances[edge] == -1) and np.all(out.instances[curled] == -1)
    assert sorted(set(out.instances[ball]) | set(out.instances[rod])) == [0, 1]    # ids stay dense


def test_the_rod_check_wants_a_vertical_curved_surface(rng):
    from harvest.perception.colour_segmenter import ColourSegmenterConfig, _vertical_cylinder

    c = ColourSegmenterConfig()
    rod = _rod(rng, 0.0, 0.6)
    everything = np.ones(len(rod), bool)
    sel = _vertical_cylinder(rod, everything, ORIGIN, c)
    assert sel is not None and sel.mean() > 0.98
    assert _vertical_cylinder(rod, rod[:, 2] > 0.95, ORIGIN, c) is None          # too short to be elongated
    lying = rod[:, [2, 1, 0]] - [0.85, 0.0, 0.85]                                 # the same rod, horizontal
    assert _vertical_cylinder(lying, everything, ORIGIN, c) is None
    flat = np.column_stack([rod[:, 0], np.full(len(rod), 0.6), rod[:, 2]])       # a flat strip: no curvature
    assert _vertical_cylinder(flat, everything, ORIGIN, c) is None
