"""`harvest node NAME`: one stage of the stack as its own process on Zenoh (peer or client mode).

    harvest router --listen tcp/127.0.0.1:7447
    harvest node arm        --mode client --connect tcp/127.0.0.1:7447
    harvest node rail       --mode client --connect tcp/127.0.0.1:7447
    harvest node camera     --mode client --connect tcp/127.0.0.1:7447 --seed 2 --fruit 2
    harvest node camera     --source realsense [--serial SN | --bag FILE] --mode client --connect tcp/127.0.0.1:7447
    harvest node perception --mode client --connect tcp/127.0.0.1:7447
    harvest node mapping    --mode client --connect tcp/127.0.0.1:7447
    harvest node planner    --mode client --connect tcp/127.0.0.1:7447 --row 0.0,1.2 --seed 2 --record s.mcap

``camera``, ``arm`` and ``rail`` are the simulated hardware (the row of ``--seed``/``--fruit``, the servo
models of ``--robot-config``), or for ``camera --source realsense`` an Intel RealSense device or recording
(:mod:`harvest.bridge.realsense_node`; a recording's node exits when it ends); ``perception`` and ``mapping`` are the stages as they run on a robot;
``planner`` runs the job (scan through the other nodes, then goal, path and motion per fruit), records
the session, prints its summary and exits. Every long-running node prints one JSON line
``{"node": NAME, "ready": true}`` once it serves, and stops on SIGINT/SIGTERM.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import threading

NODES = ("camera", "perception", "mapping", "planner", "arm", "rail")


def _floats(text: str, what: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"{what}: expected comma-separated numbers, got {text!r}") from None


def _serve(args: argparse.Namespace) -> int:
    """Start a long-running node, print that it is ready, wait for SIGINT/SIGTERM."""
    from harvest.app.serving import until_signalled
    from harvest.bridge.bus import Bus
    from harvest.bridge.zenoh_config import zenoh_config_from_args

    # Leaving both blocks closes the nodes and the session, then marks args for cli.exit_now.
    with until_signalled(args) as stop, Bus.open(zenoh_config_from_args(args)) as bus:
        nodes, extra = _start(args, bus)
        ending = [n for n in nodes if hasattr(n, "finished")]   # a node that may stop on its own (a recording)
        for node in ending:
            threading.Thread(target=lambda n=node: (n.finished.wait(), stop.set()), daemon=True).start()
        print(json.dumps({"node": args.node, "ready": True, **extra}), flush=True)
        stop.wait()
        for node in nodes:
            node.close()
    for node in ending:
        if node.finished.is_set():
            print(json.dumps({"node": args.node, "finished": True, "frames": node.frames_published,
                              "reason": node.reason}), flush=True)
            if node.failed:
                print(f"harvest node {args.node}: {node.reason}", file=sys.stderr)
                return 1
    return 0


def _realsense_camera(args: argparse.Namespace, bus) -> tuple[list, dict]:
    from harvest.bridge.realsense_node import RealSenseCameraNode, RealSenseSource

    source = RealSenseSource(bag=args.bag, serial=args.serial)
    node = RealSenseCameraNode(bus, source, args.robot, trigger=not args.stream, rail_position_m=args.rail_x)
    return [node], {"source": source.describe(), "trigger": not args.stream}


def _start(args: argparse.Namespace, bus) -> tuple[list, dict]:
    if args.node == "camera" and args.source == "realsense":
        return _realsense_camera(args, bus)
    if args.node == "camera":
        from harvest.app.demo import demo_world
        from harvest.app.pipeline import PipelineConfig
        from harvest.bridge.camera_node import SimCameraNode

        world = demo_world(0 if args.seed is None else args.seed, 3 if args.fruit is None else args.fruit)
        node = SimCameraNode(bus, world, PipelineConfig().camera_offset_x_m, args.robot, trigger=not args.stream)
        return [node], {"row_x_range_m": list(world.row.x_range), "trigger": not args.stream}
    if args.node == "perception":
        from harvest.bridge.stage_nodes import PerceptionNode
        from harvest.perception.segmenters import make_segmenter

        return [PerceptionNode(bus, args.robot, segmenter=make_segmenter(args.segmenter))], \
            {"segmenter": args.segmenter}
    if args.node == "mapping":
        from harvest.bridge.stage_nodes import MappingNode

        return [MappingNode(bus, args.robot)], {}
    # arm or rail: one simulated controller
    from harvest.bridge.controller_node import ControllerNode
    from harvest.core.config_file import load_config_file
    from harvest.planning.platform import PlatformConfig
    from harvest.sim.robot import SimRobot, SimRobotConfig

    robot_config = load_config_file(SimRobotConfig, args.robot_config) if args.robot_config else SimRobotConfig()
    if args.platform is not None:
        platform = PlatformConfig.rail_lift() if args.platform == "rail_lift" else PlatformConfig()
        robot_config = dataclasses.replace(robot_config, platform=platform)
    from harvest.bridge.remote_interlock import RemoteControllerView

    robot = SimRobot.create(robot_config)
    # The other controller runs in its own process: the interlock sees it over the bus, doubting it when stale.
    if args.node == "arm":
        controller, other = robot.arm_controller, RemoteControllerView(bus, "rail", args.robot)
        controller.interlock.attach(controller, other)
    else:
        controller, other = robot.rail_controller, RemoteControllerView(bus, "arm", args.robot)
        controller.interlock.attach(other, controller)
    return [ControllerNode(bus, controller, args.robot), other], {}


def _planner(args: argparse.Namespace) -> int:
    from harvest.app.run import RunConfig, print_report, run_session
    from harvest.bridge.zenoh_config import zenoh_config_from_args
    from harvest.core.config_file import load_config_file

    config = load_config_file(RunConfig, args.config) if args.config else RunConfig()
    changes: dict = {"stages": "remote"}
    if args.row is not None:
        row = _floats(args.row, "--row")
        if len(row) != 2 or not row[0] < row[1]:
            raise ValueError(f"--row: two increasing rail positions X0,X1 (m), got {args.row!r}")
        changes["row_x_range_m"] = row
    for name in ("fruit", "seed", "record"):
        if getattr(args, name) is not None:
            changes[name] = getattr(args, name)
    if args.robot != config.pipeline.robot:
        changes["pipeline"] = dataclasses.replace(config.pipeline, robot=args.robot)
    config = dataclasses.replace(config, **changes)
    say = (lambda line: None) if args.json else (lambda line: print(line, flush=True))
    print_report(run_session(config, zenoh_config_from_args(args), progress=say), args.json)
    return 0


def _check_camera_source(args: argparse.Namespace) -> None:
    """--bag/--serial/--rail-x belong to --source realsense; pyrealsense2 must import before a bus opens."""
    realsense = args.node == "camera" and args.source == "realsense"
    given = [flag for flag, value in (("--bag", args.bag), ("--serial", args.serial), ("--rail-x", args.rail_x))
             if value is not None]
    if args.source != "sim" and args.node != "camera":
        given.insert(0, "--source")
    if given and not realsense:
        raise ValueError(f"{', '.join(given)}: only with `harvest node camera --source realsense`")
    if args.bag is not None and args.serial is not None:
        raise ValueError("--bag and --serial: a recording or a device, not both")
    if realsense:
        from harvest.bridge.realsense_node import import_pyrealsense2

        import_pyrealsense2()


def cmd_node(args: argparse.Namespace) -> int:
    from harvest.bridge.realsense_node import RealSenseError, RealSenseNotInstalled
    from harvest.perception.learned_segmenter import ModelError

    try:
        _check_camera_source(args)
        if args.node == "planner":
            return _planner(args)
        return _serve(args)
    except ValueError as exc:   # a bad option value (zenoh config, --row, a config file's field)
        print(f"harvest node {args.node}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    except RealSenseNotInstalled as exc:
        print(f"harvest node {args.node}: {exc.problem}", file=sys.stderr)
        return 2
    except ModelError as exc:   # the learned segmenter's model is missing or made for other features
        print(f"harvest node {args.node}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    except RealSenseError as exc:   # no such recording, not a recording, no device connected
        print(f"harvest node {args.node}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2


def register(subparsers) -> None:
    from harvest.bridge.zenoh_config import add_zenoh_arguments
    from harvest.perception.segmenters import DEFAULT_SEGMENTER, SEGMENTERS

    p = subparsers.add_parser(
        "node", help="one stage as its own process: camera, perception, mapping, planner, arm, rail",
        description="Run one node of the stack on Zenoh. camera/arm/rail: the simulated hardware; perception, "
                    "mapping: the stages; planner: the harvest job through the other nodes (exits when done). "
                    "Peer mode listens on loopback by default; --mode client --connect ENDPOINT joins a router "
                    "(`harvest router`), --zenoh-config FILE a secure profile.",
        epilog="Long-running nodes print {\"node\": NAME, \"ready\": true} when they serve.")
    p.add_argument("node", choices=NODES, help="which node")
    p.add_argument("--robot", default="r1", help="robot name in the key expressions (default r1)")
    g = p.add_argument_group("camera")
    g.add_argument("--source", choices=("sim", "realsense"), default="sim",
                   help="sim: the simulated row (default); realsense: an Intel RealSense device or recording "
                        "(needs pyrealsense2), publishing the same RgbdFrame on the same key")
    g.add_argument("--stream", action="store_true",
                   help="stream frames (sim: at 4 Hz; realsense: every frameset) from where the rail is, instead "
                        "of one per capture request")
    g.add_argument("--bag", metavar="FILE", help="realsense: play this recording (.bag, or .db3 from SDK 2.56) "
                                                  "once at its recorded rate, then exit")
    g.add_argument("--serial", metavar="SN", help="realsense: the device's serial number (default: the first one)")
    g.add_argument("--rail-x", type=float, metavar="M",
                   help="realsense: a fixed rail position (m) for the camera pose, when no rail node runs "
                        "(default: follow the rail state)")
    g = p.add_argument_group("perception")
    g.add_argument("--segmenter", choices=SEGMENTERS, default=DEFAULT_SEGMENTER,
                   help="learned: the shipped network, then shape fits (default); colour: HSV rules and shape fits")
    g = p.add_argument_group("camera and planner")
    g.add_argument("--seed", type=int, help="camera: seed of the simulated row (default 0); planner: seed of the "
                                            "planner's random choices (default: the config's, 0)")
    g.add_argument("--fruit", type=int, help="camera: fruit in the row (default 3); planner: fruit to harvest "
                                             "(default: every mapped fruit)")
    g = p.add_argument_group("planner")
    g.add_argument("--row", metavar="X0,X1", help="rail range of the row segment to harvest (m; the camera node "
                                                   "prints its row's)")
    g.add_argument("--config", metavar="FILE", help="YAML or TOML file of RunConfig fields (flags override it)")
    g.add_argument("--record", metavar="PATH", help="MCAP file to write (default sessions/run-<time>.mcap)")
    g.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    g = p.add_argument_group("arm and rail (simulated)")
    g.add_argument("--platform", choices=("rail", "rail_lift"), help="the platform's axes (default rail)")
    g.add_argument("--robot-config", metavar="FILE", help="YAML or TOML file of SimRobotConfig fields")
    add_zenoh_arguments(p)
    p.set_defaults(func=cmd_node)
