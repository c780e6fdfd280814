"""The OMPL set-up every planner shares: the arm's joint box as a state space, the collision checker as its
validity checker, the seed of OMPL's global RNG, and conversions between OMPL states and arrays."""
from __future__ import annotations

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from harvest.planning.arm_model import ArmModel
from harvest.planning.collision import CollisionChecker

__all__ = ["joint_space_setup", "set_ompl_seed", "state_array", "state_of", "path_array"]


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


def joint_space_setup(arm: ArmModel, checker: CollisionChecker, start: np.ndarray, goal: np.ndarray,
                      motion_resolution: float) -> og.SimpleSetup:
    """An OMPL SimpleSetup over the arm's joint box with ``checker`` as validity checker and the
    start/goal set; edges are checked every ``motion_resolution`` of joint-space distance."""
    n = arm.nq
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for j in range(n):
        bounds.setLow(j, float(arm.lower[j]))
        bounds.setHigh(j, float(arm.upper[j]))
    space.setBounds(bounds)
    # OMPL checks edges at this fraction of the space's extent: a fixed joint-space step.
    space.setLongestValidSegmentFraction(motion_resolution / space.getMaximumExtent())
    ss = og.SimpleSetup(space)

    def is_valid(state: ob.State) -> bool:
        return checker.is_free(state_array(state, n))

    ss.setStateValidityChecker(is_valid)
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
