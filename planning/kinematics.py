"""Jacobians, harvest poses and numerical inverse kinematics of the arm (pinocchio).

Bac 2015 §2.3.2 takes end-effector poses in the horizontal plane, parameterised by the azimuth φ_EE
(0 = straight into the row), and solves IK numerically (Corke's toolbox). Here IK is closed-loop
damped least squares on SE(3) (pinocchio's log6 error and its Jacobian), clamped to the joint limits,
restarted from several seeds; each distinct converged solution is returned.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from harvest.mapping.types import FruitPrimitive
from harvest.planning.arm_model import ArmModel, ArmWorkspace, fk
from harvest.planning.rail import world_T_base

__all__ = ["IkConfig", "IkResult", "jacobian", "approach_axis", "harvest_pose", "harvest_poses", "solve_ik", "pose_error",
           "position_ik_towards"]

log = logging.getLogger(__name__)


def jacobian(arm: ArmModel, ws: ArmWorkspace, q: np.ndarray, frame_id: int | None = None,
             reference: pin.ReferenceFrame = pin.LOCAL_WORLD_ALIGNED) -> np.ndarray:
    """(6, n) frame Jacobian [linear; angular] of ``frame_id`` (default: tcp), expressed in the base frame
    axes at the frame origin (``LOCAL_WORLD_ALIGNED``) unless ``reference`` says otherwise."""
    fid = arm.tcp_frame_id if frame_id is None else frame_id
    q = np.asarray(q, dtype=float)
    return pin.computeFrameJacobian(arm.model, ws.data, q, fid, reference)


def position_ik_towards(arm: ArmModel, ws: ArmWorkspace, seed: np.ndarray, target: np.ndarray, q_ref: np.ndarray,
                        iterations: int, tolerance_m: float, null_space_gain: float, max_move: float) -> np.ndarray:
    """Position-only damped least squares from ``seed`` towards the TCP position ``target`` (base frame).

    The planners' IK projection of a workspace point: within the joint limits, at most ``max_move``
    (joint-space distance) from the seed, so the result lies on the way to the target when it is far.
    The arm's redundancy (null space of the position Jacobian) is pulled towards ``q_ref`` with
    ``null_space_gain``, so that configurations near the goal's TCP also resemble the goal configuration.
    """
    q = np.asarray(seed, float).copy()
    lam2 = 1e-3
    for _ in range(iterations):
        err = target - fk_tcp_position(arm, ws, q)
        if np.linalg.norm(err) <= tolerance_m:
            break
        j = jacobian(arm, ws, q)[:3]
        j_pinv = j.T @ np.linalg.inv(j @ j.T + lam2 * np.eye(3))
        dq = j_pinv @ err + null_space_gain * (q_ref - q - j_pinv @ (j @ (q_ref - q)))
        step = np.max(np.abs(dq))
        if step > 0.3:
            dq *= 0.3 / step
        q = np.clip(q + dq, arm.lower, arm.upper)
        if np.linalg.norm(q - seed) >= max_move:
            break
    delta = q - seed
    dist = float(np.linalg.norm(delta))
    return seed + delta * (max_move / dist) if dist > max_move else q


def fk_tcp_position(arm: ArmModel, ws: ArmWorkspace, q: np.ndarray) -> np.ndarray:
    """(3,) TCP position in the base frame."""
    return fk(arm, ws, q)[:3, 3]


def approach_axis(phi_ee: float) -> np.ndarray:
    """a(φ_EE) = (−sin φ_EE, cos φ_EE, 0): the horizontal world direction the end effector points along."""
    return np.array([-np.sin(phi_ee), np.cos(phi_ee), 0.0])


def harvest_pose(fruit: FruitPrimitive, phi_ee: float, standoff: float = 0.02) -> np.ndarray:
    """world_T_tcp of the pre-grasp pose in front of ``fruit`` at azimuth ``phi_ee`` (rad).

    The tool z axis (approach) is a(φ_EE), horizontal; the tool y axis (the 110 mm box height) points
    straight down, as it does at q = 0; the TCP sits ``standoff`` (m) before the fruit surface:
    centre − a·(radius + standoff).
    """
    return harvest_poses(fruit, np.array([phi_ee], float), standoff)[0]


def harvest_poses(fruit: FruitPrimitive, phi_ee: np.ndarray, standoff: float = 0.02) -> np.ndarray:
    """(A, 4, 4) :func:`harvest_pose` for A azimuths at once (the goal search's 13 or 36)."""
    phi = np.asarray(phi_ee, float).reshape(-1)
    s, c = np.sin(phi), np.cos(phi)
    t = np.zeros((len(phi), 4, 4))
    # columns x = y × a = (cos φ, sin φ, 0), y = (0, 0, −1), a = (−sin φ, cos φ, 0)
    t[:, 0, 0], t[:, 1, 0] = c, s
    t[:, 2, 1] = -1.0
    t[:, 0, 2], t[:, 1, 2] = -s, c
    reach = fruit.radius + standoff
    t[:, 0, 3] = fruit.centre[0] + s * reach
    t[:, 1, 3] = fruit.centre[1] - c * reach
    t[:, 2, 3] = fruit.centre[2]
    t[:, 3, 3] = 1.0
    return t


@dataclass(frozen=True, slots=True)
class IkConfig:
    """Damped-least-squares IK settings.

    ``n_seeds``: random restarts (more = more solutions and a higher success rate, linearly slower).
    ``damping``: DLS λ² (larger = steadier near singularities, slower convergence). ``max_step``:
    largest joint step per iteration (rad or m). ``distinct``: two solutions whose joints all differ by
    less than this (rad or m) count as one.
    """

    n_seeds: int = 12
    max_iterations: int = 150
    damping: float = 1e-4
    step: float = 1.0
    max_step: float = 0.3
    position_tolerance: float = 1e-3   # m
    rotation_tolerance: float = 1e-3   # rad
    distinct: float = 0.05


@dataclass(frozen=True, slots=True)
class IkResult:
    """Converged, distinct IK solutions (M, n) in the order found; M = 0 when none converged.

    ``best_position_error`` / ``best_rotation_error`` are the smallest residuals reached over all seeds
    (m, rad), useful to tell "just out of reach" from "far out of reach".
    """

    solutions: np.ndarray
    seeds_tried: int
    best_position_error: float
    best_rotation_error: float

    @property
    def found(self) -> bool:
        return len(self.solutions) > 0


def pose_error(current: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """(position error m, rotation angle error rad) between two 4×4 poses."""
    dp = float(np.linalg.norm(current[:3, 3] - target[:3, 3]))
    rel = current[:3, :3].T @ target[:3, :3]
    angle = float(np.arccos(np.clip(0.5 * (np.trace(rel) - 1.0), -1.0, 1.0)))
    return dp, angle


def _solve_from(arm: ArmModel, ws: ArmWorkspace, base_T_target: pin.SE3, q0: np.ndarray,
                cfg: IkConfig) -> tuple[np.ndarray, float, float]:
    model, data, fid = arm.model, ws.data, arm.tcp_frame_id
    q = np.clip(q0, arm.lower, arm.upper)
    eye6 = np.eye(6)
    dp = dr = np.inf
    for _ in range(cfg.max_iterations):
        pin.forwardKinematics(model, data, q)
        current = pin.updateFramePlacement(model, data, fid)
        current_T_target = current.actInv(base_T_target)
        err = pin.log6(current_T_target).vector           # local-frame twist to the target
        dp = float(np.linalg.norm(current_T_target.translation))
        dr = float(np.linalg.norm(err[3:]))
        if dp < cfg.position_tolerance and dr < cfg.rotation_tolerance:
            break
        jac = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
        jac = pin.Jlog6(current_T_target.inverse()) @ jac
        v = jac.T @ np.linalg.solve(jac @ jac.T + cfg.damping * eye6, err)
        v *= cfg.step
        norm = np.max(np.abs(v))
        if norm > cfg.max_step:
            v *= cfg.max_step / norm
        q = np.clip(q + v, arm.lower, arm.upper)           # all joints are 1-D: integrate = add
    return q, dp, dr


def solve_ik(arm: ArmModel, ws: ArmWorkspace, world_T_tcp: np.ndarray, rail_position: float,
             rng: np.random.Generator, config: IkConfig | None = None,
             seeds: np.ndarray | None = None) -> IkResult:
    """Joint vectors reaching ``world_T_tcp`` with the platform at ``rail_position`` (m).

    ``seeds`` (S, n), if given, are tried first (e.g. the start configuration, so the nearest solution
    is likely found); then ``config.n_seeds`` uniform random seeds within the joint limits from ``rng``.
    """
    cfg = config if config is not None else IkConfig()
    base_T_target = pin.SE3(np.linalg.inv(world_T_base(rail_position)) @ np.asarray(world_T_tcp, float))
    given = np.empty((0, arm.nq)) if seeds is None else np.atleast_2d(np.asarray(seeds, float))
    all_seeds = np.vstack((given, rng.uniform(arm.lower, arm.upper, size=(cfg.n_seeds, arm.nq))))
    sols: list[np.ndarray] = []
    best_p = best_r = np.inf
    for q0 in all_seeds:
        q, dp, dr = _solve_from(arm, ws, base_T_target, q0, cfg)
        if dp + dr < best_p + best_r:
            best_p, best_r = dp, dr
        if dp < cfg.position_tolerance and dr < cfg.rotation_tolerance:
            if all(np.max(np.abs(q - s)) >= cfg.distinct for s in sols):
                sols.append(q)
    out = np.array(sols).reshape(-1, arm.nq)
    out.flags.writeable = False
    log.debug("IK: %d solutions from %d seeds (best residual %.2e m, %.2e rad)",
              len(out), len(all_seeds), best_p, best_r)
    return IkResult(out, len(all_seeds), float(best_p), float(best_r))
