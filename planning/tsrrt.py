"""Task-space RRT (TSRRT), the baseline of Chen 2023 §3.2, as an OMPL planner in Python.

OMPL's TSRRT (Shkolnik & Tedrake's task-space Voronoi bias) has no Python binding, so this follows its
algorithm: the tree lives in joint space but grows in task space. Each iteration samples a TCP point in
a box round the start and goal TCPs (the goal TCP with probability ``goal_bias``), takes the tree node
whose TCP is nearest to it, moves at most ``range_m`` towards it in task space and lifts that point to
joint space by IK seeded at the node (position-only, the redundancy pulled towards the goal
configuration, as the region-guided planner does); the new node is kept when the joint-space edge is
free. A node whose TCP comes within ``goal_radius_m`` of the goal TCP tries the straight edge to the
goal configuration. Parameters are ours (ASSUMPTION): Chen gives none for the baselines beyond OMPL's
defaults, and OMPL's TSRRT leaves the task space to the user.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from ompl import base as ob
from ompl import geometric as og

from harvest.planning.arm_model import ArmModel
from harvest.planning.collision import CollisionChecker
from harvest.planning.ik import position_ik_towards
from harvest.planning.kinematics import fk_tcp_position
from harvest.planning.ompl_setup import state_of
from harvest.planning.python_planner import PythonPlanner, RunSettings, plan_with
from harvest.planning.smoothing import DEFAULT_SMOOTHER, SMOOTHERS, segment_free_batched
from harvest.planning.types import PlanResult

__all__ = ["TsrrtConfig", "TaskSpaceRRT", "plan_tsrrt"]


@dataclass(frozen=True, slots=True)
class TsrrtConfig:
    """Task-space RRT settings (ASSUMPTION unless noted; units m, rad, s).

    range_m: largest task-space step of an extension. goal_bias: share of samples at the goal TCP
    (OMPL's default 0.05). workspace_margin_m: the sampling box is the start/goal TCP box grown by this.
    goal_radius_m: TCP distance to the goal at which the edge to the goal configuration is tried.
    max_joint_step: largest joint-space move of one lift. ik_iterations, ik_tolerance_m,
    null_space_gain: the lift's IK (see :func:`harvest.planning.ik.position_ik_towards`). The rest as for the
    other planners: 2 s time-out (Chen 2023 §3.2), edge check step, the smoother (``smoother``, one of
    :data:`~harvest.planning.smoothing.SMOOTHERS`), dense final check.
    """

    range_m: float = 0.1
    goal_bias: float = 0.05
    workspace_margin_m: float = 0.3
    goal_radius_m: float = 0.15
    max_joint_step: float = 0.8
    ik_iterations: int = 25
    ik_tolerance_m: float = 0.01
    null_space_gain: float = 0.3
    timeout_s: float = 2.0
    motion_resolution: float = 0.01
    final_check_resolution: float = 0.01
    simplify: bool = True
    shortcut_attempts: int = 60
    smoother: str = DEFAULT_SMOOTHER

    def __post_init__(self):
        if self.smoother not in SMOOTHERS:
            raise ValueError(f"TsrrtConfig.smoother: one of {SMOOTHERS}, got {self.smoother!r}")
        if not 0.0 <= self.goal_bias <= 1.0:
            raise ValueError(f"TsrrtConfig.goal_bias: a probability in [0, 1], got {self.goal_bias}")
        for f in ("range_m", "goal_radius_m", "max_joint_step", "timeout_s", "motion_resolution",
                  "final_check_resolution"):
            if not getattr(self, f) > 0:
                raise ValueError(f"TsrrtConfig.{f}: must be > 0, got {getattr(self, f)}")


class TaskSpaceRRT(PythonPlanner):
    """TSRRT over an OMPL RealVectorStateSpace of the arm's joints; the query is given by ``set_query``."""

    def __init__(self, si: ob.SpaceInformation, arm: ArmModel, checker: CollisionChecker,
                 rng: np.random.Generator, config: TsrrtConfig = TsrrtConfig()):
        super().__init__(si, "TSRRT", arm, checker, rng, config)

    def describe(self, found: bool) -> str:
        st = self.stats
        return f"{st.get('nodes', 0)} tree nodes from {st.get('iterations', 0)} task-space samples"

    def solve(self, ptc) -> ob.PlannerStatus:
        c = self.config
        t0 = time.perf_counter()
        q_start, q_goal = self.query()
        p_start, p_goal = fk_tcp_position(self.arm, self.ws, q_start), fk_tcp_position(self.arm, self.ws, q_goal)
        lo = np.minimum(p_start, p_goal) - c.workspace_margin_m
        hi = np.maximum(p_start, p_goal) + c.workspace_margin_m
        qs, tcps, parent = [q_start], [p_start], [-1]
        goal_node = -1
        iterations = 0
        if segment_free_batched(self.checker, q_start, q_goal, c.motion_resolution):
            qs.append(q_goal)
            tcps.append(p_goal)
            parent.append(0)
            goal_node = 1
        tcp_arr = np.array(tcps)
        while goal_node < 0 and not ptc() and time.perf_counter() - t0 < c.timeout_s:
            iterations += 1
            target = p_goal if self.rng.random() < c.goal_bias else self.rng.uniform(lo, hi)
            near = int(np.argmin(np.linalg.norm(tcp_arr - target, axis=1)))
            d = target - tcp_arr[near]
            dist = float(np.linalg.norm(d))
            step_to = tcp_arr[near] + d * min(1.0, c.range_m / max(dist, 1e-12))
            q = position_ik_towards(self.chain, qs[near], step_to, q_goal, iterations=c.ik_iterations,
                                    tolerance_m=c.ik_tolerance_m, null_space_gain=c.null_space_gain,
                                    max_move=c.max_joint_step)
            if np.linalg.norm(q - qs[near]) < 1e-6 or not self.checker.is_free(q):
                continue
            if not segment_free_batched(self.checker, qs[near], q, c.motion_resolution):
                continue
            p = fk_tcp_position(self.arm, self.ws, q)
            qs.append(q)
            parent.append(near)
            tcp_arr = np.vstack([tcp_arr, p])
            if (np.linalg.norm(p - p_goal) <= c.goal_radius_m
                    and segment_free_batched(self.checker, q, q_goal, c.motion_resolution)):
                qs.append(q_goal)
                parent.append(len(qs) - 2)
                tcp_arr = np.vstack([tcp_arr, p_goal])
                goal_node = len(qs) - 1
        self.stats = {"iterations": iterations, "nodes": len(qs), "time_s": time.perf_counter() - t0}
        if goal_node < 0:
            return ob.PlannerStatus(ob.PlannerStatus.TIMEOUT)
        chain = [goal_node]
        while parent[chain[-1]] >= 0:
            chain.append(parent[chain[-1]])
        path = og.PathGeometric(self.si_)
        for v in reversed(chain):
            path.append(state_of(self.si_, qs[v]))
        self.getProblemDefinition().addSolutionPath(path)
        return ob.PlannerStatus(ob.PlannerStatus.EXACT_SOLUTION)


def plan_tsrrt(arm: ArmModel, checker: CollisionChecker, start: np.ndarray, goal: np.ndarray,
               rng: np.random.Generator, config: TsrrtConfig = TsrrtConfig(), stamp_ns: int = 0) -> PlanResult:
    """A collision-free joint path from ``start`` to ``goal`` by TSRRT (same checker, smoother and dense
    final check as the other planners)."""
    c = config
    run = RunSettings(name="TSRRT", timeout_s=c.timeout_s, motion_resolution=c.motion_resolution,
                      final_check_resolution=c.final_check_resolution, simplify=c.simplify,
                      shortcut_attempts=c.shortcut_attempts, smoother=c.smoother)
    return plan_with(lambda si: TaskSpaceRRT(si, arm, checker, rng, c), arm, checker, start, goal, rng, run, stamp_ns)
