"""A shared planning problem: a fruit whose goal is not reachable in a straight joint-space line from home."""
import numpy as np

from harvest.mapping.collision_scene import CollisionScene, CollisionSceneConfig
from harvest.planning.crops_arm import build_crops_arm
from harvest.planning.fast_collision import FastChecker
from harvest.planning.goal_configuration import find_goal, home_configuration
from harvest.sim.crop_row import CropRowConfig, generate_crop_row


def blocked_problem():
    """(arm, scene without the target, rail position, home, goal q), the straight line home→goal blocked."""
    arm = build_crops_arm()
    home = home_configuration(arm)
    row = generate_crop_row(CropRowConfig(n_fruit=6), np.random.default_rng(0))
    fruit = row.fruit[3]
    scene = CollisionScene(row.as_obstacle_map(), CollisionSceneConfig(inflation=0.01), exclude_fruit=fruit.instance)
    rail = float(fruit.centre[0] - 0.55)
    fast = FastChecker(arm, scene, rail)
    goal = find_goal(arm, fast, fruit, rail, np.random.default_rng(0), start=home)
    assert goal.q.size and not fast.segment_free(home, goal.q, 0.01), "the problem must need planning"
    return arm, scene, rail, home, goal.q
