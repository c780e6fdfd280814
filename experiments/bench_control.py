"""`harvest bench control`: the controllers as a robot would run them, in real processes on loopback.

`harvest controllers` runs in a child process on the wall clock; this process commands it (and observes
its state stream, as a third party would). Measured:

* ``goal_accept_ms``: request to ACCEPTED reply of a goal (its checks and worst-case stop included);
* ``stop_after_commander_lost_ms``: a commanding child process (`harvest move`) SIGKILLed mid-goal, to
  the arm's standstill as seen in its state stream;
* ``estop_to_standstill_ms``: the e-stop published mid-goal, to standstill;
* ``servo_overruns_per_1000``: deadline misses of the controllers' 100 Hz loops over the whole bench;
* ``motion_s_per_fruit``: the arm's motion per fruit (out and back) on the planners' bench problems,
  ``before``: stopping at every waypoint (the trapezoid of the previous releases), ``after``: toppra
  through the waypoints, checked with FCL (the pipeline's choice). Medians.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np


def _stats(values, keys=("p50", "p99")) -> dict:
    v = np.asarray(values, float)
    out = {}
    for k in keys:
        out[k] = None if not len(v) else round(float(np.max(v) if k == "max" else np.percentile(v, float(k[1:]))), 2)
    return out


def _motion_times(seed: int, fruit: int) -> dict:
    """Out-and-back motion per fruit: trapezoid (before) against the pipeline's toppra cascade (after)."""
    from harvest.control.time_parameterisation import (
        TimeParameterisationConfig,
        time_parameterise,
        time_parameterise_checked,
    )
    from harvest.core.header import Header
    from harvest.experiments.problems import planning_problems
    from harvest.planning.collision import DENSE_CHECK_RESOLUTION, FclChecker
    from harvest.planning.region_guided import RegionGuidedConfig, plan_region_guided

    timing = TimeParameterisationConfig()
    before, after = [], []
    for i, (arm, checker, start, goal) in enumerate(planning_problems(seed, fruit)):
        plan = plan_region_guided(arm, checker, start, goal, np.random.default_rng(seed * 1000 + i), RegionGuidedConfig())
        if len(plan.path) < 2:
            continue
        fcl = FclChecker(arm, checker.scene, checker.rail_position, exclude_fruit=checker.skip_fruit)
        v, a, names = arm.velocity_limit, arm.acceleration_limit, arm.joint_names
        exact = time_parameterise(plan.path, names, v, a, Header(0, "base"),
                                  TimeParameterisationConfig(method="trapezoid"))
        chosen = time_parameterise_checked(plan.path, names, v, a, Header(0, "base"),
                                           lambda q: fcl.path_free(q, DENSE_CHECK_RESOLUTION), timing,
                                           position_limits=(arm.lower, arm.upper))
        before.append(2 * exact.duration_s)
        after.append(2 * chosen.duration_s)
    return {"before": round(float(np.median(before)), 3) if before else None,
            "after": round(float(np.median(after)), 3) if after else None, "fruit": len(before)}


def run_bench(goals: int = 50, stops: int = 5, seed: int = 0, fruit: int = 10, progress=lambda s: None,
              steps=None) -> dict:
    """Every measurement of the module docstring; ``progress(line)`` names each phase, ``steps(done, total)``
    counts the goals, e-stops and commander kills done."""
    from harvest.app.demo import controllers_in_process
    from harvest.bridge import keys
    from harvest.bridge.bus import Bus
    from harvest.bridge.controller_node import Commander, ControllerClient
    from harvest.bridge.zenoh_config import free_loopback_endpoint, zenoh_config
    from harvest.control.stop import stop_bound
    from harvest.control.time_parameterisation import TimeParameterisationConfig, time_parameterise
    from harvest.control.types import ControllerStatus, EStop
    from harvest.core.header import Header
    from harvest.planning.crops_arm import build_crops_arm
    from harvest.planning.goal_configuration import home_configuration

    arm_model = build_crops_arm()
    home = home_configuration(arm_model)
    away = home + np.r_[0.0, -1.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

    def timed(a, b):
        return time_parameterise(np.stack([a, b]), arm_model.joint_names, arm_model.velocity_limit,
                                 arm_model.acceleration_limit, Header(time.time_ns(), "base"),
                                 TimeParameterisationConfig(method="trapezoid"))

    endpoint = free_loopback_endpoint()
    accept_ms, lost_ms, estop_ms = [], [], []
    states: list[tuple[float, np.ndarray]] = []
    health = {}
    with Bus.open(zenoh_config(listen=[endpoint])) as bus, controllers_in_process(endpoint, "r1"):
        bus.subscribe(keys.arm().state, lambda s: states.append((time.monotonic(), s.velocity.copy())))
        for name in keys.CONTROLLERS:
            bus.subscribe(keys.controller(name).health, lambda h: health.__setitem__(h.controller, h))
        commander = Commander(bus, name="bench")
        arm = ControllerClient(bus, "arm", commander)
        arm.wait_until_up(30.0)
        arm.wait_for_state(30.0)

        def home_arm():
            here = arm.wait_for_state(5).position
            if np.max(np.abs(here - home)) > 1e-3:
                arm.execute(arm.goal(timed(here, home)), 30.0)

        def standstill_after(t0, timeout=5.0):
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                for t, v in list(states):
                    if t > t0 and np.max(np.abs(v)) < 2e-3:
                        return t
                time.sleep(0.005)
            return float("nan")

        def lease_free(timeout=5.0):
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                h = health.get("arm")
                if h is not None and not h.lease_holder:
                    return
                time.sleep(0.02)

        def moving(threshold=0.9, timeout=30.0):
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                if states and np.max(np.abs(states[-1][1])) > threshold:
                    return
                time.sleep(0.005)

        counted = [0]

        def step() -> None:
            counted[0] += 1
            if steps is not None:
                steps(counted[0], goals + 2 * stops)

        progress(f"goal acceptance, {goals} goals")
        for i in range(goals):
            here = arm.wait_for_state(5).position
            goal = arm.goal(timed(here, home + np.r_[0.0, 0.05 * (i % 2), 0, 0, 0, 0, 0, 0, 0]))
            t0 = time.perf_counter()
            reply = arm.send(goal, 30.0)
            accept_ms.append(1e3 * (time.perf_counter() - t0))
            if reply.status is ControllerStatus.ACCEPTED:
                arm.cancel(goal.goal_id)
                arm.wait(goal, 30.0)
            step()
        home_arm()

        progress(f"e-stop to standstill, {stops} stops")
        for _ in range(stops):
            goal = arm.goal(timed(home, away))
            arm.send(goal, 30.0)
            moving()
            t0 = time.monotonic()
            bus.publish(keys.estop(), EStop(Header(time.time_ns(), "bench"), "bench", True, "bench"))
            arm.wait(goal, 30.0)
            estop_ms.append(1e3 * (standstill_after(t0) - t0))
            bus.publish(keys.estop_reset(), EStop(Header(time.time_ns(), "bench"), "bench", False, ""))
            while "arm" not in health or health["arm"].estop:
                time.sleep(0.02)
            home_arm()
            step()

        progress(f"commander killed mid-goal, {stops} times")
        commander.close()
        target = ",".join(f"{v:.6f}" for v in away)
        for _ in range(stops):
            child = subprocess.Popen([sys.executable, "-m", "harvest.app.cli", "move", "arm", "--to", target,
                                      "--connect", endpoint], stdin=subprocess.DEVNULL,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            moving()
            t0 = time.monotonic()
            os.kill(child.pid, signal.SIGKILL)
            child.wait()
            lost_ms.append(1e3 * (standstill_after(t0) - t0))
            lease_free()           # the controller lets the dead commander's lease go once stopped
            commander = Commander(bus, name="bench")
            arm = ControllerClient(bus, "arm", commander)
            home_arm()
            commander.close()
            lease_free()
            step()
        overruns = sum(h.overruns for h in health.values())
        cycles = sum(h.cycles for h in health.values())
    bound = stop_bound(timed(home, away), arm_model.acceleration_limit)
    progress(f"motion per fruit, {fruit} planning problems")
    return {"goal_accept_ms": _stats(accept_ms),
            "stop_after_commander_lost_ms": _stats(lost_ms, ("p50", "max")),
            "estop_to_standstill_ms": _stats(estop_ms, ("p50", "max")),
            "servo_overruns_per_1000": round(1e3 * overruns / max(cycles, 1), 2),
            "motion_s_per_fruit": _motion_times(seed, fruit),
            "documented": {"stop_time_s": bound.time_s, "stop_travel_rad": round(bound.travel, 3),
                           "lease_timeout_ms": 200},
            "config": {"goals": goals, "stops": stops, "seed": seed, "fruit": fruit, "servo_cycles": cycles}}


def run(args) -> int:
    from harvest.experiments.progress import eta_progress, narrate

    say = narrate("bench control: ", args.json)
    out = run_bench(args.goals, args.stops, args.seed, args.fruit, say,
                    eta_progress("goals, e-stops and commander kills", args.json))
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"goal accepted in {out['goal_accept_ms']['p50']} ms (p99 {out['goal_accept_ms']['p99']})")
    print(f"standstill after the commander was killed: {out['stop_after_commander_lost_ms']['p50']} ms "
          f"(max {out['stop_after_commander_lost_ms']['max']}); documented: 200 ms + {out['documented']['stop_time_s']} s")
    print(f"standstill after the e-stop: {out['estop_to_standstill_ms']['p50']} ms "
          f"(max {out['estop_to_standstill_ms']['max']}); documented: {out['documented']['stop_time_s']} s")
    print(f"servo overruns: {out['servo_overruns_per_1000']} per 1000 cycles")
    m = out["motion_s_per_fruit"]
    print(f"arm motion per fruit: {m['before']} s stopping at each waypoint, {m['after']} s through them "
          f"({m['fruit']} fruit)")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("control", help="controllers in real processes: acceptance, stops, overruns, motion time",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--goals", type=int, default=50, help="goals for the acceptance time (default 50)")
    p.add_argument("--stops", type=int, default=5, help="e-stops and killed commanders each (default 5)")
    p.add_argument("--fruit", type=int, default=10, help="planning problems for the motion time (default 10)")
    p.add_argument("--seed", type=int, default=0, help="seed of the planning problems (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)
