"""The planning problems the benches and studies share: fruit of seeded sweet-pepper rows with their Bac 2015
goal configuration, planned from the fixed start, where the straight joint-space line is blocked."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np

__all__ = ["PlanningProblem", "planning_problems", "problems"]


@dataclass(frozen=True)
class PlanningProblem:
    """One problem: plan ``start`` → ``goal`` for ``arm`` on ``checker`` (the fast checker of the map planned
    on, at the goal's rail position, the target left out). ``truth`` is the FCL reference on the row's true
    primitives at the same rail position with the true target left out, when the map planned on is a
    perceived one (a path is then only a success if it is free in the true row), else None."""

    arm: object
    checker: object
    start: np.ndarray
    goal: np.ndarray
    truth: object = None


def planning_problems(seed: int, runs: int) -> Iterator[tuple]:
    """Yield (arm, checker, start, goal) of ``runs`` non-trivial problems on the true maps of rows seeded by
    ``seed`` (see :func:`problems`)."""
    for p in problems(seed, runs):
        yield p.arm, p.checker, p.start, p.goal


def problems(seed: int, runs: int, map_source: str = "truth") -> Iterator[PlanningProblem]:
    """``runs`` non-trivial problems from rows seeded by ``seed``, planned on the row's true primitives
    (``map_source="truth"``) or on the map the simulated camera builds of it (``"perceived"``: the goal is
    searched for the map fruit matched to each true fruit; the camera's noise has its own stream, so the
    rows are the same in both).

    The checker is the fast one at the goal's rail position, ignoring the target fruit, over one scene per
    row (built once, as the pipeline does).
    """
    from harvest.mapping.collision_scene import CollisionScene, CollisionSceneConfig
    from harvest.planning.collision import FclChecker
    from harvest.planning.crops_arm import build_crops_arm
    from harvest.planning.fast_collision import FastChecker
    from harvest.planning.goal_configuration import home_configuration
    from harvest.planning.goal_search import GoalSearch
    from harvest.sim.crop_row import CropRowConfig, generate_crop_row

    if map_source not in ("truth", "perceived"):
        raise ValueError(f"map_source: must be 'truth' or 'perceived', got {map_source!r}")
    arm = build_crops_arm()
    home = home_configuration(arm)
    rng = np.random.default_rng(seed)
    sense_rng = np.random.default_rng([seed, 2])
    scene_config = CollisionSceneConfig(inflation=0.01)
    found = 0
    for _ in range(50 * runs):
        row = generate_crop_row(CropRowConfig(n_fruit=6), rng)
        truth_scene = CollisionScene(row.as_obstacle_map(), scene_config)
        targets = dict(enumerate(row.fruit))
        scene, truth = truth_scene, None
        if map_source == "perceived":
            from harvest.experiments.perceived_maps import match_targets, sense_row

            sensed = sense_row(row, sense_rng)
            scene = CollisionScene(sensed.obstacle_map, scene_config)
            targets = match_targets(sensed.obstacle_map.fruit, row.fruit)
            truth = FclChecker(arm, truth_scene, 0.0)
        search = GoalSearch(arm, scene)
        for i, true_fruit in enumerate(row.fruit):
            fruit = targets.get(i)
            if fruit is None:
                continue
            result = search.search(fruit, rng, start=home)
            if not result.found:
                continue
            goal = result.goal
            checker = FastChecker(arm, scene, goal.rail_position, search.config.checker, fast_arm=search.fast_arm,
                                  fast_scene=search.fast_scene, skip_fruit=fruit.instance)
            if checker.segment_free(home, goal.q, 0.01):
                continue
            if truth is not None:
                truth = FclChecker(arm, truth_scene, goal.rail_position, exclude_fruit=true_fruit.instance)
            yield PlanningProblem(arm, checker, home, goal.q, truth)
            found += 1
            if found == runs:
                return
