"""`harvest robot info|fk|ik --robot NAME`: the robot models (CROPS, PPRR, any URDF arm) from the shell.

``fk`` prints the end-effector pose in the robot base frame: ``{"base_T_ee": 4×4}`` (the ``ee`` frame:
for CROPS the end-effector box centre; ``base_T_tcp``, the tool tip, is printed too). ``ik`` solves a
base-frame pose (``--xyz``, ``--rpy`` in rad) from several random seeds and prints the distinct solutions.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np


class JointCountError(ValueError):
    """--q has the wrong number of values for the robot."""


def _floats(text: str, what: str) -> np.ndarray:
    try:
        return np.array([float(v) for v in text.split(",") if v.strip() != ""], float)
    except ValueError:
        raise ValueError(f"{what}: expected comma-separated numbers, got {text!r}") from None


def _frame(arm, q, fid) -> np.ndarray:
    import pinocchio as pin

    data = arm.model.createData()
    pin.framesForwardKinematics(arm.model, data, q)
    return data.oMf[fid].homogeneous


def _info(arm) -> dict:
    return {"robot": arm.name, "nq": arm.nq, "joint_names": list(arm.joint_names),
            "lower": arm.lower.tolist(), "upper": arm.upper.tolist(), "prismatic": arm.prismatic.tolist(),
            "link_boxes": [{"name": b.name, "link": b.link, "size_m": b.size.tolist()} for b in arm.link_boxes],
            "self_collision_pairs": [[arm.link_boxes[i].link, arm.link_boxes[j].link]
                                     for i, j in arm.self_collision_pairs]}


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    import pinocchio as pin

    return pin.rpy.rpyToMatrix(r, p, y)


def run(args: argparse.Namespace) -> int:
    from harvest.planning.robots import UnknownRobot, build_robot

    try:
        arm = build_robot(args.robot)
        if args.action == "info":
            out = _info(arm)
            text = (f"{out['robot']}: {out['nq']} joints ({', '.join(out['joint_names'])}), "
                    f"{len(out['link_boxes'])} link boxes, {len(out['self_collision_pairs'])} self-collision pairs")
        elif args.action == "fk":
            q = _floats(args.q, "--q")
            if q.shape != (arm.nq,):
                raise JointCountError(f"--q: robot {arm.name} has {arm.nq} joints, got {len(q)} values")
            ee, tcp = _frame(arm, q, arm.ee_frame_id), _frame(arm, q, arm.tcp_frame_id)
            out = {"base_T_ee": ee.tolist(), "base_T_tcp": tcp.tolist()}
            text = "base_T_ee =\n" + np.array2string(ee, precision=4, suppress_small=True)
        else:
            from harvest.planning.chain import chain_of
            from harvest.planning.ik import solve_ik

            xyz = _floats(args.xyz, "--xyz")
            rpy = _floats(args.rpy, "--rpy")
            if xyz.shape != (3,) or rpy.shape != (3,):
                raise ValueError("--xyz and --rpy need 3 values each")
            target = np.eye(4)
            target[:3, :3], target[:3, 3] = _rpy(*rpy), xyz
            rng = np.random.default_rng(args.seed)
            lo, hi = np.maximum(arm.lower, -np.pi), np.minimum(arm.upper, np.pi)
            seeds = rng.uniform(lo, hi, size=(args.seeds, arm.nq))
            res = solve_ik(chain_of(arm), target, np.eye(4), rng, 0, seeds=seeds)
            sols = list(res.solutions)
            out = {"solutions": [s.tolist() for s in sols], "seeds": args.seeds,
                   "best_position_error_m": res.best_position_error,
                   "best_rotation_error_rad": res.best_rotation_error}
            text = f"{len(sols)} distinct solutions from {args.seeds} seeds" + "".join(
                "\n  " + np.array2string(s, precision=4, suppress_small=True) for s in sols)
    except (JointCountError, UnknownRobot, ValueError) as exc:
        print(f"harvest robot {args.action}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(out) if args.json else text)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("robot", help="robot models: info, forward and inverse kinematics",
                              description="CROPS 9-DOF (Bac 2015), PPRR cucumber arm (Van Henten 2009), ur5 "
                                          "(example-robot-data) or any .urdf path.")
    sub = p.add_subparsers(dest="action", required=True)
    for name, help_text in (("info", "joints, limits, link boxes"), ("fk", "end-effector pose in the base frame"),
                            ("ik", "joint solutions for a base-frame pose")):
        s = sub.add_parser(name, help=help_text)
        s.add_argument("--robot", default="crops", help="crops | pprr | ur5 | PATH.urdf (default crops)")
        s.add_argument("--json", action="store_true", help="print one JSON object instead of text")
        if name == "fk":
            s.add_argument("--q", required=True, help="joint values q1,...,qn (m / rad)")
        if name == "ik":
            s.add_argument("--xyz", required=True, help="target position x,y,z in the base frame (m)")
            s.add_argument("--rpy", default="0,0,0", help="target roll,pitch,yaw (rad, default 0,0,0)")
            s.add_argument("--seeds", type=int, default=16, help="random IK starts (default 16)")
            s.add_argument("--seed", type=int, default=0, help="seed of the IK starts (default 0)")
        s.set_defaults(func=run)
