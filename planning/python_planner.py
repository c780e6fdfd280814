"""Running a planner written in Python as an OMPL planner: set-up, solve, smoothing and the final check.

The region-guided planner (Chen 2023) and the task-space RRT baseline are ``ob.Planner`` subclasses that
take their query as arrays (``set_query``) and keep ``stats``; this module gives them the same checks,
smoother and dense final check as the OMPL baselines in :mod:`harvest.planning.ompl_planners`, so comparisons are fair.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
from ompl import base as ob
from ompl import util as ou

from harvest.core.header import Header
from harvest.planning.arm_model import ArmModel, make_workspace
from harvest.planning.chain import chain_of
from harvest.planning.collision import CollisionChecker
from harvest.planning.ompl_setup import joint_space_setup, path_array
from harvest.planning.path_metrics import jaic, path_length
from harvest.planning.smoothing import shortcut
from harvest.planning.types import PlanResult, PlanStatus

__all__ = ["PythonPlanner", "RunSettings", "plan_with"]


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
    """The planner-independent part of a run (each planner's config carries these fields)."""

    name: str
    timeout_s: float
    motion_resolution: float
    final_check_resolution: float
    simplify: bool
    shortcut_attempts: int


def plan_with(make_planner: Callable[[ob.SpaceInformation], PythonPlanner], arm: ArmModel, checker: CollisionChecker,
              start: np.ndarray, goal: np.ndarray, rng: np.random.Generator, run: RunSettings,
              stamp_ns: int = 0) -> PlanResult:
    """Plan ``start`` → ``goal`` with the planner ``make_planner(si)`` builds; smooth and check the result."""
    n = arm.nq
    names = arm.joint_names
    header = Header(stamp_ns, "world")
    rail = float(getattr(checker, "rail_position", 0.0))
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    t0 = time.perf_counter()

    def fail(status: PlanStatus, reason: str) -> PlanResult:
        return PlanResult(header, status, names, np.empty((0, n)), rail, time.perf_counter() - t0, 0.0, 0.0, reason)

    for label, q in (("start", start), ("goal", goal)):
        if q.shape != (n,):
            raise ValueError(f"{run.name}: {label} must have shape ({n},), got {q.shape}")
    if not arm.within_limits(start) or not checker.is_free(start):
        return fail(PlanStatus.INVALID_START, f"start is invalid: {checker.check(start).reason or 'outside limits'}")
    if not arm.within_limits(goal) or not checker.is_free(goal):
        return fail(PlanStatus.NO_GOAL, f"goal is invalid: {checker.check(goal).reason or 'outside limits'}")
    ss = joint_space_setup(arm, checker, start, goal, run.motion_resolution)
    planner = make_planner(ss.getSpaceInformation())
    planner.set_query(start, goal)
    ss.setPlanner(planner)
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_WARN)
    try:
        ss.solve(run.timeout_s)
        if not ss.haveExactSolutionPath():
            return fail(PlanStatus.TIMEOUT, f"{run.name} found no path (wall-clock cap {run.timeout_s:.2f} s; "
                                            f"{planner.describe(False)})")
        raw = path_array(ss.getSolutionPath(), n)
    finally:
        ou.setLogLevel(level)
    raw[0], raw[-1] = start, goal
    # Edges were checked at the final check's samples and so are the shortcuts: the result passes the
    # dense check; check anyway, a cheap guard against a checker that is not deterministic.
    path = shortcut(raw, checker, rng, run.final_check_resolution, run.shortcut_attempts) if run.simplify else raw
    if not checker.path_free(path, run.final_check_resolution):
        return fail(PlanStatus.INVALID_PATH, f"path failed the dense check at {run.final_check_resolution}")
    path.flags.writeable = False
    return PlanResult(header, PlanStatus.SUCCESS, names, path, rail, time.perf_counter() - t0, path_length(path),
                      jaic(path), f"{planner.describe(True)}, {len(path)} waypoints")
