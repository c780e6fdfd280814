"""Joint trajectory controller: validates a goal, streams it to a driver, watches tracking, reports.

Behaves like ros2_control's joint_trajectory_controller in the respects that matter here: goals are
rejected before motion if they break limits or do not start at the current state; a tracking error
beyond the path tolerance aborts; the goal succeeds once the final point is held within the goal
tolerance; cancel stops at the current position.
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Callable

import numpy as np

from harvest.control.joint_driver import DriverFault, JointDriver
from harvest.control.types import (
    ControllerFeedback,
    ControllerGoal,
    ControllerResult,
    ControllerStatus,
    JointState,
    JointTrajectory,
)
from harvest.core.header import Header

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class JointLimits:
    """Per-joint limits, (n,) each: position (rad or m), velocity (/s), acceleration (/s²)."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    start_tolerance: float = 0.02       # rad or m: the trajectory must start this close to the current state
    path_tolerance: float = 0.08        # tracking error that aborts the goal
    goal_tolerance: float = 1e-3        # final-point error for success
    settle_timeout_s: float = 2.0       # time allowed after the last point to reach the goal tolerance
    limit_slack: float = 1.02           # trajectory velocity/acceleration may exceed limits by 2 % (sampling)
    feedback_every: int = 10            # cycles between feedback/state messages


class JointTrajectoryController:
    """Executes ControllerGoals on one JointDriver; one goal at a time."""

    def __init__(self, name: str, driver: JointDriver, limits: JointLimits,
                 config: ControllerConfig = ControllerConfig()):
        self.name = name
        self.driver = driver
        self.limits = limits
        self.config = config
        self._busy = threading.Lock()
        self._cancel = threading.Event()

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.driver.joint_names)

    def state(self) -> JointState:
        pos, vel = self.driver.read()
        return JointState(Header(self.driver.now_ns(), self.name), self.joint_names, pos.copy(), vel.copy())

    def validate(self, goal: ControllerGoal) -> str:
        """Empty string when the goal is acceptable, else the reason it is rejected."""
        tr: JointTrajectory = goal.trajectory
        lim, c = self.limits, self.config
        if tr.joint_names != self.joint_names:
            return f"joint names {tr.joint_names} do not match controller joints {self.joint_names}"
        low = np.flatnonzero(np.any(tr.q < lim.lower - 1e-9, axis=0))
        high = np.flatnonzero(np.any(tr.q > lim.upper + 1e-9, axis=0))
        if len(low) or len(high):
            bad = [self.joint_names[i] for i in (*low, *high)]
            return f"positions outside joint limits on {bad}"
        vel = np.flatnonzero(np.any(np.abs(tr.qd) > lim.velocity * c.limit_slack, axis=0))
        if len(vel):
            return f"velocity limit exceeded on {[self.joint_names[i] for i in vel]}"
        acc = np.flatnonzero(np.any(np.abs(tr.qdd) > lim.acceleration * c.limit_slack, axis=0))
        if len(acc):
            return f"acceleration limit exceeded on {[self.joint_names[i] for i in acc]}"
        pos, _ = self.driver.read()
        err = float(np.max(np.abs(tr.q[0] - pos)))
        if err > c.start_tolerance:
            return f"trajectory starts {err:.4f} from the current state (tolerance {c.start_tolerance})"
        return ""

    def cancel(self) -> None:
        self._cancel.set()

    def execute(self, goal: ControllerGoal,
                on_feedback: Callable[[ControllerFeedback], None] = lambda fb: None) -> ControllerResult:
        """Run the goal to completion (blocking); never raises for a bad goal or a fault: it reports."""
        if not self._busy.acquire(blocking=False):
            return self._result(goal, ControllerStatus.REJECTED, "controller busy with another goal")
        try:
            reason = self.validate(goal)
            if reason:
                log.warning("%s rejected goal %s: %s", self.name, goal.goal_id, reason)
                return self._result(goal, ControllerStatus.REJECTED, reason)
            self._cancel.clear()
            return self._track(goal, on_feedback)
        finally:
            self._busy.release()

    def _track(self, goal: ControllerGoal, on_feedback) -> ControllerResult:
        tr, c, drv = goal.trajectory, self.config, self.driver
        t, k = 0.0, 0
        end = tr.duration_s
        try:
            while True:
                if self._cancel.is_set():
                    pos, _ = drv.read()
                    drv.write(pos, np.zeros_like(pos))
                    return self._result(goal, ControllerStatus.CANCELLED, "cancelled on request")
                if t <= end:
                    q_ref = np.array([np.interp(t, tr.times, tr.q[:, j]) for j in range(tr.q.shape[1])])
                    qd_ref = np.array([np.interp(t, tr.times, tr.qd[:, j]) for j in range(tr.q.shape[1])])
                else:
                    q_ref, qd_ref = tr.q[-1], np.zeros(tr.q.shape[1])
                drv.write(q_ref, qd_ref)
                drv.wait_cycle()
                t += drv.period_s
                k += 1
                pos, vel = drv.read()
                err = float(np.max(np.abs(pos - q_ref)))
                if err > c.path_tolerance:
                    drv.write(pos, np.zeros_like(pos))
                    return self._result(goal, ControllerStatus.ABORTED,
                                        f"tracking error {err:.4f} > path tolerance {c.path_tolerance} at t={t:.2f} s")
                if k % c.feedback_every == 0:
                    on_feedback(ControllerFeedback(Header(drv.now_ns(), self.name), goal.goal_id, self.state(),
                                                   float(min(t / end, 1.0)) if end > 0 else 1.0))
                if t > end:
                    final_err = float(np.max(np.abs(pos - tr.q[-1])))
                    if final_err <= c.goal_tolerance:
                        return self._result(goal, ControllerStatus.SUCCEEDED, "")
                    if t > end + c.settle_timeout_s:
                        return self._result(goal, ControllerStatus.ABORTED,
                                            f"final error {final_err:.4f} > goal tolerance {c.goal_tolerance} "
                                            f"after {c.settle_timeout_s} s")
        except DriverFault as fault:
            return self._result(goal, ControllerStatus.ABORTED, f"driver fault: {fault}")

    def _result(self, goal: ControllerGoal, status: ControllerStatus, reason: str) -> ControllerResult:
        return ControllerResult(Header(self.driver.now_ns(), self.name), goal.goal_id, status, self.state(), reason)
