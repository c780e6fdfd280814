"""Joint trajectory controller on the simulated servo driver (latency, lag, limits, faults)."""
import threading

import numpy as np

from harvest.control.joint_trajectory_controller import JointLimits, JointTrajectoryController
from harvest.control.time_parameterisation import time_parameterise
from harvest.control.types import ControllerGoal, ControllerStatus
from harvest.core.header import Header
from harvest.sim.joint_driver import JointFault, SimDriverConfig, SimulatedJointDriver

NAMES = ("a", "b", "c")
LIMITS = JointLimits(-np.ones(3) * 2, np.ones(3) * 2, np.ones(3), np.ones(3) * 2)


def _setup(faults=(), start=np.zeros(3)):
    drv = SimulatedJointDriver(NAMES, LIMITS.lower, LIMITS.upper, LIMITS.velocity, start, faults=faults)
    return drv, JointTrajectoryController("arm", drv, LIMITS)


def _goal(path, vel=LIMITS.velocity, acc=LIMITS.acceleration, names=NAMES):
    tr = time_parameterise(np.asarray(path, float), names, vel, acc, Header(0, "base"))
    return ControllerGoal(Header(0, "planner"), "g", tr)


def test_executes_to_the_goal_within_tolerance():
    _, ctl = _setup()
    path = [[0, 0, 0], [1.0, -0.5, 0.3], [1.5, 1.0, -1.0]]
    feedback = []
    res = ctl.execute(_goal(path), feedback.append)
    assert res.status is ControllerStatus.SUCCEEDED, res.reason
    assert np.max(np.abs(res.final_state.position - path[-1])) <= ctl.config.goal_tolerance
    assert feedback and 0 < feedback[-1].progress <= 1


def test_rejects_goal_outside_position_limits():
    _, ctl = _setup()
    res = ctl.execute(_goal([[0, 0, 0], [2.5, 0, 0]]))
    assert res.status is ControllerStatus.REJECTED and "joint limits" in res.reason and "'a'" in res.reason


def test_rejects_goal_that_exceeds_velocity_limits():
    _, ctl = _setup()
    res = ctl.execute(_goal([[0, 0, 0], [1, 0, 0]], vel=np.ones(3) * 3))
    assert res.status is ControllerStatus.REJECTED and "velocity" in res.reason


def test_rejects_goal_not_starting_at_current_state():
    _, ctl = _setup(start=np.array([0.5, 0, 0]))
    res = ctl.execute(_goal([[0, 0, 0], [1, 0, 0]]))
    assert res.status is ControllerStatus.REJECTED and "starts" in res.reason


def test_rejects_wrong_joint_names():
    _, ctl = _setup()
    res = ctl.execute(_goal([[0, 0, 0], [1, 0, 0]], names=("x", "y", "z")))
    assert res.status is ControllerStatus.REJECTED and "joint names" in res.reason


def test_stalled_motor_aborts_on_tracking_error():
    _, ctl = _setup(faults=(JointFault(joint=1, at_s=0.5),))
    res = ctl.execute(_goal([[0, 0, 0], [1, 1, 1]]))
    assert res.status is ControllerStatus.ABORTED and "tracking error" in res.reason


def test_driver_trip_aborts_with_the_fault():
    _, ctl = _setup(faults=(JointFault(joint=2, at_s=0.3, kind="trip"),))
    res = ctl.execute(_goal([[0, 0, 0], [1, 1, 1]]))
    assert res.status is ControllerStatus.ABORTED and "tripped" in res.reason


def test_cancel_stops_motion():
    # Real-time pacing (4× wall clock) so the cancel lands mid-motion.
    drv = SimulatedJointDriver(NAMES, LIMITS.lower, LIMITS.upper, LIMITS.velocity, np.zeros(3),
                               SimDriverConfig(real_time_factor=4.0))
    ctl = JointTrajectoryController("arm", drv, LIMITS)
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("r", ctl.execute(_goal([[0, 0, 0], [1.5, 1.5, 1.5]]))))
    th.start()
    first = []
    deadline = threading.Event()
    while not first and th.is_alive():
        if drv.read()[0][0] > 0.2:
            first.append(True)
        deadline.wait(0.005)
    ctl.cancel()
    th.join(timeout=10)
    res = out["r"]
    assert res.status is ControllerStatus.CANCELLED
    assert res.final_state.position[0] < 1.4
