"""OMPL's own planners on the arm's joint space: RRT-Connect (the bi-RRT of Bac 2015 §2.3.3), RRT and KPIECE.

The configuration space is ``ob.RealVectorStateSpace(n)`` bounded by the joint limits; state validity is
a plain Python function calling the collision checker; edges go through the batched motion validator of
:mod:`harvest.planning.ompl_setup` at ``motion_resolution`` per joint (the Python planners' own check).
The search stops at ``max_iterations`` (0 = no cap) or the wall-clock cap ``timeout_s``. The found path
is smoothed by ``smoother`` (:func:`harvest.planning.smoothing.smooth_path`, or OMPL's simplifier) and
then re-checked densely at ``final_check_resolution`` per joint (Bac interpolated ten configurations per
edge; we bound the step). Timers and the check count are :class:`~harvest.planning.python_planner.PlanRecorder`'s,
the same as for the Python planners.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
from ompl import geometric as og
from ompl import util as ou

from harvest.planning.arm_model import ArmModel
from harvest.planning.collision import CollisionChecker
from harvest.planning.ompl_setup import IterationLimit, joint_space_setup, path_array, set_ompl_seed, termination
from harvest.planning.path_metrics import jaic
from harvest.planning.python_planner import PlanRecorder
from harvest.planning.smoothing import DEFAULT_SMOOTHER, SMOOTHERS
from harvest.planning.types import PlanResult, PlanStatus

__all__ = ["PlannerConfig", "OMPL_BASELINES", "OMPL_SIMPLIFIER", "plan_rrt_connect", "check_endpoints",
           "solve_ompl"]

#: OMPL planners usable as baselines on the same checker (Chen 2023 §3.2 compares RRT, RRT-Connect, KPIECE).
OMPL_BASELINES = {"rrt_connect": og.RRTConnect, "rrt": og.RRT, "kpiece": og.KPIECE1}
#: ``PlannerConfig.smoother`` naming OMPL's own path simplifier instead of one of SMOOTHERS.
OMPL_SIMPLIFIER = "ompl"

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class PlannerConfig:
    """RRT-Connect settings.

    ``timeout_s``: wall-clock cap of the search (s; a safety cap when ``max_iterations`` is set); Bac 2015
    allowed 1500 iterations (~30 min in Matlab), the cycle time target is 6 s for the whole harvest.
    ``max_iterations``: iteration cap through OMPL's termination condition, 0 = none.
    ``motion_resolution``: edge check step per joint (rad / m); finer is safer and slower.
    ``final_check_resolution``: per-joint step of the final dense check (rad / m). ``range``:
    RRT-Connect's maximum extension (joint-space distance), 0 = OMPL's default (20 % of the space
    extent). ``simplify``: shorten the path by ``smoother``: a name in ``SMOOTHERS`` (batched on the
    checker, the same smoothers as the Python planners, so comparisons are fair; ``shortcut_attempts``
    bounds their random shortcuts) or ``"ompl"`` (OMPL's simplifier, whose ``simplify_time_s`` is its
    budget (s), 0 = run to completion, which is what keeps the result reproducible: a time budget cuts
    the simplifier at a machine-dependent point). ``ompl_log_level``: OMPL's own console output during
    planning (it does not go through ``logging``).
    """

    algorithm: str = "rrt_connect"    # a key of OMPL_BASELINES
    timeout_s: float = 2.0
    motion_resolution: float = 0.01   # = the final check's step, so a found path rarely fails it
    final_check_resolution: float = 0.01
    range: float = 0.0
    simplify: bool = True
    smoother: str = DEFAULT_SMOOTHER  # a name in SMOOTHERS, or "ompl" (OMPL's simplifier)
    shortcut_attempts: int = 60
    simplify_time_s: float = 0.0
    ompl_log_level: ou.LogLevel = ou.LOG_WARN
    max_iterations: int = 0

    def __post_init__(self):
        for f in ("timeout_s", "motion_resolution", "final_check_resolution"):
            if not getattr(self, f) > 0:
                raise ValueError(f"PlannerConfig.{f}: must be > 0, got {getattr(self, f)}")
        if self.algorithm not in OMPL_BASELINES:
            raise ValueError(f"PlannerConfig.algorithm: one of {sorted(OMPL_BASELINES)}, got {self.algorithm!r}")
        if self.smoother not in (*SMOOTHERS, OMPL_SIMPLIFIER):
            raise ValueError(f"PlannerConfig.smoother: one of {(*SMOOTHERS, OMPL_SIMPLIFIER)}, got {self.smoother!r}")
        if self.simplify_time_s < 0:
            raise ValueError(f"PlannerConfig.simplify_time_s: must be >= 0, got {self.simplify_time_s}")
        if self.range < 0:
            raise ValueError(f"PlannerConfig.range: must be >= 0, got {self.range}")
        if self.shortcut_attempts < 0:
            raise ValueError(f"PlannerConfig.shortcut_attempts: must be >= 0, got {self.shortcut_attempts}")
        if isinstance(self.max_iterations, bool) or not isinstance(self.max_iterations, int) or self.max_iterations < 0:
            raise ValueError(f"PlannerConfig.max_iterations: an int >= 0 (0 = no cap), got {self.max_iterations!r}")


def check_endpoints(rec: PlanRecorder, start: np.ndarray, goal: np.ndarray, who: str) -> PlanResult | None:
    """The failure result when ``start`` or ``goal`` is malformed (ValueError), outside the limits or in
    collision; None when both are usable."""
    n = rec.arm.nq
    for label, q in (("start", start), ("goal", goal)):
        if q.shape != (n,):
            raise ValueError(f"{who}: {label} must have shape ({n},), got {q.shape}")
    if not rec.arm.within_limits(start):
        return rec.fail(PlanStatus.INVALID_START, "start is outside the joint limits")
    if not rec.arm.within_limits(goal):
        return rec.fail(PlanStatus.NO_GOAL, "goal is outside the joint limits")
    start_report = rec.checker.check(start)
    if not start_report.free:
        return rec.fail(PlanStatus.INVALID_START, f"start collides: {start_report.reason}")
    goal_report = rec.checker.check(goal)
    if not goal_report.free:
        return rec.fail(PlanStatus.NO_GOAL, f"goal collides: {goal_report.reason}")
    return None


def solve_ompl(rec: PlanRecorder, start: np.ndarray, goal: np.ndarray, seed: int, cfg: PlannerConfig
               ) -> tuple[np.ndarray | None, str]:
    """One search by ``cfg.algorithm`` on ``rec.checker`` (timed and counted by ``rec``): the raw path
    (OMPL's simplifier applied when ``cfg.smoother == "ompl"``), or None, and a line on how it went."""
    n = rec.arm.nq
    set_ompl_seed(seed)
    ss = joint_space_setup(rec.arm, rec.checker, start, goal, cfg.motion_resolution)
    planner = OMPL_BASELINES[cfg.algorithm](ss.getSpaceInformation())
    if cfg.range > 0:
        planner.setRange(cfg.range)
    ss.setPlanner(planner)
    limit = IterationLimit(cfg.max_iterations)
    level = ou.getLogLevel()
    ou.setLogLevel(cfg.ompl_log_level)
    try:
        status = rec.timed_solve(ss, termination(limit, cfg.timeout_s))
        if not ss.haveExactSolutionPath():
            cap = (f"iteration cap {cfg.max_iterations} reached" if limit.hit else
                   f"wall-clock cap {cfg.timeout_s:.2f} s reached after {limit.iterations} iterations")
            return None, f"{planner.getName()} found no path ({status}; {cap})"
        if cfg.simplify and cfg.smoother == OMPL_SIMPLIFIER:
            rec.jaic_raw = jaic(path_array(ss.getSolutionPath(), n))
            t = time.perf_counter()
            ss.simplifySolution(cfg.simplify_time_s)
            rec.smoothing_time_s += time.perf_counter() - t
        raw = path_array(ss.getSolutionPath(), n)
    finally:
        ou.setLogLevel(level)
    # OMPL copies the exact start and goal states; pin them anyway against float round trips.
    raw[0], raw[-1] = start, goal
    return raw, f"{planner.getName()} solved in {limit.iterations} iterations"


def plan_rrt_connect(arm: ArmModel, checker: CollisionChecker, start: np.ndarray, goal: np.ndarray,
                     seed: int, config: PlannerConfig | None = None, stamp_ns: int = 0,
                     final_checker: CollisionChecker | None = None) -> PlanResult:
    """A collision-free joint path from ``start`` to ``goal`` (both (n,)) by OMPL RRT-Connect (or the
    baseline ``config.algorithm`` names).

    ``seed`` (>= 1) seeds OMPL's global RNG and the smoother (derive it from the caller's
    ``np.random.Generator``, e.g. ``int(rng.integers(1, 2**31))``): the same seed, inputs and checker give
    the same path. Not thread-safe with other OMPL planning in the same process (OMPL's seed is global).
    ``final_checker`` (default ``checker``) does the final dense check (timed and counted with the rest).
    """
    cfg = config if config is not None else PlannerConfig()
    rec = PlanRecorder(arm, checker, stamp_ns, final_checker)
    start = np.asarray(start, dtype=float)
    goal = np.asarray(goal, dtype=float)
    failed = check_endpoints(rec, start, goal, "plan_rrt_connect")
    if failed is not None:
        log.info("plan failed (%s): %s", failed.status.value, failed.reason)
        return failed
    raw, how = solve_ompl(rec, start, goal, seed, cfg)
    if raw is None:
        log.info("plan failed (timeout): %s", how)
        return rec.fail(PlanStatus.TIMEOUT, how)
    smoother = cfg.smoother if cfg.simplify and cfg.smoother != OMPL_SIMPLIFIER else None
    jaic_before_ompl = rec.jaic_raw
    path, free = rec.smooth_and_check(raw, np.random.default_rng(seed), smoother, cfg.final_check_resolution,
                                      cfg.shortcut_attempts)
    if cfg.simplify and cfg.smoother == OMPL_SIMPLIFIER:
        rec.jaic_raw = jaic_before_ompl      # the path before OMPL's simplifier, not after
    if not free:
        return rec.fail(PlanStatus.INVALID_PATH, f"path failed the dense check at {cfg.final_check_resolution} "
                                                 f"per joint ({how})")
    log.debug("%s: %d waypoints, solve %.3f s, smoothing %.3f s", cfg.algorithm, len(path), rec.solve_time_s,
              rec.smoothing_time_s)
    return rec.success(path, f"{how}, {len(raw)} → {len(path)} waypoints by "
                             f"{cfg.smoother if cfg.simplify else 'no smoothing'}")
