"""The OMPL set-up every planner shares: the arm's joint box as a state space, the collision checker as its
validity checker and (batched) motion validator, an iteration cap as a termination condition, the seed of
OMPL's global RNG, and conversions between OMPL states and arrays.

Same checking mode for every planner (issue #13): OMPL's planners check edges through
:class:`BatchedMotionValidator`, which is :func:`~harvest.planning.smoothing.segment_free_batched` at
``motion_resolution`` per joint, exactly what the Python planners call, instead of OMPL's discrete
validator (state by state, at a fraction of the space's Euclidean extent).
"""
from __future__ import annotations

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from harvest.planning.arm_model import ArmModel
from harvest.planning.collision import CollisionChecker
from harvest.planning.smoothing import segment_free_batched

__all__ = ["joint_space_setup", "set_ompl_seed", "state_array", "state_of", "path_array", "BatchedMotionValidator",
           "IterationLimit", "termination"]


def set_ompl_seed(seed: int) -> None:
    """Seed OMPL's global seed generator: RNGs created afterwards (planner, sampler, simplifier) are
    deterministic. OMPL logs an error when some RNG already exists; the reseed works anyway (checked
    with ompl 2.0.1), so the message is silenced."""
    if not 0 < seed < 2**32:
        raise ValueError(f"OMPL seed must be in [1, 2**32), got {seed}")
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(int(seed))
    finally:
        ou.setLogLevel(level)


def state_array(state: ob.State, n: int) -> np.ndarray:
    """(n,) joint values of an OMPL RealVector state."""
    return np.fromiter((state[i] for i in range(n)), dtype=float, count=n)


class BatchedMotionValidator(ob.MotionValidator):
    """OMPL's motion check as the Python planners do it: the straight segment sampled every ``resolution``
    per joint (rad / m), checked in batches, coarse to fine. Answers ``checkMotion(s1, s2)``. With ompl
    2.0.1's bindings every check reached Python in that form in our trials, KPIECE's too (one call per
    iteration); a ``lastValid`` output, where a planner asks for one, is left at OMPL's initial value, so
    a partly valid motion is dropped, never kept."""

    def __init__(self, si: ob.SpaceInformation, checker: CollisionChecker, n: int, resolution: float):
        super().__init__(si)
        if not resolution > 0:
            raise ValueError(f"BatchedMotionValidator.resolution: must be > 0, got {resolution}")
        self.checker = checker
        self.n = n
        self.resolution = float(resolution)

    def checkMotion(self, s1: ob.State, s2: ob.State, *last_valid) -> bool:     # noqa: N802 (OMPL's name)
        return segment_free_batched(self.checker, state_array(s1, self.n), state_array(s2, self.n), self.resolution)


class IterationLimit:
    """A termination function that stops a planner after ``max_iterations`` evaluations (0 = never).

    OMPL's planners evaluate their termination condition once per iteration of their main loop (RRT-Connect:
    one sample, one extension of one tree, one connection attempt of the other), plus once or twice while
    adding the start and goal states, so ``evaluations`` bounds the iterations from above by that much."""

    def __init__(self, max_iterations: int):
        if max_iterations < 0:
            raise ValueError(f"IterationLimit.max_iterations: must be >= 0 (0 = no cap), got {max_iterations}")
        self.max_iterations = int(max_iterations)
        self.evaluations = 0

    def __call__(self) -> bool:
        self.evaluations += 1
        return 0 < self.max_iterations < self.evaluations

    @property
    def hit(self) -> bool:
        return 0 < self.max_iterations < self.evaluations

    @property
    def iterations(self) -> int:
        """Evaluations that let the planner go on (the one that stopped it is not an iteration)."""
        return min(self.evaluations, self.max_iterations) if self.max_iterations else self.evaluations


def termination(limit: IterationLimit, timeout_s: float) -> ob.PlannerTerminationCondition:
    """Stop at the iteration cap or after ``timeout_s`` of wall clock (the safety cap), whichever is first."""
    if not timeout_s > 0:
        raise ValueError(f"termination.timeout_s: must be > 0, got {timeout_s}")
    return ob.plannerOrTerminationCondition(ob.PlannerTerminationCondition(limit),
                                            ob.timedPlannerTerminationCondition(float(timeout_s)))


def joint_space_setup(arm: ArmModel, checker: CollisionChecker, start: np.ndarray, goal: np.ndarray,
                      motion_resolution: float) -> og.SimpleSetup:
    """An OMPL SimpleSetup over the arm's joint box with ``checker`` as validity checker and the start/goal
    set; edges OMPL's planners check go through :class:`BatchedMotionValidator` at ``motion_resolution``
    per joint."""
    n = arm.nq
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for j in range(n):
        bounds.setLow(j, float(arm.lower[j]))
        bounds.setHigh(j, float(arm.upper[j]))
    space.setBounds(bounds)
    # Only OMPL code that bypasses the motion validator (e.g. its path simplifier's interpolation) uses
    # this: the same step, as a fraction of the space's extent.
    space.setLongestValidSegmentFraction(motion_resolution / space.getMaximumExtent())
    ss = og.SimpleSetup(space)

    def is_valid(state: ob.State) -> bool:
        return checker.is_free(state_array(state, n))

    ss.setStateValidityChecker(is_valid)
    si = ss.getSpaceInformation()
    validator = BatchedMotionValidator(si, checker, n, motion_resolution)
    si.setMotionValidator(validator)
    ss.motion_validator = validator          # keep the Python side alive as long as the set-up
    s, g = space.allocState(), space.allocState()
    for j in range(n):
        s[j] = float(start[j])
        g[j] = float(goal[j])
    ss.setStartAndGoalStates(s, g)
    return ss


def state_of(si: ob.SpaceInformation, q: np.ndarray):
    """A fresh OMPL state holding ``q``."""
    s = si.allocState()
    for i, v in enumerate(q):
        s[i] = float(v)
    return s


def path_array(p: og.PathGeometric, n: int) -> np.ndarray:
    """(K, n) waypoints of an OMPL geometric path."""
    return np.array([[p.getState(i)[j] for j in range(n)] for i in range(p.getStateCount())])
