"""Controllers on Zenoh: a node serving goals to a JointTrajectoryController, and the client that sends them.

Protocol per controller (keys in bridge.keys): the goal queryable answers ACCEPTED or REJECTED at once
(a ControllerResult); execution then publishes feedback and joint states, and one final result on the
result topic; a ControllerCancel on the cancel topic stops the goal. Idle nodes publish their joint
state at ``idle_state_hz`` so a client can learn where the hardware is.
"""
from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass

from harvest.bridge import keys
from harvest.bridge.bus import Bus, TransportTimeout
from harvest.control.joint_trajectory_controller import JointTrajectoryController
from harvest.control.types import (
    ControllerCancel,
    ControllerFeedback,
    ControllerGoal,
    ControllerResult,
    ControllerStatus,
    JointState,
)
from harvest.core.header import Header

log = logging.getLogger(__name__)

#: The client keeps the latest feedback messages only (a 100 Hz controller would otherwise grow the list
#: without bound over a day of harvesting).
FEEDBACK_KEPT = 256


class ControllerNode:
    """Serves one controller on ``bus`` under ``harvest/<robot>/control/<name>/...``."""

    def __init__(self, bus: Bus, controller: JointTrajectoryController, robot: str = keys.DEFAULT_ROBOT,
                 idle_state_hz: float = 5.0):
        self.bus = bus
        self.controller = controller
        self.keys = keys.controller(controller.name, robot)
        self.idle_state_hz = idle_state_hz
        self._worker: threading.Thread | None = None
        self._active_goal = ""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._service = bus.serve(self.keys.goal, self._on_goal)
        self._cancel_sub = bus.subscribe(self.keys.cancel, self._on_cancel)
        self._idle = threading.Thread(target=self._idle_loop, name=f"{controller.name}-state", daemon=True)
        self._idle.start()

    def _on_goal(self, goal: ControllerGoal) -> ControllerResult:
        with self._lock:
            if self._active_goal:
                return self._reply(goal, ControllerStatus.REJECTED, f"busy with goal {self._active_goal}")
            reason = self.controller.validate(goal)
            if reason:
                return self._reply(goal, ControllerStatus.REJECTED, reason)
            self._active_goal = goal.goal_id
            self._worker = threading.Thread(target=self._run, args=(goal,), name=f"{self.controller.name}-exec",
                                            daemon=True)
            self._worker.start()
            return self._reply(goal, ControllerStatus.ACCEPTED, "")

    def _reply(self, goal: ControllerGoal, status: ControllerStatus, reason: str) -> ControllerResult:
        return ControllerResult(Header(time.time_ns(), self.controller.name), goal.goal_id, status,
                                self.controller.state(), reason)

    def _run(self, goal: ControllerGoal) -> None:
        def feedback(fb: ControllerFeedback) -> None:
            self.bus.publish(self.keys.feedback, fb)
            self.bus.publish(self.keys.state, fb.state)

        try:
            result = self.controller.execute(goal, feedback)
        except Exception as exc:  # a bug must still end the goal with a result, not leave the client waiting
            log.exception("controller %s crashed on goal %s", self.controller.name, goal.goal_id)
            result = self._reply(goal, ControllerStatus.ABORTED, f"controller error: {exc}")
        # Free the controller before announcing the result: a client may send its next goal at once.
        with self._lock:
            self._active_goal = ""
        self.bus.publish(self.keys.state, result.final_state)
        self.bus.publish(self.keys.result, result)

    def _on_cancel(self, cancel: ControllerCancel) -> None:
        if cancel.goal_id == self._active_goal:
            self.controller.cancel()

    def _idle_loop(self) -> None:
        period = 1.0 / self.idle_state_hz
        while not self._stop.wait(period):
            if not self._active_goal:
                try:
                    self.bus.publish(self.keys.state, self.controller.state())
                except Exception as exc:  # the bus closed under us: stop quietly
                    log.debug("idle state publish stopped: %s", exc)
                    return

    def close(self) -> None:
        self._stop.set()
        self.controller.cancel()
        if self._worker is not None:
            self._worker.join(timeout=5.0)
        self._service.close()
        self._cancel_sub.close()


@dataclass
class _Pending:
    event: threading.Event
    result: ControllerResult | None = None


class ControllerClient:
    """Sends goals to a ControllerNode and waits for their results; tracks the latest joint state."""

    def __init__(self, bus: Bus, name: str, robot: str = keys.DEFAULT_ROBOT):
        self.bus = bus
        self.name = name
        self.keys = keys.controller(name, robot)
        self._pending: dict[str, _Pending] = {}
        self._lock = threading.Lock()
        self._state: JointState | None = None
        self._state_event = threading.Event()
        self.feedback: collections.deque[ControllerFeedback] = collections.deque(maxlen=FEEDBACK_KEPT)
        bus.subscribe(self.keys.result, self._on_result)
        bus.subscribe(self.keys.state, self._on_state)
        bus.subscribe(self.keys.feedback, self._on_feedback)

    def _on_result(self, result: ControllerResult) -> None:
        with self._lock:
            pending = self._pending.get(result.goal_id)
        if pending is not None:
            pending.result = result
            pending.event.set()

    def _on_state(self, state: JointState) -> None:
        self._state = state
        self._state_event.set()

    def _on_feedback(self, fb: ControllerFeedback) -> None:
        self.feedback.append(fb)

    def wait_for_state(self, timeout_s: float) -> JointState:
        """The latest joint state, waiting up to ``timeout_s`` for the first one."""
        if not self._state_event.wait(timeout_s):
            raise TransportTimeout(self.keys.state, "no joint state received", timeout_s)
        assert self._state is not None
        return self._state

    def execute(self, goal: ControllerGoal, timeout_s: float) -> ControllerResult:
        """Send the goal; return the REJECTED reply or the final result. TransportTimeout if none comes."""
        pending = _Pending(threading.Event())
        with self._lock:
            self._pending[goal.goal_id] = pending
        try:
            self.bus.wait_for_subscribers(self.keys.cancel, timeout_s)  # the node is up and routed
            reply: ControllerResult = self.bus.request(self.keys.goal, goal, timeout_s=timeout_s)
            if reply.status is not ControllerStatus.ACCEPTED:
                return reply
            if not pending.event.wait(timeout_s + goal.trajectory.duration_s):
                self.bus.publish(self.keys.cancel, ControllerCancel(Header(time.time_ns(), "client"), goal.goal_id))
                raise TransportTimeout(self.keys.result, f"no result for goal {goal.goal_id}", timeout_s)
            assert pending.result is not None
            return pending.result
        finally:
            with self._lock:
                self._pending.pop(goal.goal_id, None)

    def cancel(self, goal_id: str) -> None:
        self.bus.publish(self.keys.cancel, ControllerCancel(Header(time.time_ns(), "client"), goal_id))
