"""The platform interlock across processes: a controller node sees the other controller (arm or rail)
through its state (20 Hz), health (5 Hz), feedback and results on the bus, and doubts it when they go stale.

A :class:`RemoteControllerView` stands in for the other controller in :class:`PlatformInterlock`: busy
while the newest of its health, feedback and result (by stamp) says a goal runs, or its joints move; ``doubt()`` names why it cannot be trusted (never
heard, state or health stale), and the interlock refuses a goal on any doubt. Within one process the
interlock is exact; across two it lags by up to one health period plus the link latency (a goal the other
controller accepted in the last ~0.2 s may not be seen yet). The planner commands one controller at a time,
so its own goals never meet in that window.
"""
from __future__ import annotations

import threading
import time

import numpy as np

from harvest.bridge import keys
from harvest.bridge.bus import Bus
from harvest.control.types import (
    ControllerFeedback,
    ControllerHealth,
    ControllerMode,
    ControllerResult,
    ControllerStatus,
    JointState,
)

#: State older than this (s; 10 state periods at 20 Hz) makes the other controller doubtful.
STATE_STALE_S = 0.5
#: Health older than this (s; 5 health periods at 5 Hz) makes it doubtful.
HEALTH_STALE_S = 1.0
#: Joints faster than this (rad/s or m/s) count as moving: the interlock's still speed.
MOVING_SPEED = 5e-3
#: Results that end a running goal.
_FINAL = frozenset({ControllerStatus.SUCCEEDED, ControllerStatus.ABORTED, ControllerStatus.CANCELLED})


class RemoteControllerView:
    """The other controller of the robot as the interlock sees it over the bus."""

    def __init__(self, bus: Bus, name: str, robot: str = keys.DEFAULT_ROBOT):
        self.name = name
        k = keys.controller(name, robot)
        self._lock = threading.Lock()
        self._state: tuple[float, JointState] | None = None
        self._health: tuple[float, ControllerHealth] | None = None
        self._activity: tuple[int, bool] | None = None   # (stamp, busy) of the newest health/feedback/result
        self._subs = [bus.subscribe(k.state, self._on_state), bus.subscribe(k.health, self._on_health),
                      bus.subscribe(k.feedback, self._on_feedback), bus.subscribe(k.result, self._on_result)]

    def _saw(self, stamp_ns: int, busy: bool) -> None:
        if self._activity is None or stamp_ns >= self._activity[0]:
            self._activity = (stamp_ns, busy)

    def _on_state(self, state: JointState) -> None:
        with self._lock:
            self._state = (time.monotonic(), state)

    def _on_health(self, health: ControllerHealth) -> None:
        with self._lock:
            self._health = (time.monotonic(), health)
            self._saw(health.header.stamp_ns, health.mode is not ControllerMode.IDLE)

    def _on_feedback(self, feedback: ControllerFeedback) -> None:
        with self._lock:
            self._saw(feedback.header.stamp_ns, True)

    def _on_result(self, result: ControllerResult) -> None:
        # A final result ends the goal: idle from its stamp on, without waiting for the next health (5 Hz).
        # A REJECTED result is a refused new goal: it says nothing of one that runs.
        if result.status in _FINAL:
            with self._lock:
                self._saw(result.header.stamp_ns, False)

    def doubt(self) -> str:
        """"" when the view is fresh, else why the other controller cannot be trusted."""
        now = time.monotonic()
        with self._lock:
            state, health = self._state, self._health
        if state is None or health is None:
            return f"the {self.name} controller has not been heard (state and health)"
        if now - state[0] > STATE_STALE_S:
            return f"the {self.name} controller's state is {now - state[0]:.1f} s old"
        if now - health[0] > HEALTH_STALE_S:
            return f"the {self.name} controller's health is {now - health[0]:.1f} s old"
        return ""

    @property
    def busy(self) -> bool:
        with self._lock:
            state, activity = self._state, self._activity
        if state is None or activity is None:
            return True
        return activity[1] or float(np.max(np.abs(state[1].velocity), initial=0.0)) > MOVING_SPEED

    def measured(self) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            state = self._state
        if state is None:
            raise RuntimeError(f"the {self.name} controller has not been heard")
        return state[1].position.copy(), state[1].velocity.copy()

    def close(self) -> None:
        for sub in self._subs:
            sub.close()
