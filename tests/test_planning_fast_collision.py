"""Sphere octrees (Bac 2015 §2.3.1) and the fast batched checker, against FCL."""
import numpy as np
import pytest

from mapping.collision_scene import CollisionScene
from planning.chain import chain_of, fk_batch
from planning.collision import FclChecker
from planning.crops_arm import build_crops_arm, dh_fk, world_T_base
from planning.fast_collision import FastArm, FastChecker, FastScene, HitKind, check_many
from planning.goal_configuration import home_configuration
from mapping.types import ObstacleMap
from perception.header import Header
from planning.sphere_octree import SphereOctreeConfig, build_sphere_octree
from sim.crop_row import CropRowConfig, generate_crop_row


@pytest.fixture(scope="module")
def arm():
    return build_crops_arm()


@pytest.fixture(scope="module")
def dense_scene():
    row = generate_crop_row(CropRowConfig(n_fruit=24), np.random.default_rng(5))
    return row, CollisionScene(row.as_obstacle_map())


def test_batched_fk_matches_independent_dh(arm, rng):
    qs = rng.uniform(arm.lower, arm.upper, (200, 9))
    tcp = fk_batch(chain_of(arm), qs)
    # tcp = frame 9 shifted 0.26 m along its z (the end-effector length)
    for q, t in zip(qs[:50], tcp):
        f9 = dh_fk(q)[-1]
        expected = f9.copy()
        expected[:3, 3] = f9[:3, 3] + 0.26 * f9[:3, 2]
        np.testing.assert_allclose(t, expected, atol=1e-12)


@pytest.mark.parametrize("size", [(0.17, 0.26, 0.11), (0.1275, 0.195, 0.0825), (0.1, 0.1, 0.62)])
def test_sphere_octree_covers_box_within_safety_zone(size, rng):
    tree = build_sphere_octree(np.array(size))
    assert tree.safety_zone <= 0.004
    leaves = tree.leaves
    half = np.array(size) / 2
    # every box point (random + corners) lies in some leaf sphere
    pts = rng.uniform(-half, half, (4000, 3))
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    pts = np.vstack((pts, corners))
    c, r = tree.centre[leaves], tree.radius[leaves]
    covered = np.zeros(len(pts), bool)
    for k in range(0, len(c), 2048):
        d = np.linalg.norm(pts[:, None, :] - c[None, k:k + 2048], axis=2)
        covered |= np.any(d <= r[None, k:k + 2048] + 1e-12, axis=1)
    assert covered.all()
    # no sphere point farther than the bound from the box: sample sphere surface points
    dirs = rng.normal(size=(64, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    surf = (c[:, None, :] + r[:, None, None] * dirs[None]).reshape(-1, 3)
    outside = np.linalg.norm(np.maximum(np.abs(surf) - half, 0.0), axis=1)
    assert outside.max() <= 0.004 + 1e-12


def test_paper_octree_has_512_leaves_at_four_levels():
    tree = build_sphere_octree(np.array([0.17, 0.26, 0.11]), SphereOctreeConfig(safety_zone=None))
    assert len(tree.leaves) == 512 and tree.level.max() == 4


def test_fast_checker_is_conservative_against_fcl(arm, dense_scene, rng):
    row, scene = dense_scene
    rail = 0.5 * sum(row.x_range)
    fast, ref = FastChecker(arm, scene, rail), FclChecker(arm, scene, rail)
    qs = rng.uniform(arm.lower, arm.upper, (2500, 9))
    f = fast.check_batch(qs)
    g = np.array([ref.is_free(q) for q in qs])
    assert np.sum(f & ~g) == 0                    # never free where FCL collides
    assert 0 < f.sum() and np.sum(~f & g) < 0.1 * len(qs)   # and not uselessly pessimistic
    assert fast.is_free(home_configuration(arm))


def test_self_collision_exclusions(arm):
    """Bac's excluded pairs (1–3, 5–9, 6–9, 7–9) are never checked; a folded arm self-collides in both."""
    pairs = {(arm.link_boxes[i].link, arm.link_boxes[j].link) for i, j in arm.self_collision_pairs}
    for p in ((1, 3), (5, 9), (6, 9), (7, 9)):
        assert p not in pairs
    assert (1, 4) in pairs and (4, 9) in pairs
    empty = CollisionScene(ObstacleMap(Header(0, "world"), b"", 0.01, (), (), ()))
    q = np.zeros(9)
    q[4] = np.deg2rad(160.0)     # fold the wrist back over link 4
    kind, a, b = check_many(FastArm.build(arm), FastScene.from_scene(empty), q[None], world_T_base(0.0))
    assert not FclChecker(arm, empty, 0.0).is_free(q)
    assert kind[0] == HitKind.SELF
    assert (arm.link_boxes[a[0]].link, arm.link_boxes[b[0]].link) in pairs
