"""Single-configuration kinematics on the pinocchio model: the tool Jacobian, the TCP position and the
error between two poses. The batched kernels (:mod:`harvest.planning.chain`, :mod:`harvest.planning.ik`)
are checked against these."""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from harvest.planning.arm_model import ArmModel, ArmWorkspace, fk

__all__ = ["jacobian", "fk_tcp_position", "pose_error"]


def jacobian(arm: ArmModel, ws: ArmWorkspace, q: np.ndarray, frame_id: int | None = None,
             reference: pin.ReferenceFrame = pin.LOCAL_WORLD_ALIGNED) -> np.ndarray:
    """(6, n) frame Jacobian [linear; angular] of ``frame_id`` (default: tcp), expressed in the base frame
    axes at the frame origin (``LOCAL_WORLD_ALIGNED``) unless ``reference`` says otherwise."""
    fid = arm.tcp_frame_id if frame_id is None else frame_id
    q = np.asarray(q, dtype=float)
    return pin.computeFrameJacobian(arm.model, ws.data, q, fid, reference)


def fk_tcp_position(arm: ArmModel, ws: ArmWorkspace, q: np.ndarray) -> np.ndarray:
    """(3,) TCP position in the base frame."""
    return fk(arm, ws, q)[:3, 3]


def pose_error(current: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """(position error m, rotation angle error rad) between two 4×4 poses."""
    dp = float(np.linalg.norm(current[:3, 3] - target[:3, 3]))
    rel = current[:3, :3].T @ target[:3, :3]
    angle = float(np.arccos(np.clip(0.5 * (np.trace(rel) - 1.0), -1.0, 1.0)))
    return dp, angle
