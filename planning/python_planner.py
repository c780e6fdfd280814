"""Running a planner written in Python as an OMPL planner: set-up, solve, smoothing and the final check.

The region-guided planner (Chen 2023) and the task-space RRT baseline are ``ob.Planner`` subclasses that
take their query as arrays (``set_query``) and keep ``stats``; this module gives them the same checks,
smoother and dense final check as the OMPL baselines in :mod:`harvest.planning.ompl_planners`, so comparisons are fair.
:class:`PlanRecorder` holds what every planner shares after its search (the OMPL baselines and the bi-RRT
use it too): the timer boundaries, the collision-check count, smoothing and the final dense check.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from harvest.core.header import Header
from harvest.planning.arm_model import ArmModel, make_workspace
from harvest.planning.chain import chain_of
from harvest.planning.collision import CollisionChecker
from harvest.planning.counting_checker import check_count, counted
from harvest.planning.ompl_setup import joint_space_setup, path_array
from harvest.planning.path_metrics import jaic, path_length
from harvest.planning.smoothing import DEFAULT_SMOOTHER, SMOOTHERS, path_free_batched, smooth_path
from harvest.planning.types import PlanResult, PlanStatus

__all__ = ["PythonPlanner", "RunSettings", "PlanRecorder", "plan_with"]


class PythonPlanner(ob.Planner):
    """Base of the planners written in Python: the arm, checker, seeded rng and config they share, the
    query as arrays, and ``stats`` of the last solve. Subclasses implement ``solve`` and ``describe``."""

    def __init__(self, si: ob.SpaceInformation, name: str, arm: ArmModel, checker: CollisionChecker,
                 rng: np.random.Generator, config):
        super().__init__(si, name)
        self.si_ = si
        self.arm = arm
        self.checker = checker
        self.rng = rng
        self.config = config
        self.ws = make_workspace(arm)
        self.chain = chain_of(arm)       # the batched kernels' view of the arm (IK steps)
        self.stats: dict[str, float] = {}
        self._query: tuple[np.ndarray, np.ndarray] | None = None

    def set_query(self, q_start: np.ndarray, q_goal: np.ndarray) -> None:
        """The start and goal as arrays. (Reading them back from OMPL's ProblemDefinition in Python is
        unsafe with the ompl 2.0.1 bindings: the returned state wrappers free states OMPL still owns.)"""
        self._query = (np.asarray(q_start, float).copy(), np.asarray(q_goal, float).copy())

    def query(self) -> tuple[np.ndarray, np.ndarray]:
        if self._query is None:
            raise RuntimeError(f"{type(self).__name__}.solve: call set_query(q_start, q_goal) first")
        return self._query

    def describe(self, found: bool) -> str:
        """One line on the last solve, for the PlanResult's reason."""
        raise NotImplementedError


@dataclass(frozen=True, slots=True)
class RunSettings:
    """The planner-independent part of a run (each planner's config carries these fields; construct it
    with keywords). ``smoother``: a name in :data:`~harvest.planning.smoothing.SMOOTHERS`, used when
    ``simplify``; ``shortcut_attempts`` bounds its random shortcuts."""

    name: str
    timeout_s: float
    motion_resolution: float
    final_check_resolution: float
    simplify: bool
    shortcut_attempts: int
    smoother: str = DEFAULT_SMOOTHER

    def __post_init__(self):
        for f in ("timeout_s", "motion_resolution", "final_check_resolution"):
            if not getattr(self, f) > 0:
                raise ValueError(f"RunSettings.{f}: must be > 0, got {getattr(self, f)}")
        if self.shortcut_attempts < 0:
            raise ValueError(f"RunSettings.shortcut_attempts: must be >= 0, got {self.shortcut_attempts}")
        if self.smoother not in SMOOTHERS:
            raise ValueError(f"RunSettings.smoother: one of {SMOOTHERS}, got {self.smoother!r}")


class PlanRecorder:
    """The timer boundaries and check count of one planning call, the same for every planner (issue #13):
    ``solve`` (the planner's search), ``smoothing`` and ``check`` (the final dense check) are each timed
    around exactly that step and summed over repeated stages (Bac's ε cascade); ``planning_time_s`` is
    the whole call from construction. ``checker`` is the caller's checker when it counts its checks,
    else a counting wrapper: plan, smooth and check through it so every configuration is counted.
    ``final_checker`` (default: ``checker``) does the final dense check, counted as well."""

    def __init__(self, arm: ArmModel, checker: CollisionChecker, stamp_ns: int = 0,
                 final_checker: CollisionChecker | None = None):
        self.t0 = time.perf_counter()
        self.arm = arm
        self.checker = counted(checker)
        self.final_checker = self.checker if final_checker is None else counted(final_checker)
        self.header = Header(stamp_ns, "world")
        self.rail = float(getattr(checker, "rail_position", 0.0))
        self._checks0 = check_count(self.checker)
        self._final0 = check_count(self.final_checker)
        self.solve_time_s = 0.0
        self.smoothing_time_s = 0.0
        self.check_time_s = 0.0
        self.jaic_raw = 0.0
        self.epsilon = 0.0

    @property
    def collision_checks(self) -> int:
        n = check_count(self.checker) - self._checks0
        return n if self.final_checker is self.checker else n + check_count(self.final_checker) - self._final0

    def timed_solve(self, ss: og.SimpleSetup, ptc) -> ob.PlannerStatus:
        """``ss.solve(ptc)`` (a PlannerTerminationCondition or seconds), timed as search."""
        t = time.perf_counter()
        try:
            return ss.solve(ptc)
        finally:
            self.solve_time_s += time.perf_counter() - t

    def smooth_and_check(self, raw: np.ndarray, rng: np.random.Generator, smoother: str | None,
                         resolution: float, attempts: int) -> tuple[np.ndarray, bool]:
        """The raw path's JAIC, the path smoothed by ``smoother`` (None = not smoothed) on ``checker`` and
        whether it passes the dense check at ``resolution`` per joint on ``final_checker``, each step on
        its own timer."""
        self.jaic_raw = jaic(raw)
        t = time.perf_counter()
        path = raw if smoother is None else smooth_path(raw, self.checker, rng, smoother, resolution, attempts)
        t1 = time.perf_counter()
        free = path_free_batched(self.final_checker, path, resolution)
        self.smoothing_time_s += t1 - t
        self.check_time_s += time.perf_counter() - t1
        return path, free

    def _result(self, status: PlanStatus, path: np.ndarray, reason: str) -> PlanResult:
        return PlanResult(self.header, status, self.arm.joint_names, path, self.rail, time.perf_counter() - self.t0,
                          path_length(path), jaic(path), reason, jaic_raw=self.jaic_raw,
                          solve_time_s=self.solve_time_s, smoothing_time_s=self.smoothing_time_s,
                          check_time_s=self.check_time_s, collision_checks=self.collision_checks,
                          epsilon=self.epsilon)

    def fail(self, status: PlanStatus, reason: str) -> PlanResult:
        """A result without a path (``jaic_raw`` kept: a path that failed the dense check had one)."""
        return self._result(status, np.empty((0, self.arm.nq)), reason)

    def success(self, path: np.ndarray, reason: str) -> PlanResult:
        path = np.array(path, dtype=float)
        path.flags.writeable = False
        return self._result(PlanStatus.SUCCESS, path, reason)


def plan_with(make_planner: Callable[[ob.SpaceInformation], PythonPlanner], arm: ArmModel, checker: CollisionChecker,
              start: np.ndarray, goal: np.ndarray, rng: np.random.Generator, run: RunSettings,
              stamp_ns: int = 0, final_checker: CollisionChecker | None = None) -> PlanResult:
    """Plan ``start`` → ``goal`` with the planner ``make_planner(si)`` builds; smooth and check the result
    (the final dense check on ``final_checker``, default ``checker``), with the timers and check count of
    :class:`PlanRecorder`."""
    n = arm.nq
    rec = PlanRecorder(arm, checker, stamp_ns, final_checker)
    checker = rec.checker
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    for label, q in (("start", start), ("goal", goal)):
        if q.shape != (n,):
            raise ValueError(f"{run.name}: {label} must have shape ({n},), got {q.shape}")
    if not arm.within_limits(start) or not checker.is_free(start):
        return rec.fail(PlanStatus.INVALID_START, f"start is invalid: {checker.check(start).reason or 'outside limits'}")
    if not arm.within_limits(goal) or not checker.is_free(goal):
        return rec.fail(PlanStatus.NO_GOAL, f"goal is invalid: {checker.check(goal).reason or 'outside limits'}")
    ss = joint_space_setup(arm, checker, start, goal, run.motion_resolution)
    planner = make_planner(ss.getSpaceInformation())
    if planner.checker is not checker and planner.checker is getattr(checker, "inner", None):
        planner.checker = checker        # count the search's checks too (a checker without a counter)
    planner.set_query(start, goal)
    ss.setPlanner(planner)
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_WARN)
    try:
        rec.timed_solve(ss, run.timeout_s)
        if not ss.haveExactSolutionPath():
            return rec.fail(PlanStatus.TIMEOUT, f"{run.name} found no path (wall-clock cap {run.timeout_s:.2f} s; "
                                                f"{planner.describe(False)})")
        raw = path_array(ss.getSolutionPath(), n)
    finally:
        ou.setLogLevel(level)
    raw[0], raw[-1] = start, goal
    # Edges were checked at the final check's samples and so are the smoother's: the result passes the
    # dense check; check anyway, a cheap guard against a checker that is not deterministic.
    path, free = rec.smooth_and_check(raw, rng, run.smoother if run.simplify else None, run.final_check_resolution,
                                      run.shortcut_attempts)
    if not free:
        return rec.fail(PlanStatus.INVALID_PATH, f"path failed the dense check at {run.final_check_resolution}")
    return rec.success(path, f"{planner.describe(True)}, {len(path)} waypoints")
