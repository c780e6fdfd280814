"""Path quality measures: joint-space length, Bac 2015's JAIC (Eq. 5) and the end-effector Cartesian length
of Chen 2023 §3.2."""
from __future__ import annotations

import numpy as np

from harvest.planning.arm_model import ArmModel, fk, make_workspace

__all__ = ["path_length", "jaic", "tcp_path_length"]


def path_length(path: np.ndarray) -> float:
    """Σ‖q_i − q_{i−1}‖₂ over the waypoints of ``path`` (K, n)."""
    path = np.asarray(path, dtype=float)
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


def jaic(path: np.ndarray) -> float:
    """Joint-angle-inverse-change, Bac 2015 Eq. 5: Σ_j |x_1j − x_Vj| / Σ_i Σ_j |x_{i−1,j} − x_ij|.

    1 for a straight joint-space path, smaller for detours; 0 when the path does not move.
    """
    path = np.asarray(path, dtype=float)
    if len(path) < 2:
        return 0.0
    travelled = float(np.abs(np.diff(path, axis=0)).sum())
    if travelled <= 0.0:
        return 0.0
    return float(np.abs(path[-1] - path[0]).sum()) / travelled


def tcp_path_length(arm: ArmModel, path: np.ndarray, resolution: float = 0.02) -> float:
    """End-effector Cartesian path length (m) along the joint path, interpolated (Chen 2023 §3.2 quality)."""
    ws = make_workspace(arm)
    total, last = 0.0, None
    for a, b in zip(path[:-1], path[1:]):
        steps = max(1, int(np.ceil(np.max(np.abs(b - a)) / resolution)))
        for s in np.linspace(0.0, 1.0, steps + 1)[(0 if last is None else 1):]:
            p = fk(arm, ws, a + s * (b - a))[:3, 3]
            if last is not None:
                total += float(np.linalg.norm(p - last))
            last = p
    return total
