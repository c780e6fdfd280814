"""write_binary against octomap-python's own writeBinary: byte for byte, and OctoMap reads it back.

The reference tree holds the cells as OctoMap's updates make it: ``updateNodes`` at the cells' centres with
their log-odds (one batch per value, not lazy), ``updateInnerOccupancy``, then ``writeBinary``.
"""
import numpy as np
import octomap
import pytest

from harvest.core.header import Header
from harvest.mapping import octree_binary
from harvest.mapping.octomap_fusion import OctomapFusion, _known, _unpack, read_octree
from harvest.mapping.octree_binary import write_binary
from harvest.perception.types import Label, LabelledCloud

RES = 0.01
OFFSET = 32768
#: Values an OctoMap cell takes (clamped at about −2 and 3.5), both states and the threshold itself.
VALUES = np.float32([-2.0, -1.2, -0.4, 0.0, 0.4, 0.85, 1.7, 3.5])


def reference_tree(keys, log_odds, res=RES, occupancy_thres=None):
    tree = octomap.OcTree(res)
    if occupancy_thres is not None:
        tree.setOccupancyThres(occupancy_thres)
    keys = np.asarray(keys, np.int64).reshape(-1, 3)
    log_odds = np.asarray(log_odds, np.float32)
    for value in np.unique(log_odds):
        sel = log_odds == value
        tree.updateNodes(np.ascontiguousarray((keys[sel] - OFFSET + 0.5) * res), float(value), False)
    tree.updateInnerOccupancy()
    return tree


def reference(keys, log_odds, res=RES, occupancy_thres=None):
    """(OctoMap's writeBinary bytes, leaves of the tree it wrote)."""
    tree = reference_tree(keys, log_odds, res, occupancy_thres)
    data = bytes(tree.writeBinary())   # converts to max likelihood and prunes: count leaves after
    return data, tree.getNumLeafNodes()


def check(keys, log_odds, res=RES, occupancy_thres=None):
    """write_binary equals OctoMap's bytes, and OctoMap reads it back with the same number of leaves."""
    want, leaves = reference(keys, log_odds, res, occupancy_thres)
    thr = 0.0 if occupancy_thres is None else _thres_log(occupancy_thres)
    got = write_binary(np.asarray(keys, np.int64).reshape(-1, 3), np.asarray(log_odds, np.float32), res, thr)
    assert got[:200].split(b"data\n")[0] == want[:200].split(b"data\n")[0]   # the header first: a clear diff
    assert got == want
    back = octomap.OcTree(res)
    assert back.readBinary(got)
    assert back.size() == int(got.split(b"size ")[1].split(b"\n")[0])
    assert back.getNumLeafNodes() == leaves
    return got


def _thres_log(prob):
    tree = octomap.OcTree(RES)
    tree.setOccupancyThres(prob)
    return tree.getOccupancyThresLog()


def cube(corner, edge):
    axes = [np.arange(c, c + edge) for c in corner]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def test_keys_are_octomaps_octree_keys():
    tree = octomap.OcTree(RES)
    coords = np.array([[0.0, -0.0, 0.004], [-0.001, 0.011, -0.01], [-327.675, 327.675, 12.3456], [1.5, -2.25, 0.07]])
    for c in coords:
        k = tree.coordToKey(c)
        assert [k[0], k[1], k[2]] == (np.floor(c / RES).astype(np.int64) + OFFSET).tolist()


def test_random_sparse_cells():
    rng = np.random.default_rng(0)
    keys = np.unique(rng.integers(OFFSET - 300, OFFSET + 300, (4000, 3)), axis=0)
    check(keys, rng.choice(VALUES, len(keys)))
    check(keys, rng.uniform(-2, 3.5, len(keys)).astype(np.float32))   # (nearly) all values distinct


def test_many_distinct_values_take_the_argsort_path(monkeypatch):
    rng = np.random.default_rng(1)
    keys = np.unique(rng.integers(OFFSET - 40, OFFSET + 40, (6000, 3)), axis=0)
    lo = rng.choice(VALUES, len(keys))
    blocks = cube((OFFSET, OFFSET, OFFSET), 8)   # also blocks pruned on equal values
    keys = np.concatenate([keys[~np.isin(keys @ [1 << 32, 1 << 16, 1], blocks @ [1 << 32, 1 << 16, 1])], blocks])
    lo = np.concatenate([lo[: len(keys) - len(blocks)], np.full(len(blocks), -2.0, np.float32)])
    fast = check(keys, lo)
    monkeypatch.setattr(octree_binary, "_ID_BITS", 2)   # fewer ids than values: the fallback
    assert write_binary(keys, lo, RES) == fast


@pytest.mark.parametrize("edge", [2, 4, 16])
@pytest.mark.parametrize("value", [-2.0, 3.5])
def test_aligned_uniform_cubes_prune_to_one_leaf(edge, value):
    keys = cube((OFFSET - 32, OFFSET + 16, OFFSET), edge)
    got = check(keys, np.full(len(keys), value, np.float32))
    # the path from the root to the cube's node, then the cube as one leaf
    assert b"size %d\n" % (1 + 16 - int(np.log2(edge))) in got


@pytest.mark.parametrize("edge", [2, 4, 16])
def test_cubes_of_one_state_but_different_values_and_with_one_cell_different(edge):
    rng = np.random.default_rng(edge)
    keys = cube((OFFSET, OFFSET - edge, OFFSET + 3 * edge), edge)
    free = rng.choice(VALUES[VALUES < 0], len(keys))
    check(keys, free)                                   # prunes to one leaf after max likelihood
    check(keys, rng.choice(VALUES[VALUES >= 0], len(keys)))
    one_off = free.copy()
    one_off[len(keys) // 3] = 0.85
    check(keys, one_off)                                # does not prune above that cell
    check(keys[1:], free[1:])                           # one cell missing: no pruning above it either


def test_unaligned_and_nested_blocks():
    rng = np.random.default_rng(3)
    keys = np.concatenate([cube((OFFSET - 5, OFFSET + 3, OFFSET - 9), 11), cube((OFFSET + 64, OFFSET, OFFSET), 32)])
    lo = np.where(keys[:, 2] % 4 < 2, -2.0, 3.5).astype(np.float32)   # slabs: 2³ cubes prune, 4³ do not
    check(keys, lo)
    lo[rng.integers(0, len(keys), 50)] = -0.4
    check(keys, lo)


def test_pruning_stops_at_the_first_depth_where_it_collapses_nothing():
    # A 4³ cube of eight 2³ octants, each of one exact value (so pruned by the updates already), all free but
    # of different values: OctoMap's prune() collapses nothing at depth 15 and stops, leaving the cube's node
    # inner with eight free leaves although they agree.
    keys = cube((OFFSET, OFFSET, OFFSET), 4)
    octant = (keys[:, 0] // 2 % 2) + 2 * (keys[:, 1] // 2 % 2) + 4 * (keys[:, 2] // 2 % 2)
    lo = (-2.0 + 0.1 * octant).astype(np.float32)
    assert b"size 23\n" in check(keys, lo)   # root + 13 path nodes + the cube's node + its 8 leaves
    # With a 2³ elsewhere that prune() collapses at depth 15, it goes on to depth 14 and collapses the cube.
    other = cube((OFFSET - 100, OFFSET - 100, OFFSET - 100), 2)
    check(np.concatenate([keys, other]), np.concatenate([lo, np.float32([-2.0, -1.2] * 4)]))


def test_negative_and_positive_coordinates_with_mixed_states():
    rng = np.random.default_rng(4)
    keys = cube((OFFSET - 8, OFFSET - 8, OFFSET - 8), 16)   # straddles 0 on each axis (the root's children)
    check(keys, rng.choice(VALUES, len(keys)))
    far = np.array([[0, 0, 0], [65535, 65535, 65535], [0, 65535, 32768], [32767, 32768, 1], [65535, 0, 0]])
    check(far, np.float32([-2.0, 3.5, 0.85, -0.4, 0.0]))


def test_log_odds_at_the_threshold_are_occupied():
    keys = cube((OFFSET, OFFSET, OFFSET), 2)
    for lo in ([0.0] * 8, [-0.0] * 4 + [0.0] * 4, [0.0] * 7 + [-1e-7], [1e-7] * 8, [-1e-7] * 8):
        check(keys, np.float32(lo))
    thr = _thres_log(0.7)   # a float32 threshold: exactly at it, and one float below
    at, below = np.float32(thr), np.nextafter(np.float32(thr), np.float32(-1))
    check(keys, np.float32([at] * 8), occupancy_thres=0.7)
    check(keys, np.float32([at] * 4 + [below] * 4), occupancy_thres=0.7)
    check(keys, np.float32([below] * 8), occupancy_thres=0.7)


def test_one_cell_and_no_cells():
    check(np.array([[OFFSET, OFFSET - 1, OFFSET + 7]]), np.float32([0.85]))
    check(np.array([[OFFSET, OFFSET, OFFSET]]), np.float32([-0.4]))
    empty = write_binary(np.zeros((0, 3), np.int64), np.zeros(0, np.float32), RES)
    assert empty == bytes(octomap.OcTree(RES).writeBinary())
    assert empty.endswith(b"size 0\nres 0.01\ndata\n")


@pytest.mark.parametrize("res", [0.01, 0.05, 0.1, 1 / 3, 0.0125, 0.123456789, 2.0, 1e-5, 1234567.0])
def test_resolution_is_written_as_a_cpp_stream_writes_a_double(res):
    empty = write_binary(np.zeros((0, 3), np.int64), np.zeros(0, np.float32), res)
    assert empty == bytes(octomap.OcTree(res).writeBinary())
    check(np.array([[OFFSET + 1, OFFSET - 2, OFFSET + 3]]), np.float32([1.0]), res=res)


def test_a_map_sized_set_of_cells():
    # ~200k cells in a 1 m box: free space at the clamp (prunes), surfaces occupied, some cells seen less.
    rng = np.random.default_rng(5)
    box = cube((OFFSET - 50, OFFSET - 50, OFFSET), 100)
    dist = np.linalg.norm(box - [OFFSET, OFFSET - 50, OFFSET], axis=1)
    shell = (dist > 40) & (dist < 60)
    keys = box[shell]
    lo = np.full(len(keys), -2.0, np.float32)
    lo[dist[shell] > 57] = 3.5
    seen_less = rng.random(len(keys)) < 0.1
    lo[seen_less] = rng.choice(VALUES, int(seen_less.sum()))
    assert 150_000 < len(keys) < 300_000
    got = check(keys, lo)
    assert int(got.split(b"size ")[1].split(b"\n")[0]) < len(keys)   # pruned


def test_the_fusion_store_writes_what_to_bytes_writes():
    fusion = OctomapFusion()
    rng = np.random.default_rng(6)
    origin = np.array([0.0, -0.3, 0.5])
    wall = np.stack([rng.uniform(-0.3, 0.3, 4000), np.full(4000, 0.6), rng.uniform(0.2, 0.8, 4000)], 1)
    for shift in (0.0, 0.013):
        pts = (wall + [shift, shift, 0]).astype(np.float32)
        n = len(pts)
        fusion.insert(LabelledCloud(Header(0, "world"), pts, np.zeros((n, 3), np.uint8),
                                    np.full(n, Label.OTHER, np.uint8), np.full(n, -1, np.int32), origin))
    packed, values = _known(fusion._store)
    got = write_binary(_unpack(packed), values, fusion.config.resolution_m, fusion.tree.getOccupancyThresLog())
    assert got == fusion.to_bytes() == _tree_binary(fusion)   # to_bytes no longer builds the tree: OctoMap's own
    assert read_octree(got).getNumLeafNodes() == read_octree(fusion.to_bytes()).getNumLeafNodes()


def _tree_binary(fusion) -> bytes:
    """What OctoMap itself writes for the fusion's tree (a copy, as writeBinary prunes what it writes)."""
    copy = octomap.OcTree.read(fusion.tree.write())
    return bytes(copy.writeBinary())


def _tree_occupied_leaves(fusion):
    """Centres and sizes of the occupied leaves, walked in OctoMap's own leaf iterator over the built tree."""
    tree = fusion.tree
    leaves = [(leaf.getCoordinate(), leaf.getSize()) for leaf in tree.begin_leafs() if tree.isNodeOccupied(leaf)]
    return (np.asarray([c for c, _ in leaves], np.float64).reshape(-1, 3), np.asarray([s for _, s in leaves]))


def test_a_scanned_map_from_the_store_equals_octomaps_tree_leaf_for_leaf_and_byte_for_byte():
    """The reference session's clouds fused: the map's .bt body and its occupied cells (merged leaves of
    2 cm and more included, in the iterator's order) come from the store exactly as from the built tree."""
    from harvest.bridge import keys
    from harvest.recordings.reader import read_messages

    from reference_sessions import DEMO_REFERENCE

    fusion = OctomapFusion()
    for _, _, cloud in read_messages(DEMO_REFERENCE, topics=[keys.labelled_cloud()]):
        fusion.insert(cloud)
    cells = fusion.occupied_cells()
    centres, sizes = _tree_occupied_leaves(fusion)
    assert len(cells.centres) > 1000 and (sizes > fusion.config.resolution_m).any()   # merged leaves exist
    np.testing.assert_array_equal(cells.centres, centres)
    np.testing.assert_array_equal(cells.sizes, sizes)
    assert fusion.to_bytes() == _tree_binary(fusion)


def test_bad_input_is_refused():
    keys = np.array([[OFFSET, OFFSET, OFFSET], [OFFSET, OFFSET, OFFSET + 1]])
    with pytest.raises(ValueError, match="distinct"):
        write_binary(np.array([[1, 2, 3], [1, 2, 3]]), np.float32([0, 1]), RES)
    with pytest.raises(ValueError, match="0..65535"):
        write_binary(np.array([[1, 2, 3], [1, 65536, 3]]), np.float32([0, 1]), RES)
    with pytest.raises(ValueError, match="0..65535"):
        write_binary(np.array([[1, -1, 3]]), np.float32([0]), RES)
    with pytest.raises(ValueError, match="finite"):
        write_binary(keys, np.float32([0, np.nan]), RES)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        write_binary(keys[:, :2], np.float32([0, 1]), RES)
    with pytest.raises(ValueError, match="integers"):
        write_binary(keys.astype(float), np.float32([0, 1]), RES)
    with pytest.raises(ValueError, match="resolution"):
        write_binary(keys, np.float32([0, 1]), 0.0)
