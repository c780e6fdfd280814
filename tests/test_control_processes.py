"""Controllers in real processes on loopback, on the wall clock, killed with real signals.

The done-when of issue #9: a commander killed mid-goal (standstill within 200 ms plus the documented
deceleration, seen from a third process, ABORTED reported); the controllers killed (the commander reports
within 1 s); an e-stop mid-goal (standstill within the bound, no acceleration above the limits); a cancel
right after ACCEPTED, 200 times (no trajectory completes); malformed goals (each REJECTED with its reason,
the node stays up); a second commander refused.
"""
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from harvest.app.demo import controllers_in_process
from harvest.bridge import keys
from harvest.bridge.bus import Bus, encoding_for
from harvest.bridge.codec import codec_for, decode, encode
from harvest.bridge.controller_node import Commander, ControllerClient, ControllerLost
from harvest.bridge.zenoh_config import free_loopback_endpoint, zenoh_config
from harvest.control.stop import stop_bound
from harvest.control.time_parameterisation import TimeParameterisationConfig, time_parameterise
from harvest.control.types import ControllerGoal, ControllerResult, ControllerStatus, EStop
from harvest.core.header import Header
from harvest.planning.crops_arm import build_crops_arm
from harvest.planning.goal_configuration import home_configuration

WAIT_S = 30.0             # generous: a child process takes seconds to import the stack
ARM = build_crops_arm()
HOME = home_configuration(ARM)
#: A long arm move from home (joint 2 swings 1.4 rad), and the same back.
AWAY = HOME + np.r_[0.0, -1.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
STANDSTILL = 2e-3         # rad/s
#: Beyond the documented stop bound: the reaction (one servo cycle, the drive's latency and interpolation,
#: delivery: 50 ms), the state stream's period seen from a third process (50 ms), and scheduling on a
#: shared machine (150 ms).
OBSERVATION_S = 0.05 + 0.05 + 0.15


def _timed(a, b, duration=None):
    traj = time_parameterise(np.stack([a, b]), ARM.joint_names, ARM.velocity_limit, ARM.acceleration_limit,
                             Header(time.time_ns(), "base"), TimeParameterisationConfig(method="trapezoid"))
    if duration is not None and duration > traj.duration_s:
        k = traj.duration_s / duration
        traj = time_parameterise(np.stack([a, b]), ARM.joint_names, ARM.velocity_limit * k,
                                 ARM.acceleration_limit * k * k, Header(time.time_ns(), "base"),
                                 TimeParameterisationConfig(method="trapezoid"))
    return traj


class Observer:
    """This process's view of the arm: every state (from the state stream and feedback), every result."""

    def __init__(self, bus: Bus):
        self.states, self.results = [], []
        self.lock = threading.Lock()
        k = keys.arm()
        bus.subscribe(k.state, self._on_state)
        bus.subscribe(k.result, lambda r: self.results.append((time.monotonic(), r)))

    def _on_state(self, s):
        with self.lock:
            self.states.append((time.monotonic(), s.header.stamp_ns * 1e-9, s.position.copy(), s.velocity.copy()))

    def wait(self, predicate, timeout_s):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if self.states and predicate(self.states[-1]):
                    return self.states[-1]
            time.sleep(0.005)
        raise AssertionError("condition not seen in time")

    def moving(self, timeout_s=WAIT_S):
        return self.wait(lambda s: np.max(np.abs(s[3])) > 0.3, timeout_s)

    def standstill_after(self, t0, timeout_s=5.0):
        self.wait(lambda s: s[0] > t0 and np.max(np.abs(s[3])) < STANDSTILL, timeout_s)
        with self.lock:
            return next(s[0] for s in self.states if s[0] > t0 and np.max(np.abs(s[3])) < STANDSTILL)

    def result_after(self, t0, timeout_s=5.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for t, r in list(self.results):
                if t > t0:
                    return r
            time.sleep(0.01)
        raise AssertionError("no result")


@pytest.fixture(scope="module")
def robot():
    """`harvest controllers` in a child process; this process listens, and is the observer."""
    endpoint = free_loopback_endpoint()
    with Bus.open(zenoh_config(listen=[endpoint])) as bus, controllers_in_process(endpoint, "r1"):
        observer = Observer(bus)
        commander = Commander(bus, name="test")
        arm = ControllerClient(bus, "arm", commander)
        arm.wait_until_up(WAIT_S)
        arm.wait_for_state(WAIT_S)
        yield bus, endpoint, observer, arm
        commander.close()


def _home(arm: ControllerClient):
    """Back home from wherever the arm stands (the e-stop reset first, if engaged)."""
    now = arm.wait_for_state(5).position
    if np.max(np.abs(now - HOME)) > 1e-3:
        res = arm.execute(arm.goal(_timed(now, HOME)), WAIT_S)
        assert res.status is ControllerStatus.SUCCEEDED, res.reason


def _reset_estop(bus: Bus, arm: ControllerClient):
    bus.publish(keys.estop_reset(), EStop(Header(time.time_ns(), "test"), "test", False, ""))
    deadline = time.monotonic() + 5
    while arm.health is None or arm.health.estop:
        assert time.monotonic() < deadline, "the reset was not confirmed"
        time.sleep(0.02)


def test_a_killed_commander_stops_the_arm_within_200_ms_and_its_stop(robot):
    bus, endpoint, observer, arm = robot
    _home(arm)
    # The test's own commander lets go of the lease so that another may take it.
    arm.commander.close()
    target = ",".join(f"{v:.6f}" for v in AWAY)
    child = subprocess.Popen([sys.executable, "-m", "harvest.app.cli", "move", "arm", "--to", target,
                              "--duration", "6", "--connect", endpoint], stdin=subprocess.DEVNULL,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        observer.moving()
        killed = time.monotonic()
        os.kill(child.pid, signal.SIGKILL)
        still = observer.standstill_after(killed)
        result = observer.result_after(killed)
    finally:
        child.kill()
        child.wait()
    bound = stop_bound(_timed(HOME, AWAY, 6.0), ARM.acceleration_limit).time_s
    assert still - killed <= 0.2 + bound + OBSERVATION_S, f"standstill {still - killed:.3f} s after the kill"
    assert result.status is ControllerStatus.ABORTED and "commander operator-" in result.reason \
        and "lost" in result.reason, result.reason
    # This process's commander takes over again.
    arm.commander = Commander(bus, name="test")
    _home(arm)


def test_estop_mid_goal_stops_within_the_bound_without_exceeding_the_limits(robot):
    bus, _, observer, arm = robot
    _home(arm)
    traj = _timed(HOME, AWAY)
    goal = arm.goal(traj)
    assert arm.send(goal, WAIT_S).status is ControllerStatus.ACCEPTED
    observer.wait(lambda s: np.max(np.abs(s[3])) > 0.9, WAIT_S)       # at cruise speed
    pressed = time.monotonic()
    bus.publish(keys.estop(), EStop(Header(time.time_ns(), "test"), "test", True, "person in the row"))
    try:
        result = arm.wait(goal, WAIT_S)
        still = observer.standstill_after(pressed)
        assert result.status is ControllerStatus.ABORTED and "e-stop by test: person in the row" in result.reason
        assert still - pressed <= stop_bound(traj, ARM.acceleration_limit).time_s + OBSERVATION_S
        with observer.lock:
            during = [s for s in observer.states if pressed - 0.1 <= s[0] <= still + 0.1]
        t = np.array([s[1] for s in during])          # the controller's own stamps
        v = np.array([s[3] for s in during])
        keep = np.concatenate([[True], np.diff(t) > 1e-3])
        a = np.diff(v[keep], axis=0) / np.diff(t[keep])[:, None]
        assert np.all(np.abs(a) <= ARM.acceleration_limit * 1.1 + 1e-6), np.abs(a).max(axis=0)
        # Latched: refused until reset.
        here = arm.wait_for_state(5).position
        refused = arm.execute(arm.goal(_timed(here, HOME)), WAIT_S)
        assert refused.status is ControllerStatus.REJECTED and "e-stop engaged" in refused.reason
    finally:        # reset even when an assertion failed, so that the module's other tests start clean
        _reset_estop(bus, arm)
    _home(arm)


def test_a_cancel_right_after_acceptance_means_no_trajectory_completes(robot):
    _, _, _, arm = robot
    _home(arm)
    completed = 0
    for i in range(200):
        here = arm.wait_for_state(5).position
        target = HOME + np.r_[0.0, 0.05 * (1 if i % 2 == 0 else 0), 0, 0, 0, 0, 0, 0, 0]
        goal = arm.goal(_timed(here, target))
        reply = arm.send(goal, WAIT_S)
        assert reply.status is ControllerStatus.ACCEPTED, reply.reason
        arm.cancel(goal.goal_id)
        result = arm.wait(goal, WAIT_S)
        completed += result.status is ControllerStatus.SUCCEEDED
        assert result.status is ControllerStatus.CANCELLED, result.reason
    assert completed == 0
    _home(arm)


def test_malformed_goals_are_each_rejected_with_their_reason_and_the_node_stays_up(robot):
    bus, _, _, arm = robot
    _home(arm)
    key = keys.arm().goal
    good = arm.goal(_timed(HOME, HOME + np.r_[0.0, 0.05, 0, 0, 0, 0, 0, 0, 0]))
    enc = encoding_for(codec_for(ControllerGoal).schema_name)
    goal_pb = codec_for(ControllerGoal).message_class

    def mutated(change):
        pb = goal_pb.FromString(encode(good))
        change(pb)
        return pb.SerializeToString()

    n = len(good.trajectory.times)
    cases = {
        "not protobuf": b"\xff\x00 not protobuf",
        "deep nesting": bytes([(15 << 3) | 3]) * 100_000,
        "wrong major version": mutated(lambda pb: setattr(pb, "schema_major", 9)),
        "missing commander": mutated(lambda pb: pb.ClearField("commander")),
        "NaN times": mutated(lambda pb: setattr(pb.trajectory.times, "data", np.full(n, np.nan).tobytes())),
        "times not increasing": mutated(lambda pb: setattr(pb.trajectory.times, "data", np.zeros(n).tobytes())),
        "oversize": b"\x00" * (21 * 1024 * 1024),
    }
    for name, payload in cases.items():
        replies = list(bus.session.get(key, payload=payload, encoding=enc, timeout=10.0))
        assert len(replies) == 1 and replies[0].ok is not None, name
        result = decode(codec_for(ControllerResult).schema_name, replies[0].ok.payload.to_bytes())
        assert result.status is ControllerStatus.REJECTED and result.reason.startswith("unreadable goal"), name
    assert arm.execute(good, WAIT_S).status is ControllerStatus.SUCCEEDED     # still up, still serving
    _home(arm)


def test_a_second_commander_is_refused_while_the_first_holds_the_lease(robot):
    bus, endpoint, _, arm = robot
    _home(arm)
    goal = arm.goal(_timed(HOME, AWAY))
    assert arm.send(goal, WAIT_S).status is ControllerStatus.ACCEPTED
    with Bus.open(zenoh_config(listen=[], connect=[endpoint])) as other_bus:
        intruder = Commander(other_bus, name="viewer")
        theirs = ControllerClient(other_bus, "arm", intruder)
        reply = theirs.execute(theirs.goal(_timed(HOME, HOME)), WAIT_S)
        assert reply.status is ControllerStatus.REJECTED and f"lease held by commander {arm.commander.id}" in reply.reason
        theirs.cancel(goal.goal_id)                          # ignored: not theirs to cancel
        intruder.close()
    result = arm.wait(goal, WAIT_S)
    assert result.status is ControllerStatus.SUCCEEDED, result.reason
    assert arm.health is not None and "refused" in arm.health.last_refusal
    _home(arm)


def test_killed_controllers_are_reported_to_the_commander_within_a_second():
    endpoint = free_loopback_endpoint()
    with Bus.open(zenoh_config(listen=[endpoint])) as bus:
        with controllers_in_process(endpoint, "r1") as child:
            commander = Commander(bus, name="test")
            arm = ControllerClient(bus, "arm", commander)
            arm.wait_until_up(WAIT_S)
            here = arm.wait_for_state(WAIT_S).position
            goal = arm.goal(_timed(here, AWAY))
            assert arm.send(goal, WAIT_S).status is ControllerStatus.ACCEPTED
            threading.Timer(1.0, lambda: os.kill(child.pid, signal.SIGKILL)).start()
            t0 = time.monotonic()
            with pytest.raises(ControllerLost, match="arm controller lost"):
                arm.wait(goal, WAIT_S)
            assert time.monotonic() - t0 <= 1.0 + 1.0      # killed after 1 s; reported within a second
            commander.close()


def test_operator_commands_against_live_controllers(robot, capsys):
    """`harvest state`, `harvest move` and `harvest estop` as an operator bringing up the robot uses them."""
    from harvest.app.cli import main

    bus, endpoint, _, arm = robot
    _home(arm)
    arm.commander.close()                          # the operator takes the lease
    try:
        assert main(["state", "arm", "--json", "--connect", endpoint]) == 0
        state = json.loads(capsys.readouterr().out)
        assert state["joint_names"][0] == "q1" and len(state["position"]) == 9
        assert main(["state", "rail", "--follow", "--count", "3", "--connect", endpoint]) == 0
        lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
        assert len(lines) == 3 and set(lines[0]) == {"stamp_ns", "position", "velocity"}
        assert main(["move", "rail", "--to", "0.2", "--duration", "3", "--json", "--connect", endpoint]) == 0
        moved = json.loads(capsys.readouterr().out)
        assert moved["status"] == "succeeded" and abs(moved["final_position"][0] - 0.2) < 1e-3
        assert abs(moved["duration_s"] - 3.0) < 0.02
        assert main(["move", "rail", "--to", "0.0,1.0", "--connect", endpoint]) == 2
        assert "has 1 joints" in capsys.readouterr().err
        assert main(["move", "rail", "--to", "0.0", "--duration", "0.1", "--connect", endpoint]) == 2
        assert "too short" in capsys.readouterr().err
        assert main(["estop", "--reason", "drill", "--connect", endpoint]) == 0
        assert "e-stop engaged" in capsys.readouterr().out
        assert main(["move", "rail", "--to", "0.0", "--connect", endpoint]) == 1
        assert "e-stop engaged" in capsys.readouterr().out
        assert main(["estop", "--reset", "--connect", endpoint]) == 0
        assert main(["move", "rail", "--to", "0.0", "--connect", endpoint]) == 0
        assert "succeeded" in capsys.readouterr().out
    finally:
        arm.commander = Commander(bus, name="test")
