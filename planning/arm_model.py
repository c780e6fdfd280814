"""The arm description every robot shares: an immutable pinocchio model with limits, link boxes and
self-collision pairs (:class:`ArmModel`), its per-thread workspace, and forward kinematics.

Robots build it: the CROPS arm from Bac 2015's DH table (:mod:`harvest.planning.crops_arm`), the PPRR
cucumber arm and URDF arms (:mod:`harvest.planning.robots`). Model apart from workspace, as pinocchio
keeps ``Model`` apart from ``Data``: the model is shared, a workspace is one thread's scratch.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

__all__ = ["LinkBox", "ArmModel", "ArmWorkspace", "make_workspace", "fk", "frame_pose", "link_poses",
           "rot_x", "rot_z", "translation", "box_around_segment"]


@dataclass(frozen=True, slots=True)
class LinkBox:
    """A link's bounding box, fixed in its joint frame.

    ``link`` is the 1-based link number (9 = end effector), ``joint_id`` the pinocchio joint it moves
    with, ``size`` the full edge lengths (m) along the box's own x, y, z, ``joint_T_box`` its centre pose.
    """

    name: str
    link: int
    joint_id: int
    size: np.ndarray         # (3,) float64 m
    joint_T_box: np.ndarray  # (4, 4) float64


@dataclass(frozen=True)
class ArmModel:
    """The immutable arm description: pinocchio model, limits, collision boxes and self-collision pairs.

    ``config`` is the builder's config (ArmConfig for CROPS; see :mod:`harvest.planning.robots` for the others).
    """

    config: object
    model: pin.Model
    joint_names: tuple[str, ...]
    lower: np.ndarray                 # (n,) m / rad
    upper: np.ndarray                 # (n,) m / rad
    velocity_limit: np.ndarray        # (n,) m/s / rad/s
    acceleration_limit: np.ndarray    # (n,) m/s² / rad/s²
    prismatic: np.ndarray             # (n,) bool
    link_boxes: tuple[LinkBox, ...]
    self_collision_pairs: tuple[tuple[int, int], ...]   # indices into link_boxes
    tcp_frame_id: int
    ee_frame_id: int
    name: str = "crops"

    @property
    def nq(self) -> int:
        return self.model.nq

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))


class ArmWorkspace:
    """Per-thread scratch space (the pinocchio ``Data``); never share one between threads."""

    __slots__ = ("data",)

    def __init__(self, arm: ArmModel):
        self.data = arm.model.createData()


def make_workspace(arm: ArmModel) -> ArmWorkspace:
    return ArmWorkspace(arm)


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0, 0.0], [0.0, c, -s, 0.0], [0.0, s, c, 0.0], [0.0, 0.0, 0.0, 1.0]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def translation(x: float, y: float, z: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def box_around_segment(p0: np.ndarray, p1: np.ndarray, cross: float) -> tuple[np.ndarray, np.ndarray]:
    """(size (3,), T (4,4)) of a box of square cross-section around segment p0→p1, its z along the segment.

    The box extends ``cross/2`` past both ends (joint housings); a zero-length segment gives a cube.
    """
    v = p1 - p0
    length = float(np.linalg.norm(v))
    t = np.eye(4)
    t[:3, 3] = 0.5 * (p0 + p1)
    if length > 1e-9:
        z = v / length
        helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        t[:3, :3] = np.column_stack((x, np.cross(z, x), z))
    return np.array([cross, cross, length + cross]), t


def _check_q(arm: ArmModel, q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape != (arm.model.nq,):
        raise ValueError(f"q must have shape ({arm.model.nq},), got {q.shape}")
    return q


def fk(arm: ArmModel, ws: ArmWorkspace, q: np.ndarray) -> np.ndarray:
    """base_T_tcp (4, 4) at joint vector ``q`` (9,)."""
    return frame_pose(arm, ws, q, arm.tcp_frame_id)


def frame_pose(arm: ArmModel, ws: ArmWorkspace, q: np.ndarray, frame_id: int) -> np.ndarray:
    """base_T_frame (4, 4) for any pinocchio frame id of the model."""
    q = _check_q(arm, q)
    pin.forwardKinematics(arm.model, ws.data, q)
    return pin.updateFramePlacement(arm.model, ws.data, frame_id).homogeneous


def link_poses(arm: ArmModel, ws: ArmWorkspace, q: np.ndarray) -> np.ndarray:
    """base_T_box (L, 4, 4): the centre pose of every link box (``arm.link_boxes`` order) at ``q``."""
    q = _check_q(arm, q)
    pin.forwardKinematics(arm.model, ws.data, q)
    omi = ws.data.oMi
    return np.stack([omi[b.joint_id].homogeneous @ b.joint_T_box for b in arm.link_boxes])
