"""`harvest study azimuth`: Bac 2015 §5.1–5.3 goal-configuration and path study on a generated sweet-pepper row.

Constrained azimuth (13 angles) and full azimuth (36 angles) over eight robot positions, per fruit of a
seeded row with the ground-truth primitives as the map; Suc_Goal overall and by side, mean φ_Dev by side,
beside the paper's Table 3, Fig. 10 and Fig. 12. With ``--plan``, one bi-RRT attempt from the start
configuration to each goal found (:func:`plan_goals`): Suc_Path and Suc_Mot (Eqs 3–4) beside Table 3 and
Table 5's path columns. Measured on seeds 5 and 101 (158 fruit): Suc_Path 100 % constrained (paper 100 %),
92–93 % full (96 %), the full method's failures at back and side fruit it approaches from behind the stem,
so its Suc_Mot gains little or nothing over the constrained one (paper: 64 against 63 %).

Crop density: Bac's row held 165 fruit on 60 stems of 30 plants 0.4 m apart (§2.2.1, §4), 2.75 fruit per
stem; the generated row uses the same (``CropRowConfig.fruit_per_stem``, ``plant_spacing_m``), so both the
fruit per stem and the fruit per metre of row match the paper.

Known gap (measured with the what-ifs in ``configs/study/`` on seeds 101 and 202): the paper's orderings
hold but the generated row is easier than Bac's measured one. Front fruit are always reached (100 % against
93 %), the full method reaches 82–100 % (66 %), and every variant that brings back-side fruit near 41 %
(grasp at the surface, thick stems) leaves left+right at 91–98 % (59 %). Reaching the paper needs frontal
approaches to side fruit blocked about as often as oblique approaches round the stem to back fruit, i.e.
hard obstacles 2–26 cm in front of the stem line at side fruit. Which ones Bac's row had is not in the
paper: it gives each fruit's side, height and stem offset only as statistics, not the 3-D layout of its
165 fruit and 60 stems (Fig. 4), nor the fruit's depth relative to the stem line or fruit-to-fruit spacing.
The nearest single knob is the depth of the goal pose (``configs/study/grasp_3cm_deep.yaml``): it brings
left+right to 63–78 % but back to 6–17 %, since it makes the box pass the stem before it makes side
fruit's frontal approaches fail.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from harvest.mapping.types import ObstacleMap

#: Bac 2015 Table 3 (Suc_Goal, Suc_Path, Suc_Mot), Fig. 10 (narrow spacing, big end effector), Fig. 11 (one
#: robot position), Fig. 12 (mean φ_Dev) and Table 5 (constrained method, one row per stem spacing and end
#: effector: Suc_Path, fruit evaluated, share of paths per ε 0.07/0.05/0.03, planning time s, mean JAIC).
PAPER = {
    "constrained": {"suc_goal": 0.63, "suc_path": 1.00, "suc_mot": 0.63,
                    "by_side": {"front": 0.93, "left_right": 0.59, "back": 0.41}},
    "full": {"suc_goal": 0.66, "suc_path": 0.96, "suc_mot": 0.64},
    "table5": {
        "narrow_big": {"suc_path": 1.00, "fruit_evaluated": 100, "by_epsilon": (0.90, 0.07, 0.03),
                       "time_s": (56, 96), "jaic_raw": 0.73, "jaic_smoothed": 0.91},
        "narrow_small": {"suc_path": 0.99, "fruit_evaluated": 118, "by_epsilon": (0.85, 0.12, 0.03),
                         "time_s": (63, 136), "jaic_raw": 0.74, "jaic_smoothed": 0.93},
        "wide_big": {"suc_path": 0.97, "fruit_evaluated": 118, "by_epsilon": (0.95, 0.05, 0.00),
                     "time_s": (86, 161), "jaic_raw": 0.74, "jaic_smoothed": 0.91},
        "wide_small": {"suc_path": 0.98, "fruit_evaluated": 133, "by_epsilon": (0.95, 0.04, 0.01),
                       "time_s": (97, 227), "jaic_raw": 0.74, "jaic_smoothed": 0.94},
    },
    "full_only": {"goals": 5, "paths": 1},   # §6.1
    "phi_dev_deg": {"front": "< 30", "left_right": "55–75", "back": "> 110"},
    "wide_small_suc_goal": 0.84,
    "fixed_position_suc_goal": 0.61,      # §6.2.2, Fig. 11: P_Robot = 0.3 m only
}
SIDES = ("front", "left_right", "back")


def _side_group(side) -> str:
    from harvest.mapping.types import FruitSide

    return {FruitSide.FRONT: "front", FruitSide.BACK: "back"}.get(side, "left_right")


def run_study(seed: int, n_fruit: int, spacing: str, ee: str, progress=None, config=None,
              map_source: str = "truth",
              camera_heights_m: tuple[float, ...] | None = None, plan: bool = False,
              plan_progress=None, runner=None, recorded=None, sense_progress=None) -> dict:
    """The study on one seeded row; ``config`` (AzimuthStudyConfig) holds the what-if settings.

    ``map_source="perceived"``: goals are searched on the map the simulated camera builds along the rail
    (:mod:`harvest.experiments.perceived_maps`), for the map fruit matched to each true fruit; a true fruit
    the map missed, or whose goal collides with the true row (FCL, the true target left out), fails.
    ``camera_heights_m``: the platform camera's heights, a frame from each at every stop.
    ``plan``: also plan a path to every goal found (:func:`plan_goals`, Bac 2015 §5.3) and add Suc_Path,
    Suc_Mot and Table 5's columns per method; the goals are the same with or without it.
    ``runner`` (:class:`harvest.experiments.tasks.Runner`, default serial): where the goal searches and plans
    run; the result is the same on any runner. ``recorded``: :class:`RecordedRow` s (``--from``) searched
    instead of a generated row, their fitted maps being both the search map and the truth; ``n_fruit`` and
    ``spacing`` are then as recorded.
    ``progress(done, total)`` is called as goal-search tasks finish, ``plan_progress(done, total)`` as plan
    tasks finish, ``sense_progress(frame, frames)`` per frame of the simulated camera.
    """
    from dataclasses import replace

    from harvest.experiments.study_azimuth_config import AzimuthStudyConfig
    from harvest.experiments.tasks import Runner
    from harvest.planning.goal_search import CONSTRAINED_AZIMUTHS_DEG, FULL_AZIMUTHS_DEG

    cfg = config if config is not None else AzimuthStudyConfig()
    runner = runner if runner is not None else Runner()
    t0 = time.perf_counter()
    # Three streams: the first two are those of the truth study (SeedSequence children do not depend on
    # how many are spawned), the third the camera's noise.
    row_rng, search_rng, sense_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
    arm_cfg = scaled_arm(cfg.arm, ee)
    perceived = None
    if recorded is not None:
        if map_source != "truth":
            raise ValueError("map_source: a recorded row is its own map, only 'truth' applies")
        rows = [recorded_study_row(r, k) for k, r in enumerate(recorded)]
        n_fruit, spacing = sum(len(r.fruit) for r in rows), "as recorded"
    else:
        row = generate_row(cfg, n_fruit, spacing, row_rng)
        truth_map = row.as_obstacle_map()
        if map_source == "perceived":
            from harvest.experiments.perceived_maps import SensingConfig, match_targets, sense_row

            how = SensingConfig() if camera_heights_m is None else SensingConfig(camera_heights_m=tuple(camera_heights_m))
            perceived = sense_row(row, sense_rng, how, progress=sense_progress)
            rows = [StudyRow(f"seed {seed} perceived", perceived.obstacle_map, truth_map, row.fruit,
                             match_targets(perceived.obstacle_map.fruit, row.fruit))]
        elif map_source == "truth":
            rows = [StudyRow(f"seed {seed} {spacing}", truth_map, truth_map, row.fruit, dict(enumerate(row.fruit)))]
        else:
            raise ValueError(f"map_source: must be 'truth' or 'perceived', got {map_source!r}")
    fruit = [f for r in rows for f in r.fruit]
    goal_cfgs = {"constrained": replace(cfg.goal, azimuths_deg=CONSTRAINED_AZIMUTHS_DEG),
                 "full": replace(cfg.goal, azimuths_deg=FULL_AZIMUTHS_DEG)}
    groups = [_side_group(f.side) for f in fruit]
    out: dict = {"seed": seed, "fruit": n_fruit, "spacing": spacing, "ee": ee,
                 "map": "recorded" if recorded is not None else map_source,
                 "n_by_side": {s: groups.count(s) for s in SIDES}}
    if recorded is not None:
        out["from"] = [r.source for r in recorded]
    if perceived is not None:
        omap = perceived.obstacle_map
        out["perceived"] = {"frames": perceived.frames, "camera_heights_m": list(how.camera_heights_m),
                            "map_fruit": len(omap.fruit), "matched": len(rows[0].targets),
                            "visible": len(perceived.visible_fruit),
                            "blocking_cells": cached_scene(rows[0].key, omap).blocking.counts()}
    # One stream for all searches, drawn in the serial order (constrained over every fruit, then full):
    # each task starts from the stream's state at its first fruit, so any runner gives the serial result.
    tasks = [t for method, g in goal_cfgs.items() for r in rows
             for t in search_tasks(r, arm_cfg, g, search_rng, tag=method)]
    found_by_task = runner.map(search_goals, tasks, progress)
    n_positions = len(cfg.goal.robot_positions_m)
    goals: dict[str, list] = {}          # per method and fruit: the goal found, or None
    truth_check = {}
    for method, g in goal_cfgs.items():
        per = {}                          # (row, fruit index) → FruitGoal
        for t, res in zip(tasks, found_by_task):
            if t.tag == method:
                per.update({(t.row_key, x.index): x for x in res})
        found, dev, ms = [], [], []
        goals[method] = kept = []
        reasons = {"out_of_reach": 0, "all_collide": 0, "not_perceived": 0, "collides_with_truth": 0}
        at_position = []          # per fruit: a free azimuth exists at each robot position (Fig. 11)
        for r in rows:
            for i, f in enumerate(r.fruit):
                x = per.get((r.key, i))
                if x is None:    # the map has no fruit here: nothing to search for
                    found.append(False)
                    kept.append(None)
                    at_position.append(np.zeros(n_positions, bool))
                    dev.append(0.0)
                    reasons["not_perceived"] += 1
                    continue
                ok = x.found
                if ok and perceived is not None:
                    if r.key not in truth_check:
                        truth_check[r.key] = FclTruth(build_arm(arm_cfg), cached_scene("truth " + r.key, r.truth_map))
                    if not truth_check[r.key].free(x.goal, f.instance):
                        ok = False
                        reasons["collides_with_truth"] += 1
                elif not x.found:
                    reasons[x.status] += 1
                found.append(ok)
                kept.append(x.goal if ok else None)
                at_position.append(x.free_by_position)
                dev.append(np.degrees(x.goal.phi_dev))
                ms.append(x.search_ms)
        found_a, dev_a, gr = np.array(found), np.array(dev), np.array(groups)
        out[method] = {
            "suc_goal": float(found_a.mean()),
            "by_side": {s: float(found_a[gr == s].mean()) if np.any(gr == s) else 0.0 for s in SIDES},
            "phi_dev_mean_deg": {s: float(dev_a[(gr == s) & found_a].mean()) if np.any((gr == s) & found_a) else 0.0
                                 for s in SIDES},
            "by_position": {f"{p:.1f}": float(v) for p, v in
                            zip(g.robot_positions_m, np.mean(at_position, axis=0))},
            "failures": reasons,
            "search_ms_median": float(np.median(ms)) if ms else 0.0,
            "per_fruit": {"side": [f.side.name.lower() for f in fruit], "found": [bool(v) for v in found_a],
                          "phi_dev_deg": [float(v) if ok else None for v, ok in zip(dev_a, found_a)]},
        }
    if plan:
        stats, has_path = plan_goals(rows, arm_cfg, goal_cfgs, goals, cfg.plan, seed, runner, plan_progress)
        for method, m in stats.items():
            out[method].update(m)
        # Bac §6.1: fruit only the full method found a goal for, and how many of those got a path
        only = [i for i, (c, f) in enumerate(zip(goals["constrained"], goals["full"])) if f is not None and c is None]
        out["full_only"] = {"goals": len(only), "paths": sum(has_path["full"][i] for i in only)}
    out["wall_s"] = time.perf_counter() - t0
    return out


# --- shared by the studies (`harvest study azimuth`, `harvest study sensitivity`) ---------------------------

def generate_row(cfg, n_fruit: int, spacing: str, row_rng: np.random.Generator):
    """The generated row of ``cfg.row`` with ``n_fruit`` fruit; 'wide' regenerates it at 1.5× the spacing
    (a different row: the sensitivity study moves the stems of one row apart instead)."""
    from dataclasses import replace

    from harvest.experiments.study_azimuth_config import WIDE_SPACING_SCALE
    from harvest.sim.crop_row import generate_crop_row

    scale = WIDE_SPACING_SCALE if spacing == "wide" else 1.0
    return generate_crop_row(replace(cfg.row, n_fruit=n_fruit, spacing_scale=cfg.row.spacing_scale * scale), row_rng)


def scaled_arm(arm_cfg, ee: str):
    """The CROPS arm settings with the 'small' end effector (Bac 2015 Table 2: −25 % in each dimension) or as is."""
    from dataclasses import replace

    from harvest.experiments.study_azimuth_config import SMALL_EE_SCALE

    k = SMALL_EE_SCALE if ee == "small" else 1.0
    return replace(arm_cfg, ee_width=arm_cfg.ee_width * k, ee_length=arm_cfg.ee_length * k,
                   ee_height=arm_cfg.ee_height * k)


@dataclass(frozen=True)
class StudyRow:
    """One row of a study: the map goals are searched on, the true row paths are checked against, the true
    fruit (what is measured) and, per fruit index, the map fruit searched for (absent: not perceived).
    ``key`` names the row's maps within a run (the per-process caches of scenes and searchers use it)."""

    key: str
    search_map: ObstacleMap
    truth_map: ObstacleMap
    fruit: tuple
    targets: dict


def recorded_study_row(recorded, k: int) -> StudyRow:
    """A recorded session as a study row: its fitted map is both what is searched and the truth."""
    omap = recorded.obstacle_map
    return StudyRow(f"recorded {k} {recorded.source}", omap, omap, tuple(omap.fruit), dict(enumerate(omap.fruit)))


@dataclass(frozen=True)
class SearchTask:
    """Goal searches for consecutive fruit of one row with one search setting, from the search stream's
    state (``rng_state``) at the first of them: picklable, and the same result on any runner."""

    tag: str
    row_key: str
    search_map: ObstacleMap
    arm: object          # ArmConfig
    goal: object         # GoalSearchConfig
    targets: tuple       # (fruit index, the map's FruitPrimitive) in study order
    rng_state: dict


@dataclass(frozen=True)
class FruitGoal:
    """One fruit's goal search: the goal (or why none), whether a free azimuth exists at each robot position,
    the smallest φ_Dev among the free azimuths at each position (NaN where none), the search time."""

    index: int
    found: bool
    status: str
    goal: object         # GoalConfiguration
    free_by_position: np.ndarray
    dev_by_position_deg: np.ndarray
    search_ms: float


#: Fruit per goal-search task: small enough for a progress bar that moves and for two workers to share the
#: load, large enough that a task's set-up (the scene and checker on a fresh worker) is paid rarely.
SEARCH_CHUNK = 8


def search_tasks(row: StudyRow, arm_cfg, goal_cfg, rng: np.random.Generator, tag: str = "",
                 chunk: int = SEARCH_CHUNK) -> list[SearchTask]:
    """The goal-search tasks of ``row`` (its targets in fruit order, ``chunk`` per task), advancing ``rng``
    by exactly the draws the searches make (one ``uniform`` of the IK seeds per fruit), so a task started
    from its state draws what the serial loop would."""
    n_draw = (len(goal_cfg.robot_positions_m) * len(goal_cfg.azimuths_deg), goal_cfg.n_seeds)
    arm = build_arm(arm_cfg)
    items = [(i, row.targets[i]) for i in range(len(row.fruit)) if i in row.targets]
    tasks = []
    for start in range(0, len(items), chunk):
        tasks.append(SearchTask(tag, row.key, row.search_map, arm_cfg, goal_cfg, tuple(items[start:start + chunk]),
                                rng.bit_generator.state))
        for _ in items[start:start + chunk]:
            rng.uniform(arm.lower, arm.upper, size=(*n_draw, arm.nq))
    return tasks


def search_goals(task: SearchTask) -> list[FruitGoal]:
    """Run one :class:`SearchTask` (a module-level function, so any runner can ship it)."""
    from harvest.planning.goal_configuration import phi_dev

    rng = np.random.default_rng()
    rng.bit_generator.state = task.rng_state
    gs = cached_search(task.row_key, task.search_map, task.arm, task.goal)
    az = np.radians(np.asarray(task.goal.azimuths_deg, float))
    out = []
    for i, target in task.targets:
        r = gs.search(target, rng)
        dev = np.degrees(phi_dev(target.azimuth, az))
        dev_pos = np.where(r.free, dev[None, :], np.inf).min(axis=1)
        out.append(FruitGoal(i, r.found, r.goal.status.value, r.goal, r.free_counts > 0,
                             np.where(np.isfinite(dev_pos), dev_pos, np.nan), r.elapsed_s * 1000))
    return out


_CACHE: dict = {}
_CACHE_SIZE = 8


def _cached(key, make):
    """A per-process cache of the costly set-ups (scenes, the fast arm's sphere tree, FCL), last used kept."""
    if key in _CACHE:
        _CACHE[key] = _CACHE.pop(key)
    else:
        while len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = make()
    return _CACHE[key]


def build_arm(arm_cfg):
    from harvest.planning.crops_arm import build_crops_arm

    return _cached(("arm", repr(arm_cfg)), lambda: build_crops_arm(arm_cfg))


def cached_scene(key: str, omap: ObstacleMap):
    from harvest.mapping.collision_scene import CollisionScene

    return _cached(("scene", key), lambda: CollisionScene(omap))


def cached_search(key: str, omap: ObstacleMap, arm_cfg, goal_cfg):
    """The :class:`GoalSearch` of one map, arm and setting; the fast arm is shared between settings."""
    from harvest.planning.fast_collision import FastArm
    from harvest.planning.goal_search import GoalSearch

    arm = build_arm(arm_cfg)
    fast_arm = _cached(("fast_arm", repr(arm_cfg), repr(goal_cfg.checker.octree)),
                       lambda: FastArm.build(arm, goal_cfg.checker.octree))
    return _cached(("search", key, repr(arm_cfg), repr(goal_cfg)),
                   lambda: GoalSearch(arm, cached_scene(key, omap), goal_cfg, fast_arm=fast_arm))


#: The planning stream's first spawn key: after the row's, the goal search's and the camera's (0, 1, 2).
PLAN_STREAM = 3


def plan_seed(seed: int, method: int, fruit: int) -> int:
    """OMPL's seed (>= 1) of one fruit's plan for one method: its own SeedSequence child of ``seed``
    (spawn key (PLAN_STREAM, method, fruit)), so a plan does not depend on the others or on the goal draws."""
    state = np.random.SeedSequence(int(seed), spawn_key=(PLAN_STREAM, int(method), int(fruit))).generate_state(1)
    return int(state[0] % (2**31 - 2)) + 1


@dataclass(frozen=True)
class PlanTask:
    """Plans to goals of one row: (tag, fruit index in the study, goal, map target instance, true instance,
    OMPL seed) per item; picklable, each plan seeded on its own."""

    row_key: str
    search_map: ObstacleMap
    truth_map: ObstacleMap
    arm: object          # ArmConfig
    goal: object         # GoalSearchConfig (its checker settings and the home configuration)
    plan: object         # BiRrtConfig
    items: tuple


#: Goals per plan task (see SEARCH_CHUNK).
PLAN_CHUNK = 4


def plan_goals(rows: list[StudyRow], arm_cfg, goal_cfgs: dict, goals: dict, plan_cfg, seed: int, runner,
               progress=None) -> tuple[dict, dict]:
    """Bac 2015 §5.3: one bi-RRT attempt (:func:`harvest.planning.bi_rrt.plan_bi_rrt`: the ε cascade, 1500
    iterations per stage, divide-and-conquer smoothing) from the start configuration to every goal found,
    per method, seeded by :func:`plan_seed` (method index, fruit index in the study).

    Checkers: the planner searches and smooths on the fast checker of the map the goal was found on, at the
    goal's rail position; each smoothed path's dense check is FCL on the true row (``final_checker``) at
    ``plan_cfg.final_check_resolution`` per joint (default the pipeline's FCL step), so a path counts only
    if FCL finds it free, and one that collides sends the cascade on to the next ε, which is Bac's rule
    ("if the path contained a collision after path smoothing", §4). The target fruit follows the
    pipeline's rule (:func:`harvest.app.pipeline.planning_checkers`), not Bac's §2.3.2 one that
    ``experiments/problems.py`` uses for the benches (target always left out): it stays an obstacle for the
    path whenever the goal is free of it in both checkers, and is left out only when the goal touches it.
    Why: a path through the target would knock it off its stem before the grasp, and this is the rule the
    stack plans by, so Suc_Path measures what the robot would execute; being the stricter rule, it can only
    lower Suc_Path against the paper. Other departures: Bac checked with one collision model (sphere
    octrees, ten configurations per edge); here two, the conservative fast checker for search and
    smoothing and FCL for the final check, as the pipeline does. Times are OMPL's C++ against Bac's
    Matlab, so only their spread and their ratios between methods compare, not their values.

    ``goals[method]``: per fruit of ``rows`` (in order) the goal or None. Returns, per method, the JSON
    additions (:func:`plan_stats`), and per method and fruit whether a path was found.
    """
    tasks = []
    for m_index, (method, g) in enumerate(goal_cfgs.items()):
        tasks += plan_tasks(rows, arm_cfg, g, goals[method], plan_cfg, seed, m_index, method)
    outcomes = runner.map(plan_fruit, tasks, progress)
    stats, has_path = {}, {}
    for method in goal_cfgs:
        per = {it[1]: o for t, res in zip(tasks, outcomes) for it, o in zip(t.items, res) if it[0] == method}
        fruit = [f for r in rows for f in r.fruit]
        stats[method], has_path[method] = plan_stats(goals[method], per, fruit, plan_cfg)
    return stats, has_path


def plan_tasks(rows: list[StudyRow], arm_cfg, goal_cfg, goals: list, plan_cfg, seed: int, seed_key: int,
               tag: str, chunk: int = PLAN_CHUNK) -> list[PlanTask]:
    """The plan tasks to ``goals`` (per fruit of ``rows`` in order, None: no goal), ``chunk`` per task; the
    plan of fruit ``i`` is seeded by ``plan_seed(seed, seed_key, i)``."""
    tasks, i = [], 0
    for r in rows:
        items = []
        for k, f in enumerate(r.fruit):
            goal = goals[i]
            if goal is not None:
                items.append((tag, i, goal, r.targets[k].instance, f.instance, plan_seed(seed, seed_key, i)))
            i += 1
        tasks += [PlanTask(r.key, r.search_map, r.truth_map, arm_cfg, goal_cfg, plan_cfg, tuple(items[s:s + chunk]))
                  for s in range(0, len(items), chunk)]
    return tasks


def plan_fruit(task: PlanTask) -> list[dict]:
    """Run one :class:`PlanTask`: per item the planner's outcome (a module-level function for any runner)."""
    from harvest.planning.bi_rrt import plan_bi_rrt
    from harvest.planning.collision import FclChecker
    from harvest.planning.fast_collision import FastChecker
    from harvest.planning.types import PlanStatus

    arm = build_arm(task.arm)
    gs = cached_search(task.row_key, task.search_map, task.arm, task.goal)
    fcl = _cached(("fcl", task.row_key, repr(task.arm)),
                  lambda: FclChecker(arm, cached_scene("truth " + task.row_key, task.truth_map), 0.0))
    out = []
    for _, _, goal, target, true_instance, seed in task.items:
        rail = goal.rail_position

        def fast_checker(skip: int) -> FastChecker:
            return FastChecker(arm, gs.scene, rail, gs.config.checker, fast_arm=gs.fast_arm,
                               fast_scene=gs.fast_scene, skip_fruit=skip)

        checker = fast_checker(-1)
        fcl.retarget(rail, exclude_fruit=None)
        kept = bool(checker.is_free(goal.q) and fcl.is_free(goal.q))
        if not kept:
            checker = fast_checker(target)
            fcl.retarget(rail, exclude_fruit=true_instance)
        r = plan_bi_rrt(arm, checker, gs.home, goal.q, seed, task.plan, final_checker=fcl)
        out.append({"ok": r.status is PlanStatus.SUCCESS, "status": r.status.value, "reason": r.reason,
                    "time_s": r.planning_time_s, "jaic_raw": r.jaic_raw, "jaic": r.jaic,
                    "checks": r.collision_checks, "check_s": r.check_time_s, "epsilon": r.epsilon,
                    "target_kept": kept, "wall_caps": r.reason.count("wall-clock cap")})
    return out


def plan_stats(goals: list, outcomes: dict, fruit: list, plan_cfg) -> tuple[dict, list]:
    """Suc_Path = paths / goals (Eq. 3; 0 when no goal), Suc_Mot = paths / fruit (Eq. 4) and Table 5's
    columns from the plan outcomes (fruit index → :func:`plan_fruit` item). Planning time is the planner
    call's wall time (search, smoothing, the FCL check) over the paths found, as Table 5's (its per-ε times
    count paths found), with the sample SD (ddof=1); ``attempt_s`` is over every attempt; ``failed`` lists
    each failed fruit with the planner's reason; ``wall_cap_stages`` counts the cascade stages stopped by the
    planner's wall-clock safety cap rather than its iteration budget. Also per fruit whether a path was found.
    """
    times, raw, smooth, checks, check_s, attempt_s = [], [], [], [], [], []
    keys = [f"{e:.2f}" for e in plan_cfg.resolutions]
    by_eps = dict.fromkeys(keys, 0)
    failures: dict[str, int] = {}
    target_kept = wall_caps = 0
    failed: list[dict] = []
    flags = []
    for i, goal in enumerate(goals):
        if goal is None:
            flags.append(False)
            continue
        o = outcomes[i]
        target_kept += o["target_kept"]
        attempt_s.append(o["time_s"])
        wall_caps += o["wall_caps"]
        if o["ok"]:
            times.append(o["time_s"])
            raw.append(o["jaic_raw"])
            smooth.append(o["jaic"])
            checks.append(o["checks"])
            check_s.append(o["check_s"])
            key = f"{o['epsilon']:.2f}"
            by_eps[key] = by_eps.get(key, 0) + 1
        else:
            failures[o["status"]] = failures.get(o["status"], 0) + 1
            failed.append({"fruit": i, "side": _side_group(fruit[i].side), "status": o["status"],
                           "reason": o["reason"]})
        flags.append(o["ok"])
    n_goal, n_path = sum(g is not None for g in goals), len(times)
    return {
        "suc_path": n_path / n_goal if n_goal else 0.0,
        "suc_mot": n_path / len(goals) if goals else 0.0,
        "planning": {
            "fruit_evaluated": n_goal,
            "paths": n_path,
            "by_epsilon": {k: v / n_path if n_path else 0.0 for k, v in by_eps.items()},
            "time_s": {"mean": _mean(times), "sd": float(np.std(times, ddof=1)) if n_path > 1 else 0.0},
            "jaic_raw": {"mean": _mean(raw)},
            "jaic_smoothed": {"mean": _mean(smooth)},
            "collision_checks_mean": _mean(checks),
            "check_s_mean": _mean(check_s),
            "attempt_s": {"mean": _mean(attempt_s), "max": max(attempt_s, default=0.0)},
            "target_kept": target_kept,
            "wall_cap_stages": wall_caps,
            "failures": failures,
            "failed": failed,
        },
    }, flags


def _mean(values) -> float:
    return float(np.mean(values)) if len(values) else 0.0


class FclTruth:
    """Whether a goal found on a perceived map is free in the true row (FCL, the true target left out)."""

    def __init__(self, arm, truth_scene):
        from harvest.planning.collision import FclChecker

        self._fcl = FclChecker(arm, truth_scene, 0.0)

    def free(self, goal, true_instance: int) -> bool:
        self._fcl.retarget(goal.rail_position, exclude_fruit=true_instance)
        return self._fcl.is_free(goal.q)


def _human(r: dict) -> str:
    p = PAPER
    c, f = r["constrained"], r["full"]
    lines = [f"Bac 2015 goal-configuration study: seed {r['seed']}, {r['fruit']} fruit "
             f"(front {r['n_by_side']['front']}, left+right {r['n_by_side']['left_right']}, back {r['n_by_side']['back']}), "
             f"{r['spacing']} stem spacing, {r['ee']} end effector, {r.get('map', 'truth')} map"
             + (f", what-if settings from {r['config']}" if "config" in r else ""),
             "",
             "Suc_Goal                            ours   paper (narrow, big)"]

    def row(label: str, ours: float, paper: float | None = None, ref: str = "") -> None:
        theirs = f"{paper * 100:5.0f} %  {ref}" if paper is not None else ""
        lines.append(f"  {label:<32} {ours * 100:4.0f} %  {theirs}".rstrip())

    row("constrained, all", c["suc_goal"], p["constrained"]["suc_goal"], "(Table 3, Fig. 10)")
    row("full, all", f["suc_goal"], p["full"]["suc_goal"], "(Table 3)")
    for s in SIDES:
        row(f"constrained, {s}", c["by_side"][s], p["constrained"]["by_side"][s], "(Fig. 10)")
    for s in SIDES:
        row(f"full, {s}", f["by_side"][s])
    if "0.3" in c["by_position"]:
        spread = c["by_position"].values()
        row("constrained, P_Robot 0.3 m only", c["by_position"]["0.3"], p["fixed_position_suc_goal"],
            f"(Fig. 11; ours over single positions: {min(spread) * 100:.0f}–{max(spread) * 100:.0f} %)")
    lines += ["", "mean φ_Dev (deg)       constrained   full   paper (Fig. 12)"]
    for s in SIDES:
        lines.append(f"  {s:<20} {c['phi_dev_mean_deg'][s]:8.0f}   {f['phi_dev_mean_deg'][s]:6.0f}   {p['phi_dev_deg'][s]}")
    lines += ["", f"(paper, wide spacing + small end effector: all {p['wide_small_suc_goal'] * 100:.0f} %)",
              f"failures constrained: {c['failures']}, full: {f['failures']}",
              f"goal search median: constrained {c['search_ms_median']:.1f} ms, full {f['search_ms_median']:.1f} ms; "
              f"wall {r['wall_s']:.1f} s"]
    if "suc_path" in c:
        lines += [""] + _human_paths(r)
    return "\n".join(lines)


def _human_paths(r: dict) -> list[str]:
    """Table 3's three rows and Table 5's columns per method, the paper's values beside ours."""
    p, c, f = PAPER, r["constrained"], r["full"]
    t5 = p["table5"][f"{r['spacing']}_{r['ee']}"]

    def pct(v: float) -> str:
        return f"{v * 100:4.0f} %"

    lines = ["Table 3                  constrained       full",
             "                         ours   paper     ours   paper"]
    for key, label in (("suc_goal", "Suc_Goal"), ("suc_path", "Suc_Path"), ("suc_mot", "Suc_Mot")):
        lines.append(f"  {label:<20} {pct(c[key])} {pct(p['constrained'][key])}   "
                     f"{pct(f[key])} {pct(p['full'][key])}")
    fo = r["full_only"]
    lines += [f"  goal by the full method only: {fo['goals']} fruit, {fo['paths']} with a path "
              f"(paper §6.1: {p['full_only']['goals']}, {p['full_only']['paths']})", "",
              f"Table 5 (bi-RRT, ε {', '.join(c['planning']['by_epsilon'])}, one attempt per fruit; "
              f"paper: constrained, {r['spacing']} spacing, {r['ee']} end effector; times in s)",
              f"  {'':<28} {'constrained':>17} {'paper':>17} {'full':>17}"]
    cp, fp = c["planning"], f["planning"]

    def line(label: str, ours_c: str, paper: str, ours_f: str) -> None:
        lines.append(f"  {label:<28} {ours_c:>17} {paper:>17} {ours_f:>17}")

    def shares(v) -> str:
        return ", ".join(f"{x * 100:.0f}%" for x in v)

    line("Suc_Path", pct(c["suc_path"]), pct(t5["suc_path"]), pct(f["suc_path"]))
    line("fruit evaluated", str(cp["fruit_evaluated"]), str(t5["fruit_evaluated"]), str(fp["fruit_evaluated"]))
    line("paths per ε", shares(cp["by_epsilon"].values()), shares(t5["by_epsilon"]),
         shares(fp["by_epsilon"].values()))
    line("mean planning time (SD)", f"{cp['time_s']['mean']:.3f} ({cp['time_s']['sd']:.3f})",
         f"{t5['time_s'][0]} ({t5['time_s'][1]})", f"{fp['time_s']['mean']:.3f} ({fp['time_s']['sd']:.3f})")
    line("mean JAIC before smoothing", f"{cp['jaic_raw']['mean']:.2f}", f"{t5['jaic_raw']:.2f}",
         f"{fp['jaic_raw']['mean']:.2f}")
    line("mean JAIC after smoothing", f"{cp['jaic_smoothed']['mean']:.2f}", f"{t5['jaic_smoothed']:.2f}",
         f"{fp['jaic_smoothed']['mean']:.2f}")
    line("mean collision checks", f"{cp['collision_checks_mean']:.0f}", "", f"{fp['collision_checks_mean']:.0f}")
    for method, mp in (("constrained", cp), ("full", fp)):
        sides = Counter(x["side"] for x in mp["failed"])
        lines.append(f"  {method}: failures {mp['failures'] or 'none'}"
                     + (f" (by side: {', '.join(f'{k} {v}' for k, v in sorted(sides.items()))})" if sides else "")
                     + f"; attempts mean {mp['attempt_s']['mean']:.3f} s, longest {mp['attempt_s']['max']:.3f} s; "
                     f"wall-clock cap hit in {mp['wall_cap_stages']} stages; target fruit kept as an obstacle "
                     f"for {mp['target_kept']}/{mp['fruit_evaluated']}")
    return lines


def run(args: argparse.Namespace) -> int:
    from harvest.experiments.tasks import TaskRunnerError, runner_from_args

    if args.fruit < 1:
        print("harvest study azimuth: --fruit must be >= 1", file=sys.stderr)
        return 2
    if args.from_files and args.map != "truth":
        print("harvest study azimuth: --from takes the recorded sessions' fitted maps; --map perceived needs a "
              "generated row", file=sys.stderr)
        return 2
    runner = runner_from_args(args)      # --workers is checked by its argument type
    config = study_config(args)
    from harvest.experiments.progress import eta_progress
    from harvest.sim.crop_row import CropRowError

    try:
        recorded = load_from(args.from_files) if args.from_files else None
        r = run_study(args.seed, args.fruit, args.spacing, args.ee, config=config,
                      map_source=args.map, camera_heights_m=args.camera_heights, plan=args.plan,
                      progress=eta_progress("goal-search tasks", args.json),
                      plan_progress=eta_progress("path-plan tasks", args.json),
                      sense_progress=eta_progress("sensing the row: frames", args.json),
                      runner=runner, recorded=recorded)
    except (CropRowError, StudyInputError) as exc:
        print(f"harvest study azimuth: {exc}", file=sys.stderr)
        return 1
    except TaskRunnerError as exc:
        print(f"harvest study azimuth: {exc}", file=sys.stderr)
        return 2
    from harvest.experiments.study_plots import azimuth_plots

    return finish_study(r, args, "harvest study azimuth", azimuth_plots, _human)


def study_config(args: argparse.Namespace):
    """The what-if settings of ``--config`` (an AzimuthStudyConfig), or None for the defaults."""
    if not args.config:
        return None
    from harvest.core.config_file import load_config_file
    from harvest.experiments.study_azimuth_config import AzimuthStudyConfig

    return load_config_file(AzimuthStudyConfig, args.config)


def finish_study(r: dict, args: argparse.Namespace, name: str, plots, human) -> int:
    """A Bac study's last steps: note the ``--config`` file, draw ``plots(r, DIR)`` for ``--plot`` (their paths
    added as ``plots``), print JSON or ``human(r)``; the exit status."""
    from harvest.experiments.plotting import draw_or_report

    if args.config:
        r["config"] = str(args.config)
    if args.plot:
        r["plots"] = draw_or_report(lambda: plots(r, args.plot), name)
        if r["plots"] is None:
            return 1
    print(json.dumps(r) if args.json else human(r))
    return 0


class StudyInputError(ValueError):
    """A study's input (``--from`` recordings) it cannot use."""


def load_from(paths) -> list:
    """The recorded rows of ``--from``, each with at least one fruit; :class:`StudyInputError` otherwise."""
    from harvest.experiments.recorded_rows import RecordedRowError, load_recorded_rows

    try:
        rows = load_recorded_rows(paths)
    except RecordedRowError as exc:
        raise StudyInputError(str(exc)) from None
    empty = [r.source for r in rows if not r.fruit]
    if empty:
        raise StudyInputError(f"--from {', '.join(empty)}: no fruit was fitted from the recording's clouds")
    return rows


def add_study_arguments(p: argparse.ArgumentParser) -> None:
    """Options both studies share: --config, --from, --json, --plot and the runner's --workers, --dask."""
    from harvest.experiments.tasks import add_runner_arguments

    p.add_argument("--config", metavar="FILE",
                   help="YAML or TOML what-if file with 'row' (CropRowConfig), 'goal' (GoalSearchConfig), 'arm' "
                        "(ArmConfig) and 'plan' (BiRrtConfig, with --plan) tables (examples in configs/study/); "
                        "the flags still apply on top")
    p.add_argument("--from", dest="from_files", nargs="+", metavar="FILE", default=None,
                   help="recorded sessions (MCAP) to study instead of a generated row: each session's clouds "
                        "(segmented from its frames if it has none) are fused again into one map, fruit and stems "
                        "fitted, and that map is searched; --fruit and the stem spacing are then as recorded")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text (and no progress bar)")
    p.add_argument("--plot", metavar="DIR", default=None,
                   help="also write the study's figures (PNG and SVG) into DIR, created if missing")
    add_runner_arguments(p)


def register(subparsers) -> None:
    p = subparsers.add_parser("azimuth", help="Bac 2015 constrained vs full azimuth goal study",
                              description="Goal configurations (Bac 2015 §2.3.2, §5.1) for every fruit of a generated "
                                          "row, constrained (13 azimuths) and full (36), eight robot positions; "
                                          "Suc_Goal and mean φ_Dev by side beside Table 3, Figs 10 and 12; with "
                                          "--plan also a path to each goal (§2.3.3–2.3.4, §5.3): Suc_Path and "
                                          "Suc_Mot beside Table 3, and Table 5's columns. --plot DIR draws "
                                          "Suc_Goal by side and method (Fig. 10), by robot position (Fig. 11) "
                                          "and the φ_Dev histograms by side (Fig. 12).")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the row, the IK seeds and, with --plan, the planner (default 0)")
    p.add_argument("--fruit", type=int, default=158, help="fruit in the row (default 158, Bac 2015)")
    p.add_argument("--spacing", choices=("narrow", "wide"), default="narrow", help="stem spacing (wide = +50 %%)")
    p.add_argument("--ee", choices=("big", "small"), default="big", help="end-effector box (small = −25 %%)")
    p.add_argument("--map", choices=("truth", "perceived"), default="truth",
                   help="plan on the row's true primitives (default) or on the map the simulated camera builds "
                        "along the rail (perception and mapping errors then count against Suc_Goal)")
    p.add_argument("--camera-heights", type=_heights, default=None, metavar="Z[,Z...]",
                   help="with --map perceived: the platform camera's heights (m), a frame from each at every "
                        "stop (default 0.7,1.1: the demo robot's scan rig; 0.9 alone: one camera)")
    p.add_argument("--plan", action="store_true",
                   help="also plan a path from the start configuration to every goal found, per method, with "
                        "Bac's bi-RRT (ε 0.07 → 0.05 → 0.03, 1500 iterations per stage, divide-and-conquer "
                        "smoothing; one attempt per fruit, §5.3), a path counting only if a dense FCL check "
                        "passes too: adds Suc_Path, Suc_Mot (Table 3) and Table 5's columns; seeded by --seed")
    add_study_arguments(p)
    p.set_defaults(func=run)


def _heights(text: str) -> tuple[float, ...]:
    """Comma-separated camera heights (m), each in 0.1..2.5."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of heights in m: {text!r}") from None
    if not values or any(not 0.1 <= v <= 2.5 for v in values):
        raise argparse.ArgumentTypeError(f"camera heights must be 0.1..2.5 m, got {text!r}")
    return values
