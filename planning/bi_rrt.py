"""Bac 2015's path planner: a balanced bi-directional RRT with a cascade of sampling resolutions (§2.3.3,
§4.2) and divide-and-conquer smoothing (§2.3.4).

At each fruit the bi-RRT runs with ε = 0.07; if no path was found within 1500 iterations, or the smoothed
path collided in the dense check, it runs again with ε = 0.05, then 0.03. Each stage is OMPL's
RRT-Connect (Kuffner & LaValle 2000, the planner Bac cites) with its range set from ε, on the same
batched edge check, smoothers, timers and check count as every other planner
(:class:`~harvest.planning.python_planner.PlanRecorder`).

ASSUMPTION (Bac leaves ε's unit open, "(–)"): ε is a step in the joint space normalised so that every
joint's range is 1, so RRT-Connect's range = ε × the RMS joint range (the joint box's diagonal / √n; 0.39
rad for the CROPS arm at ε = 0.07). Measured on the shared problems (seeds 0–2, 24 fruit), this reproduces
Bac 2015 Table 5 and §2.3.3: JAIC 0.78 before and 0.94 after divide and conquer (Bac: 0.73–0.74 and
0.91–0.94), median 10 iterations, at most 188 (Bac: mostly within 200). The other natural reading,
ε × the box's diagonal (OMPL's convention for its default range, 0.2 × diagonal), takes 1.17 rad steps:
JAIC 0.67 before and 0.79 after divide and conquer, because a path of long edges leaves the smoother
few vertices to choose from.

Departures from Bac 2015: edges are checked every ``motion_resolution`` per joint while the trees grow,
and the smoothed path at ``final_check_resolution`` per joint (Bac: ten interpolated configurations per
edge, after planning); with both steps equal and one checker, a smoothed path cannot collide in the dense
check, so the retry on a colliding smoothed path only fires with a different ``final_checker`` or a
``motion_resolution`` coarser than ``final_check_resolution``. An iteration is one pass of RRT-Connect's
main loop (one sample, one extension of one tree, one connection attempt of the other), counted through
OMPL's termination condition (:class:`~harvest.planning.ompl_setup.IterationLimit`). A wall-clock cap per
stage bounds each search as a safety net (Bac: 1500 iterations only, ~30 min in Matlab); when it is hit
the reason says so.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from harvest.planning.arm_model import ArmModel
from harvest.planning.collision import CollisionChecker
from harvest.planning.ompl_planners import PlannerConfig, check_endpoints, solve_ompl
from harvest.planning.python_planner import PlanRecorder
from harvest.planning.smoothing import SMOOTHERS
from harvest.planning.types import PlanResult, PlanStatus

__all__ = ["BiRrtConfig", "plan_bi_rrt", "range_of_epsilon"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class BiRrtConfig:
    """Bac 2015 §2.3.3 / §4.2 defaults.

    ``resolutions``: the ε cascade, tried in order (coarse first). ``max_iterations``: RRT-Connect
    iterations per stage (Bac: 1500, about twice the most any of his paths needed). ``smoother``: a name in
    SMOOTHERS (Bac's divide and conquer, §2.3.4; ``shortcut_attempts`` bounds the random shortcuts of the
    others). ``stage_timeout_s``: wall-clock safety cap per stage (s), reported when hit.
    ``motion_resolution`` / ``final_check_resolution``: per-joint steps of the edge check while planning
    and of the dense check of the smoothed path (rad / m).
    """

    resolutions: tuple[float, ...] = (0.07, 0.05, 0.03)
    max_iterations: int = 1500
    smoother: str = "divide_and_conquer"
    shortcut_attempts: int = 60
    stage_timeout_s: float = 2.0
    motion_resolution: float = 0.01
    final_check_resolution: float = 0.01

    def __post_init__(self):
        eps = tuple(float(e) for e in self.resolutions)
        if not eps or not all(0.0 < e <= 1.0 for e in eps):
            raise ValueError(f"BiRrtConfig.resolutions: one or more ε in (0, 1], got {self.resolutions!r}")
        object.__setattr__(self, "resolutions", eps)
        if isinstance(self.max_iterations, bool) or not isinstance(self.max_iterations, int) or self.max_iterations < 1:
            raise ValueError(f"BiRrtConfig.max_iterations: an int >= 1, got {self.max_iterations!r}")
        if self.smoother not in SMOOTHERS:
            raise ValueError(f"BiRrtConfig.smoother: one of {SMOOTHERS}, got {self.smoother!r}")
        if self.shortcut_attempts < 0:
            raise ValueError(f"BiRrtConfig.shortcut_attempts: must be >= 0, got {self.shortcut_attempts}")
        for f in ("stage_timeout_s", "motion_resolution", "final_check_resolution"):
            if not getattr(self, f) > 0:
                raise ValueError(f"BiRrtConfig.{f}: must be > 0, got {getattr(self, f)}")


def range_of_epsilon(arm: ArmModel, epsilon: float) -> float:
    """RRT-Connect's range for Bac's ε (see the module's ASSUMPTION): ε × the RMS joint range."""
    spans = np.asarray(arm.upper, float) - np.asarray(arm.lower, float)
    return float(epsilon) * float(np.linalg.norm(spans)) / np.sqrt(len(spans))


def plan_bi_rrt(arm: ArmModel, checker: CollisionChecker, start: np.ndarray, goal: np.ndarray, seed: int,
                config: BiRrtConfig = BiRrtConfig(), stamp_ns: int = 0,
                final_checker: CollisionChecker | None = None) -> PlanResult:
    """A collision-free joint path from ``start`` to ``goal`` (both (n,)) by Bac 2015's ε cascade.

    ``seed`` (>= 1) seeds every stage's OMPL RNG and smoother: the same seed, inputs and checker give the
    same path. ``final_checker`` (default ``checker``) does the dense check of each smoothed path. The
    result's ``epsilon`` is the ε whose path was kept (0 when none was); ``reason`` lists every stage
    tried; timers and ``collision_checks`` sum over the stages.
    """
    if not 0 < seed < 2**32:
        raise ValueError(f"plan_bi_rrt.seed: must be in [1, 2**32), got {seed}")
    c = config
    rec = PlanRecorder(arm, checker, stamp_ns, final_checker)
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    failed = check_endpoints(rec, start, goal, "plan_bi_rrt")
    if failed is not None:
        return failed
    seeds = np.random.default_rng(seed).integers(1, 2**31, size=(len(c.resolutions), 2))
    stages: list[str] = []
    any_path = False
    for (plan_seed, smooth_seed), eps in zip(seeds, c.resolutions):
        stage = PlannerConfig(algorithm="rrt_connect", timeout_s=c.stage_timeout_s,
                              motion_resolution=c.motion_resolution, final_check_resolution=c.final_check_resolution,
                              range=range_of_epsilon(arm, eps), simplify=True, smoother=c.smoother,
                              shortcut_attempts=c.shortcut_attempts, max_iterations=c.max_iterations)
        raw, how = solve_ompl(rec, start, goal, int(plan_seed), stage)
        if raw is None:
            stages.append(f"ε {eps:g}: {how}")
            continue
        any_path = True
        path, free = rec.smooth_and_check(raw, np.random.default_rng(int(smooth_seed)), c.smoother,
                                          c.final_check_resolution, c.shortcut_attempts)
        if not free:
            stages.append(f"ε {eps:g}: {how}, smoothed path collided in the dense check")
            continue
        stages.append(f"ε {eps:g}: {how}, {len(raw)} → {len(path)} waypoints by {c.smoother}")
        rec.epsilon = eps
        return rec.success(path, "bi-RRT " + "; ".join(stages))
    reason = "bi-RRT " + "; ".join(stages)
    log.info("bi-RRT failed: %s", reason)
    return rec.fail(PlanStatus.INVALID_PATH if any_path else PlanStatus.TIMEOUT, reason)
