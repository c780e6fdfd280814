"""Operator commands for bringing up a robot: `harvest state`, `harvest move`, `harvest estop`.

* ``harvest state CONTROLLER [--follow] [--json]``: the joint state; with ``--follow``, one JSON object
  per received state, ``{"stamp_ns", "position", "velocity"}``, until interrupted (or ``--count N``).
* ``harvest move CONTROLLER --to V1,V2,... [--duration S]``: a straight joint-space move from the current
  state, timed within the limits (stretched to ``--duration``), sent as a goal of an ``operator``
  commander that holds the controller's lease while it runs; prints the result; exit 0 on success.
* ``harvest estop [--reset] [--reason TEXT]``: engage the robot's latched e-stop (every controller stops
  under control and refuses goals), or reset it.

``CONTROLLER`` is ``arm`` or ``rail``. Zenoh options as for every node (``--connect``, ``--listen``, ...).
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

import numpy as np

from harvest.app.robot_cli import _floats


def _limits(args: argparse.Namespace, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration limits of the controller's joints (the built-in robot models)."""
    if args.controller == "arm":
        from harvest.planning.robots import build_robot

        arm = build_robot(args.arm_model)
        v, a = np.asarray(arm.velocity_limit, float), np.asarray(arm.acceleration_limit, float)
    else:
        from harvest.planning.platform import PlatformConfig

        platform = PlatformConfig.rail_lift() if n == 2 else PlatformConfig()
        v, a = platform.array("velocity_m_s"), platform.array("acceleration_m_s2")
    if len(v) != n:
        raise ValueError(f"the {args.controller} controller has {n} joints; the built-in model {len(v)}")
    return v, a


def _bus(args: argparse.Namespace):
    from harvest.bridge.bus import Bus
    from harvest.bridge.zenoh_config import zenoh_config_from_args

    return Bus.open(zenoh_config_from_args(args))


def cmd_state(args: argparse.Namespace) -> int:
    from harvest.bridge import keys

    key = keys.controller(args.controller, args.robot).state
    with _bus(args) as bus:
        if not args.follow:
            got, event = [], threading.Event()

            def first(msg):
                got.append(msg)
                event.set()
            bus.subscribe(key, first)
            if not event.wait(args.timeout):
                print(f"harvest state: no {args.controller} state within {args.timeout:g} s on {key}", file=sys.stderr)
                return 1
            s = got[0]
            if args.json:
                print(json.dumps({"stamp_ns": s.header.stamp_ns, "joint_names": list(s.joint_names),
                                  "position": s.position.tolist(), "velocity": s.velocity.tolist()}))
            else:
                print(" ".join(f"{n}={p:.5f}" for n, p in zip(s.joint_names, s.position)))
            return 0
        stop = threading.Event()
        previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
        count = [0]

        def follow(s):
            if stop.is_set():
                return
            print(json.dumps({"stamp_ns": s.header.stamp_ns, "position": s.position.tolist(),
                              "velocity": s.velocity.tolist()}), flush=True)
            count[0] += 1
            if args.count and count[0] >= args.count:
                stop.set()
        bus.subscribe(key, follow)
        try:
            stop.wait()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return 0


def cmd_move(args: argparse.Namespace) -> int:
    from harvest.bridge.controller_node import Commander, ControllerClient
    from harvest.control.time_parameterisation import TimeParameterisationConfig, time_parameterise
    from harvest.control.types import ControllerStatus
    from harvest.core.header import Header

    target = _floats(args.to, "--to")
    with _bus(args) as bus:
        commander = Commander(bus, args.robot, "operator")
        try:
            client = ControllerClient(bus, args.controller, commander)
            state = client.wait_for_state(args.timeout)
            if target.shape != state.position.shape:
                print(f"harvest move: --to: the {args.controller} has {len(state.position)} joints "
                      f"({', '.join(state.joint_names)}), got {len(target)} values", file=sys.stderr)
                return 2
            vmax, amax = _limits(args, len(target))
            path = np.stack([state.position, target])
            exact = TimeParameterisationConfig(method="trapezoid")
            traj = time_parameterise(path, state.joint_names, vmax, amax, Header(time.time_ns(), "base"), exact)
            if args.duration is not None:
                if args.duration < traj.duration_s - 1e-9:
                    print(f"harvest move: --duration {args.duration:g} s is too short: the move needs at least "
                          f"{traj.duration_s:.2f} s within the limits", file=sys.stderr)
                    return 2
                k = traj.duration_s / args.duration          # stretch: velocities × k, accelerations × k²
                traj = time_parameterise(path, state.joint_names, vmax * k, amax * k * k,
                                         Header(time.time_ns(), "base"), exact)
            goal = client.goal(traj)
            result = client.execute(goal, args.timeout)
        finally:
            commander.close()
    ok = result.status is ControllerStatus.SUCCEEDED
    if args.json:
        print(json.dumps({"goal_id": result.goal_id, "status": result.status.value, "reason": result.reason,
                          "duration_s": traj.duration_s, "final_position": result.final_state.position.tolist()}))
    else:
        where = np.array2string(result.final_state.position, precision=4, separator=",", suppress_small=True)
        print(f"{args.controller}: {result.status.value} ({traj.duration_s:.2f} s move){': ' + result.reason if result.reason else ''}; "
              f"at {where}")
    return 0 if ok else 1


def cmd_estop(args: argparse.Namespace) -> int:
    """Publish the e-stop (or its reset), then wait until the controllers' health confirms it."""
    from harvest.bridge import keys
    from harvest.control.types import EStop
    from harvest.core.header import Header

    engage = not args.reset
    key = keys.estop(args.robot) if engage else keys.estop_reset(args.robot)
    confirmed: dict[str, str] = {}
    done = threading.Event()
    sent_at = [float("inf")]
    with _bus(args) as bus:
        def on_health(health):
            if time.monotonic() >= sent_at[0] and bool(health.estop) == engage:
                confirmed[health.controller] = health.estop or "reset"
                if len(confirmed) == len(keys.CONTROLLERS):
                    done.set()
        for name in keys.CONTROLLERS:
            bus.subscribe(keys.controller(name, args.robot).health, on_health)
        bus.wait_for_subscribers(key, args.timeout)        # a controller listens: the message will arrive
        sent_at[0] = time.monotonic()
        bus.publish(key, EStop(Header(time.time_ns(), args.source), args.source, engage, args.reason))
        done.wait(min(args.timeout, 2.0))
    what = "engaged" if engage else "reset"
    if not confirmed:
        print(f"harvest estop: sent, but no controller confirmed the e-stop {what} within 2 s", file=sys.stderr)
        return 1
    print(f"e-stop {what} on robot {args.robot}: " + ", ".join(f"{c} ({w})" for c, w in sorted(confirmed.items())))
    return 0


def register(subparsers) -> None:
    from harvest.bridge.zenoh_config import add_zenoh_arguments

    def common(p):
        p.add_argument("--robot", default="r1", help="robot name in the key expressions (default r1)")
        p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the controller (default 10)")
        add_zenoh_arguments(p)

    p = subparsers.add_parser("state", help="a controller's joint state (or follow it)",
                              description="Print the arm's or rail's joint state, or with --follow one JSON "
                                          "object per state received.")
    p.add_argument("controller", choices=("arm", "rail"))
    p.add_argument("--follow", action="store_true", help="print every state as a JSON line until interrupted")
    p.add_argument("--count", type=int, default=0, help="with --follow: stop after this many states")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    common(p)
    p.set_defaults(func=cmd_state)

    p = subparsers.add_parser("move", help="move a controller to joint values, holding its lease",
                              description="A straight joint-space move from the current state to --to, timed "
                                          "within the limits; exit 0 when it succeeds, 1 otherwise.")
    p.add_argument("controller", choices=("arm", "rail"))
    p.add_argument("--to", required=True, help="target joint values v1,v2,... (rad or m)")
    p.add_argument("--duration", type=float, help="stretch the move to this many seconds")
    p.add_argument("--arm-model", default="crops", help="the arm's model for its limits: crops | pprr | ur5 | PATH.urdf")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    common(p)
    p.set_defaults(func=cmd_move)

    p = subparsers.add_parser("estop", help="engage (or --reset) the robot's latched e-stop",
                              description="Every controller of the robot stops under control and refuses goals "
                                          "until the e-stop is reset.")
    p.add_argument("--reset", action="store_true", help="release the e-stop latch")
    p.add_argument("--reason", default="", help="why (shown in every controller's health and results)")
    p.add_argument("--source", default="operator", help="who (default operator)")
    common(p)
    p.set_defaults(func=cmd_estop)
