"""Batched kinematics of a serial arm, compiled with numba: FK, link-box poses and damped-least-squares IK.

The planners' inner loops (collision checking of thousands of configurations, the goal search of Bac 2015
§2.3.2 over 13 or 36 azimuths × 8 robot positions) need kinematics of many configurations at once; one
pinocchio call per configuration costs ~1 µs of Python overhead each. :class:`Chain` flattens any
pinocchio model made of 1-DOF joints (revolute or prismatic, aligned or not) into arrays, and the
``@njit`` kernels below evaluate it. ``tests/test_planning_chain.py`` checks them against pinocchio.

Frames: every pose returned is in the *world* frame for a given mount ``world_T_base`` (4, 4) per
configuration, so that one batch may mix rail positions.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numba
import numpy as np
import pinocchio as pin

__all__ = ["Chain", "UnsupportedJoint", "chain_of", "fk_batch", "ik_batch", "IkBatchConfig", "IkBatchResult"]

log = logging.getLogger(__name__)


class UnsupportedJoint(ValueError):
    """The model has a joint the batched kernels cannot evaluate (only 1-DOF revolute / prismatic)."""


@dataclass(frozen=True)
class Chain:
    """A pinocchio model as flat arrays. Joint k (0-based) = pinocchio joint k + 1.

    ``parent`` (J,) int: index of the parent joint, −1 = the base. ``placement`` (J, 4, 4): parent_T_joint
    at q = 0. ``axis`` (J, 3): unit motion axis in the joint frame. ``prismatic`` (J,) bool. ``box_joint``
    (B,) / ``joint_T_box`` (B, 4, 4): link boxes. ``tcp_joint`` / ``joint_T_tcp``: the tool frame.
    """

    parent: np.ndarray
    placement: np.ndarray
    axis: np.ndarray
    prismatic: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    box_joint: np.ndarray
    joint_T_box: np.ndarray
    tcp_joint: int
    joint_T_tcp: np.ndarray

    @property
    def nq(self) -> int:
        return len(self.parent)


_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def _joint_axis(jm) -> tuple[np.ndarray, bool]:
    name = jm.shortname()
    if jm.nq != 1 or jm.nv != 1:
        raise UnsupportedJoint(f"joint type {name} has nq={jm.nq}; the batched kernels need 1-DOF joints")
    for kind, prismatic in (("JointModelR", False), ("JointModelP", True)):
        if name.startswith(kind) and name[len(kind):] in _AXES:
            return np.array(_AXES[name[len(kind):]]), prismatic
    if name == "JointModelRevoluteUnaligned":
        return np.array(jm.extract().axis, dtype=float), False
    if name == "JointModelPrismaticUnaligned":
        return np.array(jm.extract().axis, dtype=float), True
    raise UnsupportedJoint(f"joint type {name} is not supported by the batched kernels")


def chain_of(arm) -> Chain:
    """Flatten an :class:`~planning.crops_arm.ArmModel` (any of its robots) into a :class:`Chain`."""
    model: pin.Model = arm.model
    n = model.njoints - 1
    parent = np.empty(n, np.int64)
    placement = np.empty((n, 4, 4))
    axis = np.empty((n, 3))
    prismatic = np.empty(n, np.bool_)
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if jm.idx_q != j - 1:
            raise UnsupportedJoint(f"joint {model.names[j]}: configuration index {jm.idx_q} != {j - 1}")
        parent[j - 1] = model.parents[j] - 1
        placement[j - 1] = model.jointPlacements[j].homogeneous
        axis[j - 1], prismatic[j - 1] = _joint_axis(jm)
    boxes = arm.link_boxes
    box_joint = np.array([b.joint_id - 1 for b in boxes], np.int64)
    joint_T_box = np.array([b.joint_T_box for b in boxes]).reshape(-1, 4, 4)
    tcp = model.frames[arm.tcp_frame_id]
    return Chain(parent, placement, axis, prismatic, np.asarray(arm.lower, float), np.asarray(arm.upper, float),
                 box_joint, joint_T_box, int(tcp.parentJoint) - 1, tcp.placement.homogeneous)


# ---------------------------------------------------------------------------------------------------------
# numba kernels (plain arrays in, plain arrays out)


@numba.njit(cache=True, inline="always")
def _motion(axis, prismatic, q, out):
    """out (4,4) = joint motion for value q about/along ``axis`` (Rodrigues)."""
    for r in range(4):
        for c in range(4):
            out[r, c] = 1.0 if r == c else 0.0
    if prismatic:
        out[0, 3] = axis[0] * q
        out[1, 3] = axis[1] * q
        out[2, 3] = axis[2] * q
    else:
        x, y, z = axis[0], axis[1], axis[2]
        c = np.cos(q)
        s = np.sin(q)
        t = 1.0 - c
        out[0, 0] = t * x * x + c
        out[0, 1] = t * x * y - s * z
        out[0, 2] = t * x * z + s * y
        out[1, 0] = t * x * y + s * z
        out[1, 1] = t * y * y + c
        out[1, 2] = t * y * z - s * x
        out[2, 0] = t * x * z - s * y
        out[2, 1] = t * y * z + s * x
        out[2, 2] = t * z * z + c


@numba.njit(cache=True, inline="always")
def _mul(a, b, out):
    for r in range(3):
        for c in range(4):
            out[r, c] = a[r, 0] * b[0, c] + a[r, 1] * b[1, c] + a[r, 2] * b[2, c] + (a[r, 3] if c == 3 else 0.0)
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@numba.njit(cache=True)
def joint_poses(parent, placement, axis, prismatic, world_T_base, q, out):
    """out (J, 4, 4) = world_T_joint for one configuration q (J,).

    Joints about / along their z axis (every modified-DH joint) take a short path: parent_T_joint ·
    motion only touches columns 0–1 (revolute) or column 3 (prismatic), so the product with the parent
    pose is one 3 × 4 product, without building the motion matrix. Other axes use Rodrigues.
    """
    tmp = np.empty((4, 4))
    mot = np.empty((4, 4))
    for j in range(len(parent)):
        pj = parent[j]
        zaxis = axis[j, 0] == 0.0 and axis[j, 1] == 0.0 and axis[j, 2] == 1.0
        if zaxis:
            # tmp = placement · motion, rows 0..2
            if prismatic[j]:
                for r in range(3):
                    tmp[r, 0] = placement[j, r, 0]
                    tmp[r, 1] = placement[j, r, 1]
                    tmp[r, 2] = placement[j, r, 2]
                    tmp[r, 3] = placement[j, r, 3] + q[j] * placement[j, r, 2]
            else:
                c = np.cos(q[j])
                s = np.sin(q[j])
                for r in range(3):
                    p0 = placement[j, r, 0]
                    p1 = placement[j, r, 1]
                    tmp[r, 0] = c * p0 + s * p1
                    tmp[r, 1] = c * p1 - s * p0
                    tmp[r, 2] = placement[j, r, 2]
                    tmp[r, 3] = placement[j, r, 3]
            if pj < 0:
                for r in range(3):
                    a0, a1, a2, a3 = world_T_base[r, 0], world_T_base[r, 1], world_T_base[r, 2], world_T_base[r, 3]
                    for cc in range(4):
                        out[j, r, cc] = a0 * tmp[0, cc] + a1 * tmp[1, cc] + a2 * tmp[2, cc]
                    out[j, r, 3] += a3
            else:
                for r in range(3):
                    a0, a1, a2, a3 = out[pj, r, 0], out[pj, r, 1], out[pj, r, 2], out[pj, r, 3]
                    for cc in range(4):
                        out[j, r, cc] = a0 * tmp[0, cc] + a1 * tmp[1, cc] + a2 * tmp[2, cc]
                    out[j, r, 3] += a3
            out[j, 3, 0] = 0.0
            out[j, 3, 1] = 0.0
            out[j, 3, 2] = 0.0
            out[j, 3, 3] = 1.0
            continue
        if pj < 0:
            _mul(world_T_base, placement[j], tmp)
        else:
            _mul(out[pj], placement[j], tmp)
        _motion(axis[j], prismatic[j], q[j], mot)
        _mul(tmp, mot, out[j])


@numba.njit(cache=True)
def _fk_batch(parent, placement, axis, prismatic, world_T_bases, qs, tcp_joint, joint_T_tcp, out):
    poses = np.empty((len(parent), 4, 4))
    for m in range(qs.shape[0]):
        joint_poses(parent, placement, axis, prismatic, world_T_bases[m], qs[m], poses)
        _mul(poses[tcp_joint], joint_T_tcp, out[m])


def fk_batch(chain: Chain, qs: np.ndarray, world_T_bases: np.ndarray | None = None) -> np.ndarray:
    """world_T_tcp (M, 4, 4) of configurations ``qs`` (M, n); mounts (M, 4, 4) or (4, 4), default identity."""
    qs = np.ascontiguousarray(np.atleast_2d(qs), dtype=float)
    if qs.shape[1] != chain.nq:
        raise ValueError(f"fk_batch: configurations need {chain.nq} joints, got {qs.shape[1]}")
    mounts = _mounts(world_T_bases, len(qs))
    out = np.empty((len(qs), 4, 4))
    _fk_batch(chain.parent, chain.placement, chain.axis, chain.prismatic, mounts, qs, chain.tcp_joint,
              chain.joint_T_tcp, out)
    return out


def _mounts(world_T_bases: np.ndarray | None, m: int) -> np.ndarray:
    if world_T_bases is None:
        return np.broadcast_to(np.eye(4), (m, 4, 4)).copy()
    w = np.asarray(world_T_bases, dtype=float)
    if w.shape == (4, 4):
        return np.broadcast_to(w, (m, 4, 4)).copy()
    if w.shape != (m, 4, 4):
        raise ValueError(f"world_T_bases: need (4, 4) or ({m}, 4, 4), got {w.shape}")
    return np.ascontiguousarray(w)


@dataclass(frozen=True, slots=True)
class IkBatchConfig:
    """Damped-least-squares IK on SE(3) for many (target, seed) problems at once.

    ``damping`` λ² (steadier near singularities vs slower), ``max_step`` the largest joint move per
    iteration (rad or m), tolerances on the final pose. ``orientation_weight`` (m/rad) scales rotation
    errors against position errors in the least-squares step.
    """

    max_iterations: int = 60
    #: Give up on a start whose pose error (m + weighted rad) has not fallen below ``stall_ratio`` of
    #: what it was ``stall_window`` iterations before: an out-of-reach pose stalls far from its target,
    #: and running it to ``max_iterations`` was most of the goal search's time. 0 disables.
    stall_window: int = 10
    stall_ratio: float = 0.9
    damping: float = 1e-3
    max_step: float = 0.35
    position_tolerance: float = 1e-3   # m
    rotation_tolerance: float = 1e-2   # rad (≈ 0.6°)
    orientation_weight: float = 0.3    # m per rad

    def __post_init__(self):
        if self.max_iterations < 1:
            raise ValueError("IkBatchConfig.max_iterations: must be >= 1")
        if self.stall_window < 0 or not 0.0 < self.stall_ratio <= 1.0:
            raise ValueError("IkBatchConfig.stall_window: must be >= 0, stall_ratio in (0, 1]")


@dataclass(frozen=True, slots=True)
class IkBatchResult:
    """q (P, S, n) final joints per problem and seed, ``converged`` (P, S), residuals (P, S) in m and rad."""

    q: np.ndarray
    converged: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray


@numba.njit(cache=True, inline="always")
def _solve_spd6(a, err, low, y):
    """y = a⁻¹ err for the damped normal matrix a (6, 6) = J Jᵀ + λ²I (symmetric positive definite), by a
    Cholesky factorisation into ``low`` (no allocation). Returns False if a is not positive definite."""
    for i in range(6):
        for j in range(i + 1):
            s = a[i, j]
            for k in range(j):
                s -= low[i, k] * low[j, k]
            if i == j:
                if s <= 0.0:
                    return False
                low[i, i] = np.sqrt(s)
            else:
                low[i, j] = s / low[j, j]
    for i in range(6):
        s = err[i]
        for k in range(i):
            s -= low[i, k] * y[k]
        y[i] = s / low[i, i]
    for i in range(5, -1, -1):
        s = y[i]
        for k in range(i + 1, 6):
            s -= low[k, i] * y[k]
        y[i] = s / low[i, i]
    return True


@numba.njit(cache=True)
def _ik_one(parent, placement, axis, prismatic, lower, upper, tcp_joint, joint_T_tcp, world_T_base, target,
            q, max_iter, damping, max_step, ptol, rtol, wrot, stall_window, stall_ratio,
            poses, tcp, jac, err, a, low, y, dq, r):
    """Damped least squares from q (updated in place); scratch arrays are the caller's. Returns (dp, dr)."""
    n = len(parent)
    dp = 1e9
    dr = 1e9
    ref = 1e18
    for it in range(max_iter + 1):
        joint_poses(parent, placement, axis, prismatic, world_T_base, q, poses)
        _mul(poses[tcp_joint], joint_T_tcp, tcp)
        # position error (world) and rotation error: axis-angle of target · tcpᵀ (world)
        for k in range(3):
            err[k] = target[k, 3] - tcp[k, 3]
        dp = np.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2)
        # R = Rt · Rcᵀ
        for i in range(3):
            for j in range(3):
                r[i, j] = target[i, 0] * tcp[j, 0] + target[i, 1] * tcp[j, 1] + target[i, 2] * tcp[j, 2]
        cos_t = 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)
        cos_t = min(1.0, max(-1.0, cos_t))
        theta = np.arccos(cos_t)
        vx = r[2, 1] - r[1, 2]
        vy = r[0, 2] - r[2, 0]
        vz = r[1, 0] - r[0, 1]
        sn = np.sin(theta)
        if sn > 1e-6:
            f = theta / (2.0 * sn)
            err[3], err[4], err[5] = vx * f, vy * f, vz * f
        elif theta < 1.0:
            err[3], err[4], err[5] = 0.5 * vx, 0.5 * vy, 0.5 * vz
        else:  # θ ≈ π: axis from the diagonal
            err[3] = np.sqrt(max(0.0, 0.5 * (r[0, 0] + 1.0))) * np.pi
            err[4] = np.sqrt(max(0.0, 0.5 * (r[1, 1] + 1.0))) * np.pi
            err[5] = np.sqrt(max(0.0, 0.5 * (r[2, 2] + 1.0))) * np.pi
        dr = theta
        if dp < ptol and dr < rtol:
            return dp, dr
        if it == max_iter:
            break
        if stall_window > 0 and it % stall_window == 0:
            e = dp + wrot * dr
            if e > stall_ratio * ref:
                break
            ref = e
        # geometric Jacobian in the world frame at the tcp origin
        for j in range(n):
            ax = poses[j, 0, 0] * axis[j, 0] + poses[j, 0, 1] * axis[j, 1] + poses[j, 0, 2] * axis[j, 2]
            ay = poses[j, 1, 0] * axis[j, 0] + poses[j, 1, 1] * axis[j, 1] + poses[j, 1, 2] * axis[j, 2]
            az = poses[j, 2, 0] * axis[j, 0] + poses[j, 2, 1] * axis[j, 1] + poses[j, 2, 2] * axis[j, 2]
            if prismatic[j]:
                jac[0, j], jac[1, j], jac[2, j] = ax, ay, az
                jac[3, j], jac[4, j], jac[5, j] = 0.0, 0.0, 0.0
            else:
                px = tcp[0, 3] - poses[j, 0, 3]
                py = tcp[1, 3] - poses[j, 1, 3]
                pz = tcp[2, 3] - poses[j, 2, 3]
                jac[0, j] = ay * pz - az * py
                jac[1, j] = az * px - ax * pz
                jac[2, j] = ax * py - ay * px
                jac[3, j], jac[4, j], jac[5, j] = ax * wrot, ay * wrot, az * wrot
        for k in range(3, 6):
            err[k] *= wrot
        for i in range(6):
            for j in range(i + 1):
                s = 0.0
                for k in range(n):
                    s += jac[i, k] * jac[j, k]
                a[i, j] = s + (damping if i == j else 0.0)
                a[j, i] = a[i, j]
        if not _solve_spd6(a, err, low, y):
            y[:] = np.linalg.solve(a, err)
        big = 0.0
        for k in range(n):
            s = 0.0
            for i in range(6):
                s += jac[i, k] * y[i]
            dq[k] = s
            if abs(s) > big:
                big = abs(s)
        scale = max_step / big if big > max_step else 1.0
        for k in range(n):
            q[k] = min(upper[k], max(lower[k], q[k] + scale * dq[k]))
    return dp, dr


@numba.njit(cache=True)
def _ik_batch(parent, placement, axis, prismatic, lower, upper, tcp_joint, joint_T_tcp, mounts, targets, seeds,
              max_iter, damping, max_step, ptol, rtol, wrot, stall_window, stall_ratio, q_out, pe, re):
    n = len(parent)
    poses = np.empty((n, 4, 4))
    tcp = np.empty((4, 4))
    jac = np.empty((6, n))
    err = np.empty(6)
    a = np.empty((6, 6))
    low = np.zeros((6, 6))
    y = np.empty(6)
    dq = np.empty(n)
    r = np.empty((3, 3))
    for p in range(seeds.shape[0]):
        for s in range(seeds.shape[1]):
            q = q_out[p, s]
            for k in range(n):
                q[k] = min(upper[k], max(lower[k], seeds[p, s, k]))
            dp, dr = _ik_one(parent, placement, axis, prismatic, lower, upper, tcp_joint, joint_T_tcp, mounts[p],
                             targets[p], q, max_iter, damping, max_step, ptol, rtol, wrot, stall_window,
                             stall_ratio, poses, tcp, jac, err, a, low, y, dq, r)
            pe[p, s] = dp
            re[p, s] = dr


def ik_batch(chain: Chain, world_T_targets: np.ndarray, seeds: np.ndarray, world_T_bases: np.ndarray | None = None,
             config: IkBatchConfig | None = None) -> IkBatchResult:
    """Solve P target poses (P, 4, 4) from S seeds each ((P, S, n) or (S, n) shared), mounts (P, 4, 4)."""
    cfg = config if config is not None else IkBatchConfig()
    targets = np.ascontiguousarray(np.asarray(world_T_targets, float).reshape(-1, 4, 4))
    p = len(targets)
    seeds = np.asarray(seeds, float)
    if seeds.ndim == 2:
        seeds = np.broadcast_to(seeds, (p, *seeds.shape))
    if seeds.ndim != 3 or seeds.shape[0] != p or seeds.shape[2] != chain.nq:
        raise ValueError(f"ik_batch: seeds need shape ({p}, S, {chain.nq}) or (S, {chain.nq}), got {seeds.shape}")
    seeds = np.ascontiguousarray(seeds)
    mounts = _mounts(world_T_bases, p)
    q = np.empty_like(seeds)
    pe = np.empty(seeds.shape[:2])
    re = np.empty(seeds.shape[:2])
    _ik_batch(chain.parent, chain.placement, chain.axis, chain.prismatic, chain.lower, chain.upper, chain.tcp_joint,
              chain.joint_T_tcp, mounts, targets, seeds, cfg.max_iterations, cfg.damping, cfg.max_step,
              cfg.position_tolerance, cfg.rotation_tolerance, cfg.orientation_weight, cfg.stall_window,
              cfg.stall_ratio, q, pe, re)
    ok = (pe < cfg.position_tolerance) & (re < cfg.rotation_tolerance)
    return IkBatchResult(q, ok, pe, re)
