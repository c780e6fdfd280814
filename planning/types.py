"""Messages at the planning boundary: harvest targets, goal configurations and plan results."""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from harvest.core.header import Header, InvalidMessage, check_array, check_finite_scalar, check_type
from harvest.mapping.types import FruitPrimitive

__all__ = ["HarvestTarget", "GoalConfiguration", "GoalStatus", "PlanStatus", "PlanResult"]


@dataclass(frozen=True, slots=True)
class HarvestTarget:
    """A fruit chosen for harvest, as mapped."""

    header: Header
    fruit: FruitPrimitive

    def __post_init__(self):
        check_type(self, "header", Header)
        check_type(self, "fruit", FruitPrimitive)


class GoalStatus(Enum):
    FOUND = "found"
    OUT_OF_REACH = "out_of_reach"   # no IK solution at any azimuth / robot position
    ALL_COLLIDE = "all_collide"     # IK solutions exist but every one collides


@dataclass(frozen=True, slots=True)
class GoalConfiguration:
    """Goal of Bac 2015 §2.3.2: joint vector q at end-effector azimuth φ_EE, deviation φ_Dev (Eq. 1).

    ``q`` is empty (shape (0,)) when ``status`` is not FOUND; ``reason`` then says why.
    """

    header: Header
    fruit_instance: int
    status: GoalStatus
    q: np.ndarray            # (n,) float64 joint offsets (rad / m), or (0,) when not found
    phi_ee: float            # rad
    phi_dev: float           # rad, |φ_Fruit − φ_EE|
    rail_position: float     # m, platform position along the rail (world x)
    reason: str

    def __post_init__(self):
        check_type(self, "header", Header)
        check_type(self, "status", GoalStatus)
        q = check_array(self, "q", np.float64, (None,))
        if (self.status is GoalStatus.FOUND) != (q.size > 0):
            raise InvalidMessage("GoalConfiguration", "q", f"must be non-empty exactly when status is FOUND "
                                 f"(status {self.status.value}, {q.size} values)")
        for f in ("phi_ee", "phi_dev", "rail_position"):
            check_finite_scalar(self, f)
        check_type(self, "reason", str)
        object.__setattr__(self, "fruit_instance", int(self.fruit_instance))


class PlanStatus(Enum):
    SUCCESS = "success"
    NO_GOAL = "no_goal"
    INVALID_START = "invalid_start"
    TIMEOUT = "timeout"             # the planner found no path in its time budget
    INVALID_PATH = "invalid_path"   # a path was found but failed the final dense check


@dataclass(frozen=True, slots=True)
class PlanResult:
    """A collision-free joint path from start to goal (or why there is none), with timings and metrics.

    ``path`` is (K, n) waypoints including start and goal; (0, n) unless status is SUCCESS.

    Schema 1.1 (issue #13) appended, all defaulting to 0 so a 1.0 payload still decodes (proto3 has no
    presence): ``jaic_raw`` (Bac 2015 Eq. 5 of the planner's path before smoothing), ``solve_time_s``
    (the planner's search), ``smoothing_time_s``, ``check_time_s`` (the final dense check on the
    planner's checker), ``collision_checks`` (configurations checked during the whole call: search,
    smoothing, final check) and ``epsilon`` (Bac 2015 §2.3.3's sampling resolution whose path was kept;
    0 for planners without one). ``planning_time_s`` stays the whole call's wall time.
    """

    SCHEMA_VERSION = (1, 1)

    header: Header
    status: PlanStatus
    joint_names: tuple[str, ...]
    path: np.ndarray              # (K, n) float64
    rail_position: float          # m
    planning_time_s: float
    path_length: float            # Σ‖Δq‖₂ over the path (joint space)
    jaic: float                   # Bac 2015 Eq. 5, in (0, 1]; 0 when no path
    reason: str
    jaic_raw: float = 0.0         # JAIC before smoothing; 0 when no path
    solve_time_s: float = 0.0     # s, the planner's search
    smoothing_time_s: float = 0.0  # s
    check_time_s: float = 0.0     # s, the final dense check
    collision_checks: int = 0     # configurations checked in the whole call
    epsilon: float = 0.0          # Bac 2015 ε of the kept path; 0 = planner without one

    def __post_init__(self):
        check_type(self, "header", Header)
        check_type(self, "status", PlanStatus)
        names = tuple(self.joint_names)
        object.__setattr__(self, "joint_names", names)
        path = check_array(self, "path", np.float64, (None, len(names)))
        if self.status is PlanStatus.SUCCESS and len(path) < 2:
            raise InvalidMessage("PlanResult", "path", f"a successful plan needs >= 2 waypoints, got {len(path)}")
        if self.status is not PlanStatus.SUCCESS and len(path):
            raise InvalidMessage("PlanResult", "path", f"must be empty when status is {self.status.value}")
        check_finite_scalar(self, "rail_position")
        check_finite_scalar(self, "planning_time_s", minimum=0.0)
        check_finite_scalar(self, "path_length", minimum=0.0)
        check_finite_scalar(self, "jaic", minimum=0.0)
        check_type(self, "reason", str)
        for f in ("jaic_raw", "solve_time_s", "smoothing_time_s", "check_time_s", "epsilon"):
            check_finite_scalar(self, f, minimum=0.0)
        checks = self.collision_checks
        if isinstance(checks, bool) or not isinstance(checks, (int, np.integer)) or checks < 0:
            raise InvalidMessage("PlanResult", "collision_checks", f"must be an int >= 0, got {checks!r}")
        object.__setattr__(self, "collision_checks", int(checks))
