"""The planning problems the benches and studies share: fruit of seeded sweet-pepper rows with their Bac 2015
goal configuration, planned from the fixed start, where the straight joint-space line is blocked; and their
perturbed instances (Chen 2023 §3.1: the obstacles re-placed at random at each planning, the problem kept
feasible).

Row perturbation (:class:`StemShift`): each stem other than the target's is moved rigidly, with its support
wire and its fruit, by an offset drawn uniformly in a horizontal disc of ``ROW_SHIFT_M``. Departures from
Chen's "within a 0.1 m neighbourhood", with their reasons: the disc is horizontal because a stem is rooted
in the slab and hangs from its wire (a vertical shift would only slide it along itself); its radius is
smaller (``ROW_SHIFT_M``) because stems stand 0.1–0.3 m apart (Bac 2015 §4), so 0.1 m would let stems
cross and fruit interpenetrate; and the target's stem stays put, with the target, because the goal
configuration was searched for the fruit beside that stem. A perturbation whose start or goal collides
(fast checker or FCL), or for which the feasibility oracle finds no path (:class:`PerturbationConfig`), is
redrawn, up to ``PerturbationConfig.max_draws`` times; after that the nominal scene is planned on, and the
counts are reported.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Iterator

import numpy as np

__all__ = ["PlanningProblem", "PerturbationConfig", "PerturbedProblem", "StemShift", "ROW_SHIFT_M",
           "make_problem", "perturbed", "planning_problems", "problems"]

#: Row perturbation radius (m): horizontal shift of each neighbouring stem (see the module docstring for why
#: it is below Chen 2023 §3.1's 0.1 m). ASSUMPTION.
ROW_SHIFT_M = 0.05
#: Inflation of every cylinder of the problems' scenes (m): the safety zone the pipeline plans with.
SCENE_INFLATION_M = 0.01


@dataclass(frozen=True)
class PlanningProblem:
    """One problem: plan ``start`` → ``goal`` for ``arm`` on ``checker`` (the fast checker of the map planned
    on, at the goal's rail position, the target left out). ``truth`` is the FCL reference on the row's true
    primitives at the same rail position with the true target left out, when the map planned on is a
    perceived one (a path is then only a success if it is free in the true row), else None.

    Fields added for the fair bench (issue #13), all defaulted so positional construction still works:
    ``fcl``, the FCL checker on the scene planned on (same rail position, target left out), for the bench's
    final dense check; ``obstacle_map``, ``scene_config`` and ``target`` (fruit instance left out), from
    which a perturbed scene is rebuilt; ``perturb``, a callable (map, rng) → map that re-places the
    obstacles, with a ``radius_m`` attribute for reports (None: the scene is not perturbed, e.g. a
    perceived map); ``label``, e.g. "row 3 fruit 2".
    """

    arm: object
    checker: object
    start: np.ndarray
    goal: np.ndarray
    truth: object = None
    fcl: object = None
    obstacle_map: object = None
    scene_config: object = None
    target: int = -1
    perturb: Callable | None = None
    label: str = ""


@dataclass(frozen=True, slots=True)
class PerturbationConfig:
    """How perturbed instances are drawn: ``max_draws`` perturbations tried before the nominal scene is kept;
    ``enabled`` False plans every repeat on the nominal scene (only the planners' seeds change).

    ``feasibility_iterations``: Chen 2023 §3.1 keeps every perturbed problem feasible, i.e. a path exists;
    free start and goal do not show that. So a draw is kept only when a feasibility oracle finds a path: one
    RRT-Connect stage at ε ``feasibility_epsilon`` (Bac's finest) with this many iterations, about 13× Bac's
    1500 (0: no oracle, only start and goal checked). Its budget is iterations; ``feasibility_cap_s`` is a
    wall-clock safety cap. Known bias, named: a problem only an other kind of planner could solve would be
    redrawn; with ~13× the iteration budget the planners get, such problems should be rare.
    """

    max_draws: int = 20
    enabled: bool = True
    feasibility_iterations: int = 20_000
    feasibility_epsilon: float = 0.03
    feasibility_cap_s: float = 30.0

    def __post_init__(self):
        if int(self.max_draws) < 1:
            raise ValueError(f"PerturbationConfig.max_draws: must be >= 1, got {self.max_draws}")
        if int(self.feasibility_iterations) < 0:
            raise ValueError(f"PerturbationConfig.feasibility_iterations: must be >= 0, got "
                             f"{self.feasibility_iterations}")


@dataclass(frozen=True)
class PerturbedProblem:
    """A problem instance for one repeat: ``redraws`` perturbations were rejected (start or goal collided)
    before this one; ``nominal`` True when the nominal scene is planned on (no perturbation asked for, or
    every draw rejected); ``straight_line_free`` when the perturbed scene left the straight line free."""

    problem: PlanningProblem
    redraws: int
    nominal: bool
    straight_line_free: bool
    infeasible_redraws: int = 0      # of ``redraws``: start and goal free, but the oracle found no path


@dataclass(frozen=True, slots=True)
class StemShift:
    """Row perturbation (module docstring): every stem but ``keep_stem`` moved with its wire and fruit by a
    uniform offset in a horizontal disc of ``radius_m``; ``keep_fruit`` (the target) never moves."""

    radius_m: float = ROW_SHIFT_M
    keep_stem: int = -1
    keep_fruit: int = -1

    def __post_init__(self):
        if not np.isfinite(self.radius_m) or self.radius_m < 0:
            raise ValueError(f"StemShift.radius_m: must be >= 0 m, got {self.radius_m}")

    def __call__(self, omap, rng: np.random.Generator):
        from harvest.mapping.types import CylinderChain

        offsets: dict[int, np.ndarray] = {}
        for stem in omap.stems:            # one draw per stem, in map order: the same rng gives the same scene
            r = self.radius_m * np.sqrt(rng.uniform())
            a = rng.uniform(0.0, 2 * np.pi)
            offsets[stem.instance] = (np.zeros(3) if stem.instance == self.keep_stem
                                      else np.array([r * np.cos(a), r * np.sin(a), 0.0]))
        bottoms = np.array([s.points[0, :2] for s in omap.stems]).reshape(-1, 2)

        def owner(points: np.ndarray) -> int:
            """The stem a wire is twisted round: the one whose foot is nearest the wire's."""
            if not len(bottoms):
                return -1
            return omap.stems[int(np.argmin(np.linalg.norm(bottoms - points[0, :2], axis=1)))].instance

        def moved(chain, d):
            return CylinderChain(chain.label, chain.instance, chain.points + d, chain.radius)

        zero = np.zeros(3)
        stems = tuple(moved(s, offsets[s.instance]) for s in omap.stems)
        wires = tuple(moved(w, offsets.get(owner(w.points), zero)) for w in omap.wires)
        fruit = tuple(f if f.instance == self.keep_fruit else
                      replace(f, centre=f.centre + offsets.get(f.stem_instance, zero)) for f in omap.fruit)
        return replace(omap, stems=stems, wires=wires, fruit=fruit)


def make_problem(arm, obstacle_map, scene_config, rail_position: float, target: int, start: np.ndarray,
                 goal: np.ndarray, *, label: str = "", perturb: Callable | None = None, fast_arm=None,
                 checker_config=None, truth=None) -> PlanningProblem:
    """A problem on ``obstacle_map``: its CollisionScene, the fast checker and the FCL checker at
    ``rail_position`` with fruit ``target`` left out (``fast_arm`` shared when given)."""
    from harvest.mapping.collision_scene import CollisionScene
    from harvest.planning.collision import FclChecker
    from harvest.planning.fast_collision import FastChecker

    scene = CollisionScene(obstacle_map, scene_config)
    checker = FastChecker(arm, scene, rail_position, checker_config, fast_arm=fast_arm, skip_fruit=target)
    fcl = FclChecker(arm, scene, rail_position, exclude_fruit=target)
    return PlanningProblem(arm, checker, np.asarray(start, float), np.asarray(goal, float), truth, fcl,
                           obstacle_map, scene_config, int(target), perturb, label)


def perturbed(problem: PlanningProblem, rng: np.random.Generator,
              config: PerturbationConfig = PerturbationConfig()) -> PerturbedProblem:
    """The instance of ``problem`` for one planning: its obstacles re-placed by ``problem.perturb`` until the
    start and the goal are free on both the fast checker and FCL (Chen 2023 §3.1 keeps every problem
    feasible), at most ``config.max_draws`` draws; the nominal problem when none is asked for or all fail."""
    if problem.perturb is None or problem.obstacle_map is None or not config.enabled:
        return PerturbedProblem(problem, 0, True, False)
    checker = problem.checker
    infeasible = 0
    for draw in range(int(config.max_draws)):
        omap = problem.perturb(problem.obstacle_map, rng)
        oracle_seed = int(rng.integers(1, 2**31))      # drawn every time, so the draws do not depend on it
        p = make_problem(problem.arm, omap, problem.scene_config, checker.rail_position, problem.target,
                         problem.start, problem.goal, label=problem.label, perturb=problem.perturb,
                         fast_arm=checker.fast_arm, checker_config=checker.config, truth=problem.truth)
        if all(c.is_free(q) for c in (p.checker, p.fcl) for q in (p.start, p.goal)):
            if not _feasible(p, oracle_seed, config):
                infeasible += 1
                continue
            p.checker.n_checks = 0           # the feasibility checks are the bench's, not a planner's
            return PerturbedProblem(p, draw, False, bool(p.checker.segment_free(p.start, p.goal, 0.01)), infeasible)
    return PerturbedProblem(problem, int(config.max_draws), True, False, infeasible)


def _feasible(p: PlanningProblem, seed: int, config: PerturbationConfig) -> bool:
    """Whether the oracle of ``config`` (one RRT-Connect stage, iteration budget) finds a path for ``p``."""
    if config.feasibility_iterations <= 0:
        return True
    from harvest.planning.bi_rrt import BiRrtConfig, plan_bi_rrt
    from harvest.planning.types import PlanStatus

    oracle = BiRrtConfig(resolutions=(config.feasibility_epsilon,), max_iterations=int(config.feasibility_iterations),
                         smoother="shortcut", shortcut_attempts=0, stage_timeout_s=config.feasibility_cap_s)
    return plan_bi_rrt(p.arm, p.checker, p.start, p.goal, seed, oracle).status is PlanStatus.SUCCESS


def planning_problems(seed: int, runs: int) -> Iterator[tuple]:
    """Yield (arm, checker, start, goal) of ``runs`` non-trivial problems on the true maps of rows seeded by
    ``seed`` (see :func:`problems`)."""
    for p in problems(seed, runs):
        yield p.arm, p.checker, p.start, p.goal


def problems(seed: int, runs: int, map_source: str = "truth", row_shift_m: float = ROW_SHIFT_M
             ) -> Iterator[PlanningProblem]:
    """``runs`` non-trivial problems from rows seeded by ``seed``, planned on the row's true primitives
    (``map_source="truth"``) or on the map the simulated camera builds of it (``"perceived"``: the goal is
    searched for the map fruit matched to each true fruit; the camera's noise has its own stream, so the
    rows are the same in both).

    The checker is the fast one at the goal's rail position, ignoring the target fruit, over one scene per
    row (built once, as the pipeline does). Truth problems carry a :class:`StemShift` of ``row_shift_m``
    (0: not perturbed); perceived ones none (moving a sensed map's primitives would part them from the
    true row the path is checked against).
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
    if int(runs) < 1:
        raise ValueError(f"runs: must be >= 1, got {runs}")
    arm = build_crops_arm()
    home = home_configuration(arm)
    rng = np.random.default_rng(seed)
    sense_rng = np.random.default_rng([seed, 2])
    scene_config = CollisionSceneConfig(inflation=SCENE_INFLATION_M)
    found = 0
    for row_index in range(50 * runs):
        row = generate_crop_row(CropRowConfig(n_fruit=6), rng)
        truth_map = row.as_obstacle_map()
        truth_scene = CollisionScene(truth_map, scene_config)
        targets = dict(enumerate(row.fruit))
        scene, omap, truth = truth_scene, truth_map, None
        if map_source == "perceived":
            from harvest.experiments.perceived_maps import match_targets, sense_row

            sensed = sense_row(row, sense_rng)
            omap = sensed.obstacle_map
            scene = CollisionScene(omap, scene_config)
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
            checker.n_checks = 0
            if truth is not None:
                truth = FclChecker(arm, truth_scene, goal.rail_position, exclude_fruit=true_fruit.instance)
            perturb = (StemShift(row_shift_m, fruit.stem_instance, fruit.instance)
                       if map_source == "truth" and row_shift_m > 0 else None)
            fcl = FclChecker(arm, scene, goal.rail_position, exclude_fruit=fruit.instance)
            yield PlanningProblem(arm, checker, home, goal.q, truth, fcl, omap, scene_config, fruit.instance,
                                  perturb, f"row {row_index} fruit {fruit.instance}")
            found += 1
            if found == runs:
                return
