"""Messages at the control boundary: timed trajectories, controller goals, feedback, results, joint states."""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from harvest.core.header import Header, InvalidMessage, check_array, check_finite_scalar, check_type

__all__ = ["JointTrajectory", "JointState", "ControllerGoal", "ControllerFeedback", "ControllerResult",
           "ControllerStatus", "ControllerCancel"]


def _check_names(owner, field="joint_names") -> tuple[str, ...]:
    names = tuple(getattr(owner, field))
    if not names or not all(isinstance(n, str) and n for n in names):
        raise InvalidMessage(type(owner).__name__, field, "must be a non-empty tuple of non-empty strings")
    if len(set(names)) != len(names):
        raise InvalidMessage(type(owner).__name__, field, f"duplicate names in {names}")
    object.__setattr__(owner, field, names)
    return names


@dataclass(frozen=True, slots=True)
class JointTrajectory:
    """Positions, velocities and accelerations at strictly increasing times from the trajectory start."""

    header: Header
    joint_names: tuple[str, ...]
    times: np.ndarray   # (K,) float64 s, times[0] == 0
    q: np.ndarray       # (K, n) float64 rad or m
    qd: np.ndarray      # (K, n) float64 rad/s or m/s
    qdd: np.ndarray     # (K, n) float64 rad/s² or m/s²

    def __post_init__(self):
        check_type(self, "header", Header)
        n = len(_check_names(self))
        t = check_array(self, "times", np.float64, (None,))
        if len(t) < 2:
            raise InvalidMessage("JointTrajectory", "times", f"needs at least 2 samples, got {len(t)}")
        if t[0] != 0.0:
            raise InvalidMessage("JointTrajectory", "times", f"must start at 0, got {t[0]}")
        if np.any(np.diff(t) <= 0):
            raise InvalidMessage("JointTrajectory", "times", "must be strictly increasing")
        for f in ("q", "qd", "qdd"):
            check_array(self, f, np.float64, (len(t), n))

    @property
    def duration_s(self) -> float:
        return float(self.times[-1])


@dataclass(frozen=True, slots=True)
class JointState:
    """Measured joint positions and velocities."""

    header: Header
    joint_names: tuple[str, ...]
    position: np.ndarray  # (n,) float64
    velocity: np.ndarray  # (n,) float64

    def __post_init__(self):
        check_type(self, "header", Header)
        n = len(_check_names(self))
        check_array(self, "position", np.float64, (n,))
        check_array(self, "velocity", np.float64, (n,))


@dataclass(frozen=True, slots=True)
class ControllerGoal:
    """Execute ``trajectory``; ``goal_id`` ties feedback, result and cancel requests to it."""

    header: Header
    goal_id: str
    trajectory: JointTrajectory

    def __post_init__(self):
        check_type(self, "header", Header)
        if not isinstance(self.goal_id, str) or not self.goal_id:
            raise InvalidMessage("ControllerGoal", "goal_id", "must be a non-empty string")
        check_type(self, "trajectory", JointTrajectory)


@dataclass(frozen=True, slots=True)
class ControllerFeedback:
    header: Header
    goal_id: str
    state: JointState
    progress: float  # 0..1 of the trajectory duration

    def __post_init__(self):
        check_type(self, "header", Header)
        check_type(self, "state", JointState)
        p = check_finite_scalar(self, "progress")
        if not 0.0 <= p <= 1.0:
            raise InvalidMessage("ControllerFeedback", "progress", f"must be in [0, 1], got {p}")


class ControllerStatus(Enum):
    ACCEPTED = "accepted"
    SUCCEEDED = "succeeded"
    REJECTED = "rejected"      # goal refused before motion (limits, names, busy)
    ABORTED = "aborted"        # a fault during motion (tracking error, e-stop)
    CANCELLED = "cancelled"


@dataclass(frozen=True, slots=True)
class ControllerResult:
    header: Header
    goal_id: str
    status: ControllerStatus
    final_state: JointState
    reason: str

    def __post_init__(self):
        check_type(self, "header", Header)
        check_type(self, "status", ControllerStatus)
        check_type(self, "final_state", JointState)
        check_type(self, "reason", str)


@dataclass(frozen=True, slots=True)
class ControllerCancel:
    """Request to stop the goal ``goal_id`` where it is."""

    header: Header
    goal_id: str

    def __post_init__(self):
        check_type(self, "header", Header)
        if not isinstance(self.goal_id, str) or not self.goal_id:
            raise InvalidMessage("ControllerCancel", "goal_id", "must be a non-empty string")
