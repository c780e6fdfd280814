"""OctoMap fusion: the fast update against OctoMap's own, classes per cell, changing scenes, map edits, bad input.

Scenes are ray cast analytically (no renderer): a camera at ``origin`` looking along +y sees a back wall
(y = WALL_Y, OTHER), vertical stem cylinders (STEM) and fruit spheres (FRUIT).
"""
import numpy as np
import octomap
import pytest

from harvest.core.header import Header, InvalidMessage
from harvest.mapping.map_edits import remove_fruit
from harvest.mapping.obstacle_map_builder import ObstacleMapBuilder
from harvest.mapping.octomap_fusion import MappingError, OctomapConfig, OctomapFusion, read_octree
from harvest.mapping.types import FruitPrimitive, FruitSide, ObstacleMap
from harvest.perception.types import Label, LabelledCloud

RES = 0.01
WALL_Y = 1.0
ORIGIN = np.array([0.0, -0.25, 0.9])
STEM_R = 0.012
FRUIT_R = 0.04


def cast_scene(origin, stems=(), fruit=(), wall_y=WALL_Y, w=160, h=120, fov_deg=50.0, frame="world"):
    """A LabelledCloud of the first hits of a w×h pinhole grid of rays from ``origin`` (camera along +y)."""
    half = np.tan(np.radians(fov_deg) / 2)
    u, v = np.meshgrid(np.linspace(-half, half, w), np.linspace(-half * h / w, half * h / w, h))
    d = np.stack([u.ravel(), np.ones(u.size), -v.ravel()], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = np.full(len(d), np.inf)
    lab = np.zeros(len(d), np.uint8)
    tw = (wall_y - origin[1]) / d[:, 1]
    t, lab = np.where(tw > 0, tw, t), np.where(tw > 0, Label.OTHER, lab).astype(np.uint8)
    for sx, sy in stems:   # vertical infinite cylinders
        ox, oy = origin[0] - sx, origin[1] - sy
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = 2 * (ox * d[:, 0] + oy * d[:, 1])
        c = ox ** 2 + oy ** 2 - STEM_R ** 2
        disc = b * b - 4 * a * c
        ts = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
        closer = (ts > 0) & (ts < t)
        t, lab = np.where(closer, ts, t), np.where(closer, Label.STEM, lab).astype(np.uint8)
    for centre in fruit:
        oc = origin - np.asarray(centre)
        b = 2 * d @ oc
        c = oc @ oc - FRUIT_R ** 2
        disc = b * b - 4 * c
        tf = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / 2, np.inf)
        closer = (tf > 0) & (tf < t)
        t, lab = np.where(closer, tf, t), np.where(closer, Label.FRUIT, lab).astype(np.uint8)
    keep = np.isfinite(t)
    pts = (origin[None] + d[keep] * t[keep, None]).astype(np.float32)
    n = len(pts)
    return LabelledCloud(Header(0, frame), pts, np.zeros((n, 3), np.uint8), lab[keep], np.full(n, -1, np.int32),
                         np.asarray(origin, np.float64))


def centre_keys(points):
    return np.floor(np.asarray(points, np.float64) / RES).astype(np.int64)


def cell_centres(points):
    return (np.unique(centre_keys(points), axis=0) + 0.5) * RES


def occupied(tree, centres):
    return tree.getLabels(np.ascontiguousarray(centres, np.float64)) == 1


# ---------------------------------------------------------------------------------------- the fast update

def test_fast_update_equals_octomaps_insert_point_cloud():
    """Twin of OctoMap's own insertPointCloud on the same points (one per endpoint cell, as the prefilter
    keeps), from three origins, with a max range (1.1 m) that truncates the wall's rays: the same cells, the
    same log-odds."""
    fusion = OctomapFusion(OctomapConfig(max_range_m=1.1, prefilter_voxel=False))
    ref = octomap.OcTree(RES)
    for origin in (np.array([0.0, -0.25, 0.9]), np.array([0.13, -0.2, 0.95]), np.array([-0.1, -0.3, 0.85])):
        cloud = cast_scene(origin, stems=[(0.0, 0.6)], fruit=[(0.1, 0.55, 0.9)])
        _, first = np.unique(centre_keys(cloud.points), axis=0, return_index=True)
        cloud = cloud.select(np.sort(first))
        fusion.insert(cloud)
        ref.insertPointCloud(cloud.points.astype(np.float64), origin, maxrange=1.1)
    tree = fusion.tree
    centres, sizes = [], []
    for leaf in ref.begin_leafs():
        centres.append(leaf.getCoordinate())
        sizes.append(leaf.getSize())
    assert len(centres) > 10000
    ref_state = ref.getLabels(np.asarray(centres))
    new_state = tree.getLabels(np.asarray(centres))
    # Float ties at cell faces (OctoMap casts in float32, we in float64) differ in a few cells at most.
    assert np.count_nonzero(ref_state != new_state) <= 0.0005 * len(centres)
    assert abs(tree.size() - ref.size()) <= 0.001 * ref.size()
    same = ref_state == new_state
    lo_ref = np.array([ref.search(c).getLogOdds() for c in np.asarray(centres)[same][::50]])
    lo_new = np.array([tree.search(c).getLogOdds() for c in np.asarray(centres)[same][::50]])
    np.testing.assert_array_equal(lo_new, lo_ref)


def test_grid_and_stamped_deduplication_give_the_same_map(monkeypatch):
    """A cloud is deduplicated in a byte grid over its bounding box or, when the box is too large for that, by
    the store's per-cell stamps: the same log-odds and votes bit for bit (free beams, max-range truncation,
    occupied winning over free, votes cleared by a free update), and still one compiled kernel."""
    from harvest.mapping import octomap_fusion

    clouds = []
    for k, dx in enumerate((0.0, 0.04, -0.03, 0.02)):
        origin = ORIGIN + np.array([dx, 0.01 * k, 0.0])
        # The stem seen at y = 0.5 m first, then at 0.6 m: its old cells are freed and lose their votes.
        c = cast_scene(origin, stems=[(0.0, 0.5 if k == 0 else 0.6)], fruit=[(0.1, 0.55, 0.9)] if k != 1 else [])
        wall = c.points[c.labels == Label.OTHER][::7]
        free = (origin + 0.8 * (wall - origin)).astype(np.float32)   # beams without a return, short of the wall
        clouds.append(LabelledCloud(c.header, c.points, c.colours, c.labels, c.instances, c.sensor_origin, free))

    def fuse():
        fusion = OctomapFusion(OctomapConfig(max_range_m=1.1))
        rays = [fusion.insert(c) for c in clouds]
        keys, values = octomap_fusion._known(fusion._store)
        order = np.argsort(keys)
        return keys[order], values[order], octomap_fusion._lookup(fusion._store, keys[order])[1], rays

    grid = fuse()
    monkeypatch.setattr(octomap_fusion, "_GRID_MAX_CELLS", 0)
    stamped = fuse()
    assert len(grid[0]) > 10000 and grid[3] == stamped[3]
    assert np.count_nonzero(grid[2]) > 100   # some votes survive, some were cleared
    for a, b in zip(grid[:3], stamped[:3]):
        np.testing.assert_array_equal(a, b)
    assert len(octomap_fusion._integrate.signatures) == 1, octomap_fusion._integrate.signatures


def test_free_along_rays_occupied_at_ends_and_max_range_honoured():
    cloud = cast_scene(ORIGIN, stems=[(0.0, 0.6)])
    fusion = OctomapFusion(OctomapConfig(max_range_m=1.0))
    fusion.insert(cloud)
    tree = fusion.tree
    dist = np.linalg.norm(cloud.points - ORIGIN, axis=1)
    near = cloud.points[(dist < 0.97) & (cloud.labels == Label.STEM)]
    assert len(near) > 100 and occupied(tree, near).mean() > 0.95
    # Halfway along each ray: free. Beyond max range (the wall, ≥ 1.25 m away): no endpoint, unknown.
    mid = ORIGIN + 0.5 * (near - ORIGIN)
    assert np.all(tree.getLabels(mid.astype(np.float64)) == 0)
    wall = cloud.points[cloud.labels == Label.OTHER]
    assert np.all(tree.getLabels(wall.astype(np.float64)) == -1)
    d = (wall - ORIGIN) / np.linalg.norm(wall - ORIGIN, axis=1, keepdims=True)
    at_09 = tree.getLabels(ORIGIN + 0.9 * d)
    # Free up to max range (one ray per truncated end's cell is cast, so a cell between two cast rays may
    # stay unknown, never occupied).
    assert np.mean(at_09 == 0) > 0.99 and not np.any(at_09 == 1)
    assert np.all(tree.getLabels(ORIGIN + 1.1 * d) == -1)        # nothing past it


# ---------------------------------------------------------------------------------------- class per cell

def test_occupied_cells_carry_the_majority_class_and_pruned_leaves_pool_votes():
    fusion = OctomapFusion()
    fusion.insert(cast_scene(ORIGIN, stems=[(0.0, 0.6)], fruit=[(0.12, 0.6, 0.9)]))
    # A solid 4 cm cube of FRUIT points aligned to the 2 cm grid: its 2×2×2 groups are pruned to 2 cm leaves.
    g = (np.stack(np.meshgrid(*(np.arange(4),) * 3, indexing="ij"), axis=-1).reshape(-1, 3) + 0.5) * RES
    cube = (np.array([-0.30, 0.70, 0.50]) + g).astype(np.float32)
    n = len(cube)
    fusion.insert(LabelledCloud(Header(0, "world"), cube, np.zeros((n, 3), np.uint8), np.full(n, Label.FRUIT, np.uint8),
                                np.full(n, -1, np.int32), np.array([-0.30, 0.0, 0.5])))
    cells = fusion.occupied_cells()
    # OctoMap's extractPointCloud lists the fine cells of pruned leaves too.
    assert int(np.sum(np.rint(cells.sizes / RES) ** 3)) == len(fusion.occupied_centres())
    labels_at = {tuple(k): lab for k, lab in zip(centre_keys(cells.centres), cells.labels)}
    stem_cells = {tuple(k) for k in centre_keys(cast_scene(ORIGIN, stems=[(0.0, 0.6)]).points[
        cast_scene(ORIGIN, stems=[(0.0, 0.6)]).labels == Label.STEM])}
    got = [labels_at.get(k) for k in stem_cells if k in labels_at]
    assert len(got) > 0.9 * len(stem_cells) and np.mean(np.array(got) == Label.STEM) > 0.95
    big = cells.sizes > RES * 1.5
    assert big.any() and np.allclose(cells.sizes[big], 2 * RES)
    assert np.all(cells.labels[big] == Label.FRUIT)
    wall = cells.centres[:, 1] > WALL_Y - RES
    assert wall.any() and np.all(cells.labels[wall] == Label.OTHER)


def test_a_cell_that_becomes_free_loses_its_votes():
    """A STEM cell freed by rays through it, then hit by FRUIT points, is FRUIT (the old votes are gone)."""
    fusion = OctomapFusion()
    p = np.array([[0.005, 0.605, 0.905]], np.float32)
    origin = np.array([0.005, 0.0, 0.905])
    one = lambda pts, lab, o=origin: LabelledCloud(Header(0, "world"), pts, np.zeros((len(pts), 3), np.uint8),  # noqa: E731
                                                  np.full(len(pts), lab, np.uint8), np.full(len(pts), -1, np.int32), o)
    for _ in range(3):
        fusion.insert(one(p, Label.STEM))
    beyond = np.array([[0.005, 0.905, 0.905]], np.float32)
    for _ in range(30):
        fusion.insert(one(beyond, Label.OTHER))
    assert fusion.log_odds_at(p)[0] < 0
    for _ in range(3):   # from the clamped free −2.0, three hits (+0.85 each) make it occupied again
        fusion.insert(one(p, Label.FRUIT))
    cells = fusion.occupied_cells()
    at = np.all(centre_keys(cells.centres) == centre_keys(p)[0], axis=1)
    assert at.sum() == 1 and cells.labels[at][0] == Label.FRUIT


def test_builder_passes_the_classed_cells_and_fits_on_non_other_points_only():
    builder = ObstacleMapBuilder()
    cloud = cast_scene(ORIGIN, stems=[(0.0, 0.6)])
    builder.insert(cloud)
    omap = builder.build(0)
    assert len(omap.cells) == len(builder.fusion.occupied_cells()) > 0
    assert set(np.unique(omap.cells.labels)) == {Label.OTHER, Label.STEM}
    assert sum(len(p) for p in builder._points) == int(np.count_nonzero(cloud.labels != Label.OTHER))


# ---------------------------------------------------------------------------------------- changing scenes

#: Views a cell clamped occupied needs to turn free: OctoMap's defaults, clamping at l_max = logit(0.971) =
#: 3.51, each miss logit(0.4) = −0.405; occupied while l ≥ 0: 3.51 − 8 · 0.405 = 0.27 ≥ 0, − 9 · 0.405 < 0.
VIEWS_TO_CLEAR = 9


def test_views_to_clear_follows_from_octomaps_defaults():
    tree = octomap.OcTree(RES)
    n = int(np.ceil(tree.getClampingThresMaxLog() / -tree.getProbMissLog() + 1e-9))
    assert n == VIEWS_TO_CLEAR


def test_moved_stem_and_removed_fruit_are_cleared_and_the_new_stem_appears():
    """Scene A (seen 6 times: clamped) → a stem moved 5 cm along the row and a fruit taken away. Re-observed
    from the same camera, the old cells stay occupied for 8 views and are free after 9. The new stem stands
    where A's rays had cleared space (clamped free, −2.0): its cells are occupied from the third view of it
    (−2.0 + 3 · 0.85 ≥ 0), not before."""
    fusion = OctomapFusion()
    old_stem, new_stem, fruit = (0.0, 0.6), (0.05, 0.6), (-0.12, 0.55, 0.9)
    a = cast_scene(ORIGIN, stems=[old_stem], fruit=[fruit])
    b = cast_scene(ORIGIN, stems=[new_stem])
    for _ in range(6):
        fusion.insert(a)
    old_cells = cell_centres(a.points[a.labels != Label.OTHER])
    new_cells = cell_centres(b.points[b.labels == Label.STEM])
    new_cells = new_cells[~np.isin(centre_keys(new_cells).view([("", np.int64)] * 3).ravel(),
                                   centre_keys(old_cells).view([("", np.int64)] * 3).ravel())]
    assert np.all(fusion.log_odds_at(old_cells) > 3.5)   # clamped
    for view in range(1, VIEWS_TO_CLEAR + 1):
        fusion.insert(b)
        tree = fusion.tree
        if view == 2:
            assert not np.any(occupied(tree, new_cells))
        if view == 3:
            assert occupied(tree, new_cells).mean() > 0.95
        if view == VIEWS_TO_CLEAR - 1:
            assert np.all(occupied(tree, old_cells))
    tree = fusion.tree
    # The fruit's and the old stem's cells are free once their wall behind is seen through them 9 times; a
    # few cells the moved stem now hides from this camera (its shadow) or no ray crosses stay as they were.
    freed = tree.getLabels(np.ascontiguousarray(old_cells)) == 0
    assert freed.mean() > 0.9
    fruit_cells = cell_centres(a.points[a.labels == Label.FRUIT])
    assert np.mean(tree.getLabels(np.ascontiguousarray(fruit_cells)) == 0) > 0.95
    assert occupied(tree, new_cells).mean() > 0.95
    labels_now = fusion.occupied_cells()
    assert not np.any(labels_now.labels == Label.FRUIT)


# ---------------------------------------------------------------------------------------- map edits

def _fruit_map():
    fusion = OctomapFusion()
    fruit_c = np.array([0.1, 0.55, 0.9])
    for dx in (-0.1, 0.0, 0.1):
        fusion.insert(cast_scene(ORIGIN + np.array([dx, 0, 0]), stems=[(0.0, 0.6)], fruit=[fruit_c]))
    f = FruitPrimitive(0, fruit_c, 2 * FRUIT_R, 2 * FRUIT_R, 0.0, FruitSide.FRONT, -1)
    other = FruitPrimitive(1, np.array([-0.3, 0.6, 1.2]), 0.08, 0.08, 0.0, FruitSide.FRONT, -1)
    return ObstacleMap(Header(0, "world"), fusion.to_bytes(), RES, (), (), (f, other), cells=fusion.occupied_cells())


def test_remove_fruit_drops_the_primitive_and_frees_its_cells():
    omap = _fruit_map()
    before_cells, before_bt = omap.cells, omap.octree_bt
    fruit = omap.fruit_by_instance(0)
    d = omap.cells.centres - fruit.centre
    mine = (np.hypot(d[:, 0], d[:, 1]) <= fruit.radius + RES) & (np.abs(d[:, 2]) <= fruit.height / 2 + RES) \
        & (omap.cells.labels == Label.FRUIT)
    assert mine.sum() > 50
    edited = remove_fruit(omap, 0)
    assert [f.instance for f in edited.fruit] == [1]
    assert len(edited.cells) == len(omap.cells) - int(mine.sum())
    assert not np.any(edited.cells.labels == Label.FRUIT)
    tree = read_octree(edited.octree_bt)
    assert np.all(tree.getLabels(omap.cells.centres[mine]) == 0)          # freed in the blob
    assert np.all(tree.getLabels(omap.cells.centres[~mine]) == 1)         # everything else still occupied
    assert omap.cells is before_cells and omap.octree_bt == before_bt and len(omap.fruit) == 2
    with pytest.raises(KeyError):
        remove_fruit(omap, 7)


# ---------------------------------------------------------------------------------------- bad input

def _state(builder):
    return (builder.fusion.tree.write(), builder.fusion.frames, sum(len(p) for p in builder._points),
            len(builder._origins))


@pytest.fixture
def mapped_builder():
    builder = ObstacleMapBuilder()
    builder.insert(cast_scene(ORIGIN, stems=[(0.0, 0.6)]))
    return builder


def test_refused_clouds_leave_the_map_and_the_builder_unchanged(mapped_builder):
    builder = mapped_builder
    before = _state(builder)
    good = cast_scene(ORIGIN, stems=[(0.0, 0.6)])
    wall_cell = good.points[good.labels == Label.OTHER][0].astype(np.float64)
    assert builder.fusion.log_odds_at(wall_cell)[0] >= 0
    bad = [
        (cast_scene(ORIGIN, frame="camera"), InvalidMessage, "frame_id"),
        (LabelledCloud(Header(0, "world"), good.points, good.colours, good.labels, good.instances, wall_cell),
         MappingError, "occupied cell"),
        (LabelledCloud(Header(0, "world"), np.concatenate([good.points, [[0.0, 40.0, 0.9]]]).astype(np.float32),
                       np.zeros((len(good) + 1, 3), np.uint8), np.zeros(len(good) + 1, np.uint8),
                       np.full(len(good) + 1, -1, np.int32), ORIGIN), MappingError, r"1 of \d+ points are farther"),
        (LabelledCloud(Header(0, "world"), good.points, good.colours, good.labels, good.instances,
                       np.array([400.0, 0.0, 0.0])), MappingError, "outside the octree"),
    ]
    for cloud, kind, reason in bad:
        with pytest.raises(kind, match=reason):
            builder.insert(cloud)
        assert _state(builder) == before


def test_empty_and_all_invalid_frames_are_a_no_op(mapped_builder):
    from harvest.perception.rgbd_cloud import rgbd_to_cloud
    from harvest.perception.types import CameraModel, RgbdFrame

    builder = mapped_builder
    before = _state(builder)
    empty = LabelledCloud(Header(0, "world"), np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8),
                          np.zeros(0, np.uint8), np.zeros(0, np.int32), ORIGIN)
    assert builder.fusion.insert(empty) == 0
    builder.insert(empty)
    cam = CameraModel(Header(0, "cam"), 64, 48, 50.0, 50.0, 31.5, 23.5, np.eye(4))
    frame = RgbdFrame(Header(0, "cam"), cam, np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.float32))
    builder.insert(rgbd_to_cloud(frame))
    assert _state(builder) == before


def test_nan_points_are_refused_by_the_message_itself():
    pts = np.array([[0.0, 0.5, np.nan]], np.float32)
    with pytest.raises(InvalidMessage, match="non-finite"):
        LabelledCloud(Header(0, "world"), pts, np.zeros((1, 3), np.uint8), np.zeros(1, np.uint8),
                      np.full(1, -1, np.int32), ORIGIN)


def test_read_octree_round_trips_and_refuses_corrupt_blobs():
    fusion = OctomapFusion()
    fusion.insert(cast_scene(ORIGIN, stems=[(0.0, 0.6)]))
    bt = fusion.to_bytes()
    tree = read_octree(bt)
    assert tree.size() > 1000 and tree.getResolution() == pytest.approx(RES)
    cases = [
        (bt[: len(bt) // 2], "corrupt"),
        (bt[:-3], "corrupt"),
        (bt[:120], "no 'data' line"),
        (b"not an octree at all", "not an OctoMap binary tree"),
        (bt.replace(b"id OcTree", b"id ColorOcTree", 1), "tree type"),
        (bt.replace(b"res 0.01", b"res nan", 1), "resolution"),
        ("a string", "must be bytes"),
    ]
    for blob, reason in cases:
        with pytest.raises(MappingError, match=reason):
            read_octree(blob)


def test_after_the_stem_moves_the_primitives_and_the_collision_world_follow():
    """The map, not just the octree: primitives are fitted to the points whose cells the map still holds,
    so after the move (9 re-observations) the stem primitive stands at the new place, the removed fruit is
    gone, and the collision world blocks the new stem position and no longer the old one."""
    from harvest.mapping.collision_scene import CollisionScene

    old_stem, new_stem, fruit = (0.0, 0.6), (0.05, 0.6), (-0.12, 0.55, 0.9)
    builder = ObstacleMapBuilder()
    for dx in (-0.05, 0.0, 0.05, -0.05, 0.0, 0.05):
        builder.insert(cast_scene(ORIGIN + np.array([dx, 0.0, 0.0]), stems=[old_stem], fruit=[fruit]))
    before = builder.build(0)

    def stem_x(omap):
        return sorted(round(float(s.points[:, 0].mean()), 3) for s in omap.stems)

    at = {name: np.array([[x, 0.6, z] for z in np.linspace(0.75, 1.05, 7)]) for name, x in
          (("old", old_stem[0]), ("new", new_stem[0]))}
    scene = CollisionScene(before)
    assert stem_x(before) and abs(stem_x(before)[0] - old_stem[0]) < 0.006 and len(before.fruit) == 1
    assert scene.contains(at["old"]).all() and not scene.contains(at["new"]).any()
    for _ in range(VIEWS_TO_CLEAR):
        for dx in (-0.05, 0.0, 0.05):
            builder.insert(cast_scene(ORIGIN + np.array([dx, 0.0, 0.0]), stems=[new_stem]))
    after = builder.build(1)
    scene = CollisionScene(after)
    assert len(after.stems) == 1 and abs(stem_x(after)[0] - new_stem[0]) < 0.006, stem_x(after)
    assert len(after.fruit) == 0
    assert scene.contains(at["new"]).all() and not scene.contains(at["old"]).any()


def test_clouds_with_and_without_free_beams_share_one_compiled_kernel():
    """Message arrays are read-only; handed to numba as they are, a cloud without free beams would compile a
    second kernel (seconds, in the middle of a scan) beside the one warm-up compiled."""
    from harvest.mapping import octomap_fusion

    fusion = OctomapFusion()
    with_beams = cast_scene(ORIGIN, stems=[(0.0, 0.6)])
    fusion.insert(with_beams)
    beams = LabelledCloud(with_beams.header, with_beams.points[:10], with_beams.colours[:10], with_beams.labels[:10],
                          with_beams.instances[:10], with_beams.sensor_origin,
                          np.array([[0.3, 0.9, 0.9]], np.float32))
    fusion.insert(beams)
    assert len(octomap_fusion._integrate.signatures) == 1, octomap_fusion._integrate.signatures
