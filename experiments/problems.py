"""The planning problems the benches and studies share: fruit of seeded sweet-pepper rows with their Bac 2015
goal configuration, planned from the fixed start, where the straight joint-space line is blocked."""
from __future__ import annotations

from typing import Iterator

import numpy as np

__all__ = ["planning_problems"]


def planning_problems(seed: int, runs: int) -> Iterator[tuple]:
    """Yield (arm, checker, start, goal) of ``runs`` non-trivial problems from rows seeded by ``seed``.

    The checker is the fast one at the goal's rail position, ignoring the target fruit, over one scene per
    row (built once, as the pipeline does).
    """
    from harvest.mapping.collision_scene import CollisionScene, CollisionSceneConfig
    from harvest.planning.crops_arm import build_crops_arm
    from harvest.planning.fast_collision import FastChecker
    from harvest.planning.goal_configuration import home_configuration
    from harvest.planning.goal_search import GoalSearch
    from harvest.sim.crop_row import CropRowConfig, generate_crop_row

    arm = build_crops_arm()
    home = home_configuration(arm)
    rng = np.random.default_rng(seed)
    found = 0
    for _ in range(50 * runs):
        row = generate_crop_row(CropRowConfig(n_fruit=6), rng)
        scene = CollisionScene(row.as_obstacle_map(), CollisionSceneConfig(inflation=0.01))
        search = GoalSearch(arm, scene)
        for fruit in row.fruit:
            result = search.search(fruit, rng, start=home)
            if not result.found:
                continue
            goal = result.goal
            checker = FastChecker(arm, scene, goal.rail_position, search.config.checker, fast_arm=search.fast_arm,
                                  fast_scene=search.fast_scene, skip_fruit=fruit.instance)
            if checker.segment_free(home, goal.q, 0.01):
                continue
            yield arm, checker, home, goal.q
            found += 1
            if found == runs:
                return
