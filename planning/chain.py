"""Batched kinematics of a serial arm, compiled with numba: the arm as flat arrays, joint poses and FK.

The planners' inner loops (collision checking of thousands of configurations, the goal search of Bac 2015
§2.3.2 over 13 or 36 azimuths × 8 robot positions) need kinematics of many configurations at once; one
pinocchio call per configuration costs ~1 µs of Python overhead each. :class:`Chain` flattens any
pinocchio model made of 1-DOF joints (revolute or prismatic, aligned or not) into arrays, and the
``@njit`` kernels below evaluate it; inverse kinematics on the same arrays is :mod:`harvest.planning.ik`.
``tests/test_planning_ik.py`` and ``tests/test_planning_fast_collision.py`` check them against pinocchio
and an independent DH chain.

Frames: every pose returned is in the *world* frame for a given mount ``world_T_base`` (4, 4) per
configuration, so that one batch may mix rail positions.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numba
import numpy as np
import pinocchio as pin

__all__ = ["Chain", "UnsupportedJoint", "chain_of", "fk_batch", "joint_poses", "mounts_of", "kernel_array"]

log = logging.getLogger(__name__)


def kernel_array(x, dtype=np.float64) -> np.ndarray:
    """``x`` as a C-contiguous, writeable array of ``dtype`` (copied only when it is not one). numba compiles
    one specialisation per array type, and a read-only array (every message's) is another type: without
    this, a kernel warmed up on writeable arrays compiles again, for seconds, on the first read-only one."""
    if type(x) is np.ndarray and x.dtype == dtype:      # the common case, without np.require's ~5 µs
        f = x.flags
        if f.c_contiguous and f.writeable and f.aligned:
            return x
    return np.require(x, dtype, ["C_CONTIGUOUS", "WRITEABLE", "ALIGNED"])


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
    """Flatten an :class:`~harvest.planning.arm_model.ArmModel` (any robot) into a :class:`Chain`."""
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
    return Chain(parent, placement, axis, prismatic, kernel_array(arm.lower), kernel_array(arm.upper),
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


@numba.njit(cache=True, nogil=True)   # other threads (a servo loop) run meanwhile
def _fk_batch(parent, placement, axis, prismatic, world_T_bases, qs, tcp_joint, joint_T_tcp, out):
    poses = np.empty((len(parent), 4, 4))
    for m in range(qs.shape[0]):
        joint_poses(parent, placement, axis, prismatic, world_T_bases[m], qs[m], poses)
        _mul(poses[tcp_joint], joint_T_tcp, out[m])


def fk_batch(chain: Chain, qs: np.ndarray, world_T_bases: np.ndarray | None = None) -> np.ndarray:
    """world_T_tcp (M, 4, 4) of configurations ``qs`` (M, n); mounts (M, 4, 4) or (4, 4), default identity."""
    qs = kernel_array(np.atleast_2d(qs))
    if qs.shape[1] != chain.nq:
        raise ValueError(f"fk_batch: configurations need {chain.nq} joints, got {qs.shape[1]}")
    mounts = mounts_of(world_T_bases, len(qs))
    out = np.empty((len(qs), 4, 4))
    _fk_batch(chain.parent, chain.placement, chain.axis, chain.prismatic, mounts, qs, chain.tcp_joint,
              chain.joint_T_tcp, out)
    return out


def mounts_of(world_T_bases: np.ndarray | None, m: int) -> np.ndarray:
    if world_T_bases is None:
        return np.broadcast_to(np.eye(4), (m, 4, 4)).copy()
    w = np.asarray(world_T_bases, dtype=float)
    if w.shape == (4, 4):
        return np.broadcast_to(w, (m, 4, 4)).copy()
    if w.shape != (m, 4, 4):
        raise ValueError(f"world_T_bases: need (4, 4) or ({m}, 4, 4), got {w.shape}")
    return kernel_array(w)
