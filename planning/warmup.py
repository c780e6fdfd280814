"""Compile the numba kernels once (they are cached on disk next to their modules), so the first goal
search, plan or segmented frame of a session does not pay tens of seconds of JIT compilation. Run by
``./dev`` after installing: ``python -m harvest.planning.warmup``."""
from __future__ import annotations

import time

import numpy as np


def warm_up() -> float:
    """Exercise IK (pose and position-only), FK and the checker entry points on a tiny scene; returns the
    seconds it took."""
    from harvest.core.header import Header
    from harvest.mapping.collision_scene import CollisionScene
    from harvest.mapping.types import CylinderChain, FruitPrimitive, FruitSide, ObstacleMap
    from harvest.perception.types import Label
    from harvest.planning.crops_arm import build_crops_arm
    from harvest.planning.fast_collision import FastChecker
    from harvest.planning.goal_configuration import home_configuration
    from harvest.planning.goal_search import GoalSearch
    from harvest.planning.ik import position_ik_towards

    t0 = time.perf_counter()
    arm = build_crops_arm()
    stem = CylinderChain(Label.STEM, 0, np.array([[0.5, 0.65, 0.2], [0.5, 0.65, 1.6]]), 0.006)
    fruit = FruitPrimitive(0, np.array([0.5, 0.58, 0.9]), 0.08, 0.1, 0.0, FruitSide.FRONT, 0)
    omap = ObstacleMap(Header(0, "world"), b"", 0.01, (stem,), (), (fruit,))
    scene = CollisionScene(omap)
    GoalSearch(arm, scene).search(fruit, np.random.default_rng(0))
    checker = FastChecker(arm, scene, 0.0)
    home = home_configuration(arm)
    checker.is_free(home)
    checker.check_batch(np.stack([home, home]))
    checker.check(home)
    position_ik_towards(checker.fast_arm.chain, home, fruit.centre, home, iterations=2, tolerance_m=0.01,
                        null_space_gain=0.3, max_move=0.5)
    _warm_up_fusion()
    from harvest.perception.learned_segmenter import warm_up as warm_up_segmentation

    warm_up_segmentation()      # the segmentation paths' kernels (cloud, features, clustering, fits)
    return time.perf_counter() - t0


def _warm_up_fusion() -> None:
    """The map fusion's ray-casting kernels (mapping/octomap_fusion.py): a tiny cloud with a free beam."""
    from harvest.core.header import Header
    from harvest.mapping.octomap_fusion import OctomapFusion
    from harvest.perception.types import Label, LabelledCloud

    pts = np.array([[0.5, 0.6, 0.9], [0.52, 0.6, 0.9]], np.float32)
    cloud = LabelledCloud(Header(0, "world"), pts, np.zeros((2, 3), np.uint8), np.full(2, int(Label.STEM), np.uint8),
                          np.full(2, -1, np.int32), np.array([0.5, -0.25, 0.9]),
                          np.array([[0.6, 1.0, 0.9]], np.float32))
    fusion = OctomapFusion()
    fusion.insert(cloud)
    fusion.occupied_cells()


if __name__ == "__main__":
    print(f"[dev] numba kernels ready ({warm_up():.1f} s)")
