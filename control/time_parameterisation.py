"""Time-parameterise a piecewise-linear joint path within velocity and acceleration limits.

Each segment follows its straight line in joint space exactly (so a path checked collision-free stays
so) with a trapezoidal velocity profile of the path parameter s ∈ [0, 1], stopping at each waypoint.
The profile's limits are the tightest over joints: ṡ ≤ min_j v_j/|Δq_j|, s̈ ≤ min_j a_j/|Δq_j|, so
every joint stays within its own limits. Stopping costs time at sharp corners, not safety.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest.control.types import JointTrajectory
from harvest.core.header import Header


class TrajectoryError(ValueError):
    """The path or limits cannot be time-parameterised (names the problem)."""


@dataclass(frozen=True, slots=True)
class TimeParameterisationConfig:
    sample_period_s: float = 0.01   # 100 Hz, the controllers' command rate
    min_segment_s: float = 0.02     # tiny segments still take one command period or two


def _trapezoid(sv: float, sa: float) -> tuple[float, float]:
    """Duration and acceleration time of the minimum-time rest-to-rest profile s: 0 → 1."""
    if sv * sv / sa >= 1.0:   # triangular: never reaches sv
        ta = np.sqrt(1.0 / sa)
        return 2.0 * ta, ta
    ta = sv / sa
    return 1.0 / sv + ta, ta


def _profile(t: np.ndarray, duration: float, ta: float, sa: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """s, ṡ, s̈ at times t of a (possibly triangular) trapezoid of the given duration."""
    vpk = sa * ta
    s = np.empty_like(t)
    sd = np.empty_like(t)
    sdd = np.empty_like(t)
    acc = t < ta
    dec = t > duration - ta
    cru = ~(acc | dec)
    s[acc] = 0.5 * sa * t[acc] ** 2
    sd[acc] = sa * t[acc]
    sdd[acc] = sa
    s[cru] = 0.5 * sa * ta**2 + vpk * (t[cru] - ta)
    sd[cru] = vpk
    sdd[cru] = 0.0
    tr = duration - t[dec]
    s[dec] = 1.0 - 0.5 * sa * tr**2
    sd[dec] = sa * tr
    sdd[dec] = -sa
    return s, sd, sdd


def time_parameterise(
    path: np.ndarray,
    joint_names: tuple[str, ...],
    max_velocity: np.ndarray,
    max_acceleration: np.ndarray,
    header: Header,
    config: TimeParameterisationConfig = TimeParameterisationConfig(),
) -> JointTrajectory:
    """A JointTrajectory through every waypoint of ``path`` (K×n), at rest at each waypoint."""
    path = np.asarray(path, np.float64)
    vmax = np.asarray(max_velocity, np.float64)
    amax = np.asarray(max_acceleration, np.float64)
    n = len(joint_names)
    if path.ndim != 2 or path.shape[1] != n or len(path) < 2:
        raise TrajectoryError(f"path must be (K>=2, {n}), got {path.shape}")
    if not np.all(np.isfinite(path)):
        raise TrajectoryError("path holds non-finite values")
    if vmax.shape != (n,) or amax.shape != (n,) or np.any(vmax <= 0) or np.any(amax <= 0):
        raise TrajectoryError(f"velocity and acceleration limits must be ({n},) and > 0")
    # Drop repeated waypoints: a zero-length segment has no direction.
    keep = np.concatenate([[True], np.any(np.abs(np.diff(path, axis=0)) > 1e-12, axis=1)])
    path = path[keep]
    if len(path) < 2:
        path = np.vstack([path, path])
    times, qs, qds, qdds = [np.zeros(1)], [path[:1]], [np.zeros((1, n))], [np.zeros((1, n))]
    t0 = 0.0
    for a, b in zip(path[:-1], path[1:]):
        delta = b - a
        mag = np.abs(delta)
        moving = mag > 1e-12
        if not moving.any():
            continue
        sv = float(np.min(vmax[moving] / mag[moving]))
        sa = float(np.min(amax[moving] / mag[moving]))
        duration, ta = _trapezoid(sv, sa)
        duration = max(duration, config.min_segment_s)
        if duration > 2 * ta:   # stretched or trapezoidal: recompute the acceleration time for this duration
            ta = min(ta, 0.5 * duration)
        steps = max(2, int(np.ceil(duration / config.sample_period_s)))
        t = np.linspace(0.0, duration, steps + 1)[1:]
        sa_eff = 1.0 / (ta * (duration - ta))   # s(duration) = 1 with this acceleration
        s, sd, sdd = _profile(t, duration, ta, sa_eff)
        times.append(t0 + t)
        qs.append(a[None] + s[:, None] * delta[None])
        qds.append(sd[:, None] * delta[None])
        qdds.append(sdd[:, None] * delta[None])
        t0 += duration
    q = np.concatenate(qs)
    q[-1] = path[-1]   # exact goal, no rounding drift
    qd = np.concatenate(qds)
    qd[-1] = 0.0
    return JointTrajectory(header, tuple(joint_names), np.concatenate(times), q, qd, np.concatenate(qdds))
