"""A Chen 2023 Fig. 6-style scene: obstacle blocks between the arm's home and a target in front of it.

Chen 2023 §3.1: the arm must approach a specified target from its initial configuration through a scene of
obstacle blocks; "at each planning, the position of each obstacle block is randomly sampled ... in a region
with a neighborhood of 0.1 m radius", and the scenario "ensures that each planning problem has a feasible
solution". Here the arm is the CROPS arm on its rail (``build_crops_arm``), the start is the home
configuration, the target a fruit-sized cylinder at row depth, and the goal configuration the one
:func:`harvest.planning.goal_configuration.find_goal` finds for it on the nominal scene (approach from the
aisle). Each block is a box built of aligned cubes, which the collision world holds as occupied map cells
(FCL: an octree; the fast checker: one circumscribing cylinder per cube).

Departures, with their reasons: the paper gives Fig. 6 as a picture without dimensions, so the block sizes
and places in ``ChenSceneConfig`` are ours (ASSUMPTION), chosen so the straight joint-space line from home
to the goal is blocked while the goal stays reachable; a perturbed block position is uniform in the 0.1 m
ball but rounded to the map resolution (1 cm), so that the FCL octree and the fast checker's cubes hold the
same boxes; a draw that makes the start or goal collide is redrawn (Chen's "ensures a feasible solution").
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from harvest.experiments.problems import SCENE_INFLATION_M, PlanningProblem, make_problem

__all__ = ["ChenSceneConfig", "BlockShift", "chen_obstacle_map", "chen_problem"]

#: Fruit instance of the target in the scene's map.
TARGET_INSTANCE = 0


@dataclass(frozen=True, slots=True)
class ChenSceneConfig:
    """The scene (world frame: x along the rail, y into the crop, z up; m). ASSUMPTION except where cited.

    ``blocks``: (centre (x, y, z), size (x, y, z)) per obstacle block, sizes multiples of ``cube_m``.
    ``neighbourhood_m``: radius of the ball each block is re-placed in at each planning (Chen 2023 §3.1).
    ``cube_m``: edge of the cubes a block is made of (the fast checker circumscribes each with a cylinder,
    so smaller is tighter and slower). ``resolution_m``: the map's cell size; block corners snap to it.
    ``target_*``: the fruit to approach; ``phi_ee``: the approach azimuth (0 = from the aisle);
    ``rail_position_m``: where the platform stands; ``goal_seed``: the goal IK's seed.
    """

    blocks: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = (
        ((0.00, 0.74, 1.00), (0.12, 0.12, 0.12)),    # on the straight line's sweep, behind the target plane
        ((-0.32, 0.58, 1.12), (0.12, 0.08, 0.12)),   # between home and target
        ((0.45, 0.64, 1.20), (0.12, 0.08, 0.08)),    # above the target
        ((0.45, 0.64, 0.80), (0.12, 0.08, 0.08)),    # below the target
        ((0.22, 0.72, 0.96), (0.08, 0.08, 0.16)),    # beside the target, inner side
        ((0.68, 0.64, 1.00), (0.08, 0.08, 0.16)),    # beside the target, outer side
    )
    neighbourhood_m: float = 0.1
    cube_m: float = 0.04
    resolution_m: float = 0.01
    target_centre_m: tuple[float, float, float] = (0.45, 0.62, 1.00)
    target_width_m: float = 0.08
    target_height_m: float = 0.10
    phi_ee: float = 0.0
    rail_position_m: float = 0.0
    inflation_m: float = SCENE_INFLATION_M
    goal_seed: int = 0

    def __post_init__(self):
        if not self.blocks:
            raise ValueError("ChenSceneConfig.blocks: need at least one block")
        for f in ("cube_m", "resolution_m", "target_width_m", "target_height_m"):
            if not getattr(self, f) > 0:
                raise ValueError(f"ChenSceneConfig.{f}: must be > 0, got {getattr(self, f)}")
        if not self.neighbourhood_m >= 0:
            raise ValueError(f"ChenSceneConfig.neighbourhood_m: must be >= 0, got {self.neighbourhood_m}")
        ratio = self.cube_m / self.resolution_m
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"ChenSceneConfig.cube_m: a multiple of resolution_m ({self.resolution_m}), got {self.cube_m}")
        for k, (centre, size) in enumerate(self.blocks):
            if len(centre) != 3 or len(size) != 3:
                raise ValueError(f"ChenSceneConfig.blocks[{k}]: (centre (3,), size (3,)), got {(centre, size)}")
            n = np.asarray(size, float) / self.cube_m
            if np.any(n < 1 - 1e-9) or np.any(np.abs(n - np.round(n)) > 1e-9):
                raise ValueError(f"ChenSceneConfig.blocks[{k}]: size must be multiples of cube_m ({self.cube_m}), "
                                 f"got {size}")


def _block_cells(centres: np.ndarray, config: ChenSceneConfig):
    """OccupiedCells (label OTHER) of the blocks centred at ``centres`` (B, 3): each block's cubes, with the
    block's lower corner snapped to the resolution so its cubes cover whole map cells."""
    from harvest.mapping.types import OccupiedCells
    from harvest.perception.types import Label

    res, cube = config.resolution_m, config.cube_m
    out = []
    for centre, (_, size) in zip(centres, config.blocks):
        size = np.asarray(size, float)
        corner = np.round((centre - 0.5 * size) / res) * res
        n = np.round(size / cube).astype(int)
        idx = np.stack(np.meshgrid(*(np.arange(k) for k in n), indexing="ij"), -1).reshape(-1, 3)
        out.append(corner + (idx + 0.5) * cube)
    c = np.concatenate(out)
    return OccupiedCells(c, np.full(len(c), cube), np.full(len(c), int(Label.OTHER), np.uint8))


def chen_obstacle_map(config: ChenSceneConfig = ChenSceneConfig(), centres: np.ndarray | None = None):
    """The scene's ObstacleMap: the target fruit and the blocks (at ``centres`` (B, 3), default nominal)."""
    from harvest.core.header import Header
    from harvest.mapping.types import FruitPrimitive, FruitSide, ObstacleMap

    c = np.array([b[0] for b in config.blocks], float) if centres is None else np.asarray(centres, float)
    target = FruitPrimitive(TARGET_INSTANCE, np.asarray(config.target_centre_m, float), config.target_width_m,
                            config.target_height_m, config.phi_ee, FruitSide.FRONT, -1)
    return ObstacleMap(Header(0, "world"), b"", config.resolution_m, (), (), (target,), _block_cells(c, config))


@dataclass(frozen=True, slots=True)
class BlockShift:
    """Chen 2023 §3.1's perturbation: every block centre moved uniformly within a ball of ``config.
    neighbourhood_m`` of its nominal place (then snapped to the resolution, see the module docstring)."""

    config: ChenSceneConfig

    @property
    def radius_m(self) -> float:
        """The neighbourhood's radius (m), as :class:`~harvest.experiments.problems.StemShift` names its own."""
        return self.config.neighbourhood_m

    def __call__(self, omap, rng: np.random.Generator):
        c = self.config
        nominal = np.array([b[0] for b in c.blocks], float)
        d = rng.normal(size=nominal.shape)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        d *= c.neighbourhood_m * np.cbrt(rng.uniform(size=(len(nominal), 1)))
        return replace(omap, cells=_block_cells(nominal + d, c))


def chen_problem(config: ChenSceneConfig = ChenSceneConfig()) -> PlanningProblem:
    """The scene's planning problem (home → the goal found on the nominal scene), perturbed by
    :class:`BlockShift`. ValueError when no collision-free goal exists for the target (a bad config)."""
    from harvest.mapping.collision_scene import CollisionSceneConfig
    from harvest.planning.crops_arm import build_crops_arm
    from harvest.planning.goal_configuration import GoalConfig, find_goal, home_configuration
    from harvest.planning.types import GoalStatus

    arm = build_crops_arm()
    home = home_configuration(arm)
    omap = chen_obstacle_map(config)
    scene_config = CollisionSceneConfig(inflation=config.inflation_m)
    nominal = make_problem(arm, omap, scene_config, config.rail_position_m, TARGET_INSTANCE, home, home,
                           label="chen fig. 6")
    goal = find_goal(arm, nominal.checker, omap.fruit[0], config.rail_position_m,
                     np.random.default_rng(config.goal_seed), GoalConfig(phi_ee=config.phi_ee), start=home)
    if goal.status is not GoalStatus.FOUND or not nominal.fcl.is_free(goal.q):
        raise ValueError(f"ChenSceneConfig: no collision-free goal for the target: {goal.reason}")
    return make_problem(arm, omap, scene_config, config.rail_position_m, TARGET_INSTANCE, home, goal.q,
                        label="chen fig. 6", perturb=BlockShift(config), fast_arm=nominal.checker.fast_arm)
