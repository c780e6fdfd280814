"""OMPL's own planners on the arm's joint space: RRT-Connect (the bi-RRT of Bac 2015 §2.3.3), RRT and KPIECE.

The configuration space is ``ob.RealVectorStateSpace(n)`` bounded by the joint limits; state validity is
a plain Python function calling the collision checker; OMPL's motion validator checks segments at about
``motion_resolution`` (rad / m, Euclidean in joint space). The found path is shortened by OMPL's path
simplifier (in place of Bac's divide-and-conquer smoother, §2.3.4) and then re-checked densely at
``final_check_resolution`` per joint (Bac interpolated ten configurations per edge; we bound the step).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
from ompl import geometric as og
from ompl import util as ou

from harvest.core.header import Header
from harvest.planning.arm_model import ArmModel
from harvest.planning.collision import CollisionChecker
from harvest.planning.ompl_setup import joint_space_setup, set_ompl_seed, state_array
from harvest.planning.path_metrics import jaic, path_length
from harvest.planning.smoothing import shortcut
from harvest.planning.types import PlanResult, PlanStatus

__all__ = ["PlannerConfig", "OMPL_BASELINES", "plan_rrt_connect"]

#: OMPL planners usable as baselines on the same checker (Chen 2023 §3.2 compares RRT, RRT-Connect, KPIECE).
OMPL_BASELINES = {"rrt_connect": og.RRTConnect, "rrt": og.RRT, "kpiece": og.KPIECE1}

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class PlannerConfig:
    """RRT-Connect settings.

    ``timeout_s``: planning budget (s); Bac 2015 allowed 1500 iterations (~30 min in Matlab), the cycle
    time target is 6 s for the whole harvest. ``motion_resolution``: edge check step in joint space
    (rad / m); finer is safer and slower. ``final_check_resolution``: per-joint step of the final dense
    check (rad / m). ``range``: RRT-Connect's maximum extension (joint-space distance), 0 = OMPL's
    default (20 % of the space extent). ``simplify``: shorten the path, by ``smoother``: random
    shortcutting batched on the checker (``shortcut_attempts`` tries; the same smoother as the
    region-guided planner, so comparisons are fair) or OMPL's simplifier, whose ``simplify_time_s`` is its
    budget (s), 0 = run to completion, which is what keeps the result
    reproducible (a time budget cuts the simplifier at a machine-dependent point). ``ompl_log_level``:
    OMPL's own console output during planning (it does not go through ``logging``).
    """

    algorithm: str = "rrt_connect"    # a key of OMPL_BASELINES
    timeout_s: float = 2.0
    motion_resolution: float = 0.01   # = the final check's step, so a found path rarely fails it
    final_check_resolution: float = 0.01
    range: float = 0.0
    simplify: bool = True
    smoother: str = "shortcut"        # "shortcut" (batched, planning.smoothing) or "ompl" (OMPL's simplifier)
    shortcut_attempts: int = 60
    simplify_time_s: float = 0.0
    ompl_log_level: ou.LogLevel = ou.LOG_WARN

    def __post_init__(self):
        for f in ("timeout_s", "motion_resolution", "final_check_resolution"):
            if not getattr(self, f) > 0:
                raise ValueError(f"PlannerConfig.{f}: must be > 0, got {getattr(self, f)}")
        if self.smoother not in ("shortcut", "ompl"):
            raise ValueError(f"PlannerConfig.smoother: 'shortcut' or 'ompl', got {self.smoother!r}")
        if self.simplify_time_s < 0:
            raise ValueError(f"PlannerConfig.simplify_time_s: must be >= 0, got {self.simplify_time_s}")
        if self.range < 0:
            raise ValueError(f"PlannerConfig.range: must be >= 0, got {self.range}")


def plan_rrt_connect(arm: ArmModel, checker: CollisionChecker, start: np.ndarray, goal: np.ndarray,
                     seed: int, config: PlannerConfig | None = None, stamp_ns: int = 0) -> PlanResult:
    """A collision-free joint path from ``start`` to ``goal`` (both (n,)) by OMPL RRT-Connect.

    ``seed`` (>= 1) seeds OMPL's global RNG (derive it from the caller's ``np.random.Generator``, e.g.
    ``int(rng.integers(1, 2**31))``): the same seed, inputs and checker give the same path. Not
    thread-safe with other OMPL planning in the same process (OMPL's seed is global).
    """
    cfg = config if config is not None else PlannerConfig()
    rail = float(getattr(checker, "rail_position", 0.0))
    header = Header(stamp_ns, "world")
    n = arm.nq
    names = arm.joint_names
    start = np.asarray(start, dtype=float)
    goal = np.asarray(goal, dtype=float)
    t0 = time.perf_counter()

    def fail(status: PlanStatus, reason: str) -> PlanResult:
        log.info("plan failed (%s): %s", status.value, reason)
        return PlanResult(header, status, names, np.empty((0, n)), rail, time.perf_counter() - t0, 0.0, 0.0, reason)

    for label, q in (("start", start), ("goal", goal)):
        if q.shape != (n,):
            raise ValueError(f"plan_rrt_connect: {label} must have shape ({n},), got {q.shape}")
    if not arm.within_limits(start):
        return fail(PlanStatus.INVALID_START, "start is outside the joint limits")
    if not arm.within_limits(goal):
        return fail(PlanStatus.NO_GOAL, "goal is outside the joint limits")
    start_report = checker.check(start)
    if not start_report.free:
        return fail(PlanStatus.INVALID_START, f"start collides: {start_report.reason}")
    goal_report = checker.check(goal)
    if not goal_report.free:
        return fail(PlanStatus.NO_GOAL, f"goal collides: {goal_report.reason}")

    set_ompl_seed(seed)
    ss = joint_space_setup(arm, checker, start, goal, cfg.motion_resolution)
    si = ss.getSpaceInformation()
    if cfg.algorithm not in OMPL_BASELINES:
        raise ValueError(f"PlannerConfig.algorithm: one of {sorted(OMPL_BASELINES)}, got {cfg.algorithm!r}")
    planner = OMPL_BASELINES[cfg.algorithm](si)
    if cfg.range > 0:
        planner.setRange(cfg.range)
    ss.setPlanner(planner)

    level = ou.getLogLevel()
    ou.setLogLevel(cfg.ompl_log_level)
    try:
        status = ss.solve(cfg.timeout_s)
        solve_time = time.perf_counter() - t0
        if not ss.haveExactSolutionPath():
            return fail(PlanStatus.TIMEOUT, f"{planner.getName()} found no path in {cfg.timeout_s:.2f} s ({status})")
        if cfg.simplify and cfg.smoother == "ompl":
            ss.simplifySolution(cfg.simplify_time_s)
        path_ompl = ss.getSolutionPath()
    finally:
        ou.setLogLevel(level)
    path = np.array([state_array(path_ompl.getState(i), n) for i in range(path_ompl.getStateCount())])
    # OMPL copies the exact start and goal states; pin them anyway against float round trips.
    path[0], path[-1] = start, goal
    if cfg.simplify and cfg.smoother == "shortcut":
        path = shortcut(path, checker, np.random.default_rng(seed), cfg.final_check_resolution, cfg.shortcut_attempts)
    elapsed = time.perf_counter() - t0
    if not checker.path_free(path, cfg.final_check_resolution):
        return fail(PlanStatus.INVALID_PATH,
                    f"path failed the dense check at {cfg.final_check_resolution} per joint")
    log.debug("RRT-Connect: %d waypoints, solve %.3f s, total %.3f s", len(path), solve_time, elapsed)
    path.flags.writeable = False
    return PlanResult(header, PlanStatus.SUCCESS, names, path, rail, elapsed, path_length(path), jaic(path),
                      f"solved in {solve_time:.3f} s, {len(path)} waypoints after simplification")
