"""Inverse kinematics: one damped-least-squares solver, batched and compiled with numba, for every use.

Bac 2015 §2.3.2 solves the harvest pose numerically (Corke's toolbox); here, for any 1-DOF-joint arm
flattened into a :class:`~harvest.planning.chain.Chain`:

* :func:`ik_batch` — SE(3) targets, many (target, seed) problems in one call: the goal search's 104 or
  288 poses (:mod:`harvest.planning.goal_search`), ``harvest robot ik``;
* :func:`solve_ik` — the distinct converged solutions of one pose from several seeds (:func:`~harvest.planning.goal_configuration.find_goal`);
* :func:`position_ik_towards` — position only, with the arm's redundancy pulled towards a reference
  configuration and the move bounded: the planners' projection of a workspace sample (Chen 2023 Alg. 2).

All share one :class:`IkConfig` (damping, step, tolerances), one world-frame geometric Jacobian at the
tool centre point and one rotation error (the axis-angle of target · currentᵀ), which the tests check
against ``pinocchio.computeFrameJacobian`` (``LOCAL_WORLD_ALIGNED``) and ``pinocchio.log3``/``log6``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from harvest.planning.chain import Chain, _mul, joint_poses, kernel_array, mounts_of

__all__ = ["IkConfig", "IkBatchResult", "IkResult", "ik_batch", "solve_ik", "position_ik_towards",
           "tcp_jacobian", "ik_error"]


@dataclass(frozen=True, slots=True)
class IkConfig:
    """Damped-least-squares IK settings, shared by every solver of this module.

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
            raise ValueError("IkConfig.max_iterations: must be >= 1")
        if self.stall_window < 0 or not 0.0 < self.stall_ratio <= 1.0:
            raise ValueError("IkConfig.stall_window: must be >= 0, stall_ratio in (0, 1]")
        for f in ("damping", "max_step", "position_tolerance", "rotation_tolerance", "orientation_weight"):
            if not getattr(self, f) > 0:
                raise ValueError(f"IkConfig.{f}: must be > 0, got {getattr(self, f)}")


@dataclass(frozen=True, slots=True)
class IkBatchResult:
    """q (P, S, n) final joints per problem and seed, ``converged`` (P, S), residuals (P, S) in m and rad."""

    q: np.ndarray
    converged: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray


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


# ---------------------------------------------------------------------------------------------------------
# numba kernels


@numba.njit(cache=True, inline="always")
def _solve_spd(a, rhs, low, y, m):
    """y[:m] = a⁻¹ rhs for the damped normal matrix a[:m, :m] = J Jᵀ + λ²I (symmetric positive definite), by
    a Cholesky factorisation into ``low`` (no allocation). Returns False if a is not positive definite."""
    for i in range(m):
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
    for i in range(m):
        s = rhs[i]
        for k in range(i):
            s -= low[i, k] * y[k]
        y[i] = s / low[i, i]
    for i in range(m - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, m):
            s -= low[k, i] * y[k]
        y[i] = s / low[i, i]
    return True


@numba.njit(cache=True, inline="always")
def _damped_normal(jac, m, damping, a):
    """a[:m, :m] = J Jᵀ + λ²I over the first m rows of the Jacobian ``jac`` (m, n)."""
    for i in range(m):
        for j in range(i + 1):
            s = 0.0
            for k in range(jac.shape[1]):
                s += jac[i, k] * jac[j, k]
            a[i, j] = s + (damping if i == j else 0.0)
            a[j, i] = a[i, j]


@numba.njit(cache=True, inline="always")
def _rotation_error(target, tcp, r, err):
    """err[3:6] = axis-angle vector of R_target · R_tcpᵀ (world frame); returns its angle θ (rad)."""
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
    return theta


@numba.njit(cache=True, inline="always")
def _tcp_jacobian(poses, axis, prismatic, tcp, wrot, jac):
    """jac (6, n) = geometric Jacobian [linear; wrot · angular] at the tcp origin, in the world frame."""
    for j in range(len(prismatic)):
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


@numba.njit(cache=True)
def _ik_one(parent, placement, axis, prismatic, lower, upper, tcp_joint, joint_T_tcp, world_T_base, target,
            q, max_iter, damping, max_step, ptol, rtol, wrot, stall_window, stall_ratio,
            poses, tcp, jac, err, a, low, y, dq, r):
    """Damped least squares on SE(3) from q (updated in place); scratch arrays are the caller's.
    Returns the final (position error m, rotation error rad)."""
    n = len(parent)
    dp = 1e9
    dr = 1e9
    ref = 1e18
    for it in range(max_iter + 1):
        joint_poses(parent, placement, axis, prismatic, world_T_base, q, poses)
        _mul(poses[tcp_joint], joint_T_tcp, tcp)
        for k in range(3):
            err[k] = target[k, 3] - tcp[k, 3]
        dp = np.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2)
        dr = _rotation_error(target, tcp, r, err)
        if dp < ptol and dr < rtol:
            return dp, dr
        if it == max_iter:
            break
        if stall_window > 0 and it % stall_window == 0:
            e = dp + wrot * dr
            if e > stall_ratio * ref:
                break
            ref = e
        _tcp_jacobian(poses, axis, prismatic, tcp, wrot, jac)
        for k in range(3, 6):
            err[k] *= wrot
        _damped_normal(jac, 6, damping, a)
        if not _solve_spd(a, err, low, y, 6):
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


@numba.njit(cache=True, nogil=True)   # other threads (a servo loop) run meanwhile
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


@numba.njit(cache=True, nogil=True)   # other threads (a servo loop) run meanwhile
def _position_ik(parent, placement, axis, prismatic, lower, upper, tcp_joint, joint_T_tcp, world_T_base, target,
                 seed, q_ref, max_iter, damping, max_step, ptol, null_gain, max_move, q):
    """Position-only damped least squares from ``seed`` towards ``target`` (3,), into q (n,).

    dq = J⁺ e + k (I − J⁺ J)(q_ref − q), J⁺ = Jᵀ (J Jᵀ + λ²I)⁻¹ on the 3 position rows; each step at most
    ``max_step`` per joint, within the limits; stops once converged or ``max_move`` (joint-space
    distance) from the seed, and the result is cut back to ``max_move`` if it went further."""
    n = len(parent)
    poses = np.empty((n, 4, 4))
    tcp = np.empty((4, 4))
    jac = np.empty((6, n))
    a = np.empty((3, 3))
    low = np.zeros((3, 3))
    rhs = np.empty(3)
    y1 = np.empty(3)
    y2 = np.empty(3)
    err = np.empty(3)
    dq = np.empty(n)
    rv = np.empty(n)
    for k in range(n):
        q[k] = seed[k]
    for _ in range(max_iter):
        joint_poses(parent, placement, axis, prismatic, world_T_base, q, poses)
        _mul(poses[tcp_joint], joint_T_tcp, tcp)
        for k in range(3):
            err[k] = target[k] - tcp[k, 3]
        if np.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2) <= ptol:
            break
        _tcp_jacobian(poses, axis, prismatic, tcp, 1.0, jac)
        _damped_normal(jac, 3, damping, a)
        for k in range(n):
            rv[k] = q_ref[k] - q[k]
        for i in range(3):
            s = 0.0
            for k in range(n):
                s += jac[i, k] * rv[k]
            rhs[i] = s
        if not (_solve_spd(a, err, low, y1, 3) and _solve_spd(a, rhs, low, y2, 3)):
            y1[:] = np.linalg.solve(a, err)
            y2[:] = np.linalg.solve(a, rhs)
        big = 0.0
        for k in range(n):
            s1 = jac[0, k] * y1[0] + jac[1, k] * y1[1] + jac[2, k] * y1[2]
            s2 = jac[0, k] * y2[0] + jac[1, k] * y2[1] + jac[2, k] * y2[2]
            dq[k] = s1 + null_gain * (rv[k] - s2)
            if abs(dq[k]) > big:
                big = abs(dq[k])
        scale = max_step / big if big > max_step else 1.0
        moved = 0.0
        for k in range(n):
            q[k] = min(upper[k], max(lower[k], q[k] + scale * dq[k]))
            moved += (q[k] - seed[k]) ** 2
        if np.sqrt(moved) >= max_move:
            break
    dist = 0.0
    for k in range(n):
        dist += (q[k] - seed[k]) ** 2
    dist = np.sqrt(dist)
    if dist > max_move:
        for k in range(n):
            q[k] = seed[k] + (q[k] - seed[k]) * (max_move / dist)


@numba.njit(cache=True)
def _jacobian_and_error(parent, placement, axis, prismatic, tcp_joint, joint_T_tcp, world_T_base, q, target,
                        jac, err):
    n = len(parent)
    poses = np.empty((n, 4, 4))
    tcp = np.empty((4, 4))
    r = np.empty((3, 3))
    joint_poses(parent, placement, axis, prismatic, world_T_base, q, poses)
    _mul(poses[tcp_joint], joint_T_tcp, tcp)
    for k in range(3):
        err[k] = target[k, 3] - tcp[k, 3]
    _rotation_error(target, tcp, r, err)
    _tcp_jacobian(poses, axis, prismatic, tcp, 1.0, jac)


# ---------------------------------------------------------------------------------------------------------
# Python API


def _kernel_args(chain: Chain) -> tuple:
    return (chain.parent, chain.placement, chain.axis, chain.prismatic, chain.lower, chain.upper, chain.tcp_joint,
            chain.joint_T_tcp)


def ik_batch(chain: Chain, world_T_targets: np.ndarray, seeds: np.ndarray, world_T_bases: np.ndarray | None = None,
             config: IkConfig | None = None) -> IkBatchResult:
    """Solve P target poses (P, 4, 4) from S seeds each ((P, S, n) or (S, n) shared), mounts (P, 4, 4)."""
    cfg = config if config is not None else IkConfig()
    targets = kernel_array(np.asarray(world_T_targets, float).reshape(-1, 4, 4))
    p = len(targets)
    seeds = np.asarray(seeds, float)
    if seeds.ndim == 2:
        seeds = np.broadcast_to(seeds, (p, *seeds.shape))
    if seeds.ndim != 3 or seeds.shape[0] != p or seeds.shape[2] != chain.nq:
        raise ValueError(f"ik_batch: seeds need shape ({p}, S, {chain.nq}) or (S, {chain.nq}), got {seeds.shape}")
    seeds = kernel_array(seeds)
    mounts = mounts_of(world_T_bases, p)
    q = np.empty_like(seeds)
    pe = np.empty(seeds.shape[:2])
    re = np.empty(seeds.shape[:2])
    _ik_batch(*_kernel_args(chain), mounts, targets, seeds, cfg.max_iterations, cfg.damping, cfg.max_step,
              cfg.position_tolerance, cfg.rotation_tolerance, cfg.orientation_weight, cfg.stall_window,
              cfg.stall_ratio, q, pe, re)
    ok = (pe < cfg.position_tolerance) & (re < cfg.rotation_tolerance)
    return IkBatchResult(q, ok, pe, re)


def solve_ik(chain: Chain, world_T_tcp: np.ndarray, world_T_base: np.ndarray, rng: np.random.Generator,
             n_seeds: int, config: IkConfig | None = None, seeds: np.ndarray | None = None,
             distinct: float = 0.05) -> IkResult:
    """Distinct joint vectors reaching one pose ``world_T_tcp`` with the arm mounted at ``world_T_base``.

    ``seeds`` (S, n), if given, are tried first (e.g. the start configuration, so the nearest solution is
    likely found); then ``n_seeds`` uniform random seeds within the joint limits from ``rng``. Two
    solutions whose joints all differ by less than ``distinct`` (rad or m) count as one.
    """
    given = np.empty((0, chain.nq)) if seeds is None else np.atleast_2d(np.asarray(seeds, float))
    all_seeds = np.vstack((given, rng.uniform(chain.lower, chain.upper, size=(n_seeds, chain.nq))))
    res = ik_batch(chain, np.asarray(world_T_tcp, float)[None], all_seeds[None], np.asarray(world_T_base)[None],
                   config)
    sols: list[np.ndarray] = []
    for q in res.q[0][res.converged[0]]:
        if all(np.max(np.abs(q - s)) >= distinct for s in sols):
            sols.append(q)
    out = np.array(sols).reshape(-1, chain.nq)
    out.flags.writeable = False
    best = int(np.argmin(res.position_error[0] + res.rotation_error[0]))
    return IkResult(out, len(all_seeds), float(res.position_error[0, best]), float(res.rotation_error[0, best]))


def position_ik_towards(chain: Chain, seed: np.ndarray, target: np.ndarray, q_ref: np.ndarray, *, iterations: int,
                        tolerance_m: float, null_space_gain: float, max_move: float,
                        config: IkConfig | None = None) -> np.ndarray:
    """Position-only IK from ``seed`` towards the TCP position ``target`` (3,) in the base frame.

    The planners' IK projection of a workspace point: within the joint limits, at most ``max_move``
    (joint-space distance) from the seed, so the result lies on the way to the target when it is far.
    The arm's redundancy (null space of the position Jacobian) is pulled towards ``q_ref`` with
    ``null_space_gain``, so that configurations near the goal's TCP also resemble the goal configuration.
    ``iterations`` and ``tolerance_m`` are the caller's budget; damping and step come from ``config``.
    """
    cfg = config if config is not None else IkConfig()
    seed = kernel_array(seed)
    q = np.empty_like(seed)
    _position_ik(*_kernel_args(chain), _IDENTITY, kernel_array(target), seed,
                 kernel_array(q_ref), int(iterations), cfg.damping, cfg.max_step,
                 float(tolerance_m), float(null_space_gain), float(max_move), q)
    return q


_IDENTITY = np.eye(4)


def tcp_jacobian(chain: Chain, q: np.ndarray, world_T_base: np.ndarray | None = None) -> np.ndarray:
    """(6, n) geometric Jacobian [linear; angular] of the tcp in the world frame, at the tcp origin (the
    solvers' own; pinocchio's ``LOCAL_WORLD_ALIGNED`` frame Jacobian of the mounted arm)."""
    jac = np.empty((6, chain.nq))
    _jacobian_and_error(chain.parent, chain.placement, chain.axis, chain.prismatic, chain.tcp_joint,
                        chain.joint_T_tcp, mounts_of(world_T_base, 1)[0], kernel_array(q),
                        _IDENTITY, jac, np.empty(6))
    return jac


def ik_error(chain: Chain, q: np.ndarray, world_T_target: np.ndarray,
                   world_T_base: np.ndarray | None = None) -> np.ndarray:
    """(6,) the solvers' error of configuration q: [target − tcp position; axis-angle of R_target · R_tcpᵀ]."""
    err = np.empty(6)
    _jacobian_and_error(chain.parent, chain.placement, chain.axis, chain.prismatic, chain.tcp_joint,
                        chain.joint_T_tcp, mounts_of(world_T_base, 1)[0], kernel_array(q),
                        kernel_array(world_T_target), np.empty((6, chain.nq)), err)
    return err
