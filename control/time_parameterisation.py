"""Time-parameterise a joint path within velocity and acceleration limits.

Two methods:

* ``toppra`` (the default): time-optimal path parameterisation by reachability analysis (Pham & Pham
  2018, the ``toppra`` library) along a cubic spline through the waypoints, so the arm flows through
  them instead of stopping at each. The straight segments are first resampled every
  ``waypoint_spacing`` (rad or m) so that the spline hugs them and rounds only the corners; the spline
  still leaves the checked segments by a little, so the caller checks the timed path for collisions
  again (the pipeline does, densely, with FCL) and falls back to ``trapezoid`` when it collides.
* ``trapezoid``: each straight segment exactly, with a trapezoidal velocity profile of the path parameter
  s ∈ [0, 1], stopping at every waypoint. The profile's limits are the tightest over joints:
  ṡ ≤ min_j v_j/|Δq_j|, s̈ ≤ min_j a_j/|Δq_j|, so every joint stays within its own limits.

Neither limits jerk (toppra has no jerk constraint).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

import numpy as np

from harvest.control.types import JointTrajectory
from harvest.core.header import Header

__all__ = ["TrajectoryError", "TimeParameterisationConfig", "time_parameterise", "time_parameterise_checked",
           "METHODS", "SPLINE_SPACINGS"]

METHODS = ("toppra", "trapezoid")
#: Waypoint spacings (rad or m) tried for the spline, the widest corner rounding first.
SPLINE_SPACINGS: tuple[float, ...] = (0.4, 0.2, 0.1)
#: toppra's grid: points per resampled waypoint, within [200, MAX_GRIDPOINTS] (finer: closer to optimal
#: and fewer overshoots between gridpoints, slower; 1000 points take ~20 ms).
GRID_PER_WAYPOINT = 10
MAX_GRIDPOINTS = 1000


class TrajectoryError(ValueError):
    """The path or limits cannot be time-parameterised (names the problem)."""


@dataclass(frozen=True, slots=True)
class TimeParameterisationConfig:
    """``limit_margin``: toppra's sampled profile can exceed its constraints by ~0.1 % (seen here), so it is
    given the limits times this. ``waypoint_spacing``: resampling of the straight segments before the spline."""

    method: str = "toppra"          # "toppra" or "trapezoid"
    sample_period_s: float = 0.01   # 100 Hz, the controllers' command rate
    min_segment_s: float = 0.02     # trapezoid: tiny segments still take one command period or two
    waypoint_spacing: float = 0.05  # rad or m
    limit_margin: float = 0.98

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"TimeParameterisationConfig.method: one of {METHODS}, got {self.method!r}")
        for f in ("sample_period_s", "min_segment_s", "waypoint_spacing"):
            if not getattr(self, f) > 0:
                raise ValueError(f"TimeParameterisationConfig.{f}: must be > 0, got {getattr(self, f)}")
        if not 0.5 <= self.limit_margin <= 1.0:
            raise ValueError(f"TimeParameterisationConfig.limit_margin: in [0.5, 1], got {self.limit_margin}")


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
    position_limits: tuple[np.ndarray, np.ndarray] | None = None,
) -> JointTrajectory:
    """A JointTrajectory through every waypoint of ``path`` (K×n), from rest to rest, by ``config.method``.

    With ``position_limits`` (lower, upper), a toppra spline that would leave them (it can overshoot a
    waypoint that lies at a limit) gives way to the trapezoid, which never leaves the waypoints' hull."""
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
    if config.method == "toppra" and len(path) >= 2:
        traj = _toppra(path, joint_names, vmax, amax, header, config)
        if traj is not None and position_limits is not None:
            lower, upper = (np.asarray(x, np.float64) for x in position_limits)
            if np.any(traj.q < lower) or np.any(traj.q > upper):
                traj = None
        if traj is not None:
            return traj
    return _trapezoid_parameterise(path, joint_names, vmax, amax, header, config)


def _resample(path: np.ndarray, spacing: float) -> np.ndarray:
    """The polyline with points added so that no step exceeds ``spacing`` (max over joints)."""
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:]):
        k = max(1, int(np.ceil(np.max(np.abs(b - a)) / spacing)))
        out.append(a + np.linspace(0.0, 1.0, k + 1)[1:, None] * (b - a))
    return np.concatenate(out)


def _toppra(path: np.ndarray, joint_names: tuple[str, ...], vmax: np.ndarray, amax: np.ndarray, header: Header,
            config: TimeParameterisationConfig) -> JointTrajectory | None:
    """The toppra trajectory sampled every ``sample_period_s``; None when toppra finds none."""
    import toppra
    import toppra.algorithm
    import toppra.constraint

    toppra.setup_logging("WARNING")
    way = _resample(path, config.waypoint_spacing)
    ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(way, axis=0), axis=1))])
    geometric = toppra.SplineInterpolator(ss / ss[-1], way)
    v, a = vmax * config.limit_margin, amax * config.limit_margin
    constraints = [toppra.constraint.JointVelocityConstraint(np.stack([-v, v], axis=1)),
                   toppra.constraint.JointAccelerationConstraint(np.stack([-a, a], axis=1))]
    gridpoints = np.linspace(0.0, 1.0, int(np.clip(GRID_PER_WAYPOINT * len(way), 200, MAX_GRIDPOINTS)))
    timed = toppra.algorithm.TOPPRA(constraints, geometric, gridpoints=gridpoints,
                                    parametrizer="ParametrizeConstAccel").compute_trajectory(0.0, 0.0)
    if timed is None or not np.isfinite(timed.duration) or timed.duration <= 0:
        return None
    # toppra holds the constraints at its gridpoints; between them the sampled profile can exceed them a
    # little. Stretch time uniformly by k (velocities scale by 1/k, accelerations by 1/k²) until every
    # sample, and every velocity and acceleration implied by the samples, is within the limits.
    stretch = 1.0
    for _ in range(4):
        duration = float(timed.duration) * stretch
        steps = max(2, int(np.ceil(duration / config.sample_period_s)))
        t = np.linspace(0.0, duration, steps + 1)
        s = t / stretch
        q, qd, qdd = (np.asarray(timed(s, order), np.float64) for order in (0, 1, 2))
        qd, qdd = qd / stretch, qdd / stretch ** 2
        q[0], q[-1] = path[0], path[-1]      # exact start and goal, no spline rounding
        qd[0] = qd[-1] = 0.0
        qdd[0] = qdd[-1] = 0.0
        ratio = _limit_ratio(t, q, qd, qdd, vmax, amax)
        if ratio <= 1.0:
            return JointTrajectory(header, tuple(joint_names), t, q, qd, qdd)
        stretch *= np.sqrt(ratio) * 1.001
    return None


def _limit_ratio(t: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, vmax: np.ndarray,
                 amax: np.ndarray) -> float:
    """The largest of |v|/v_max over qd and the finite-difference velocities, and of |a|/a_max over qdd
    and the second differences (from rest to rest), squared for velocities so that one time stretch
    by sqrt(ratio) fixes both."""
    dt = np.diff(t)
    v = np.diff(q, axis=0) / dt[:, None]
    vr = max(float(np.max(np.abs(qd) / vmax)), float(np.max(np.abs(v) / vmax)))
    rest = np.zeros((1, q.shape[1]))
    vv = np.vstack([rest, v, rest])
    spans = np.concatenate([[dt[0]], 0.5 * (dt[:-1] + dt[1:]), [dt[-1]]])
    a = np.diff(vv, axis=0) / spans[:, None]
    ar = max(float(np.max(np.abs(qdd) / amax)), float(np.max(np.abs(a) / amax)))
    return max(vr ** 2, ar)


def _trapezoid_parameterise(path: np.ndarray, joint_names: tuple[str, ...], vmax: np.ndarray, amax: np.ndarray,
                            header: Header, config: TimeParameterisationConfig) -> JointTrajectory:
    """Each straight segment exactly, at rest at each waypoint (trapezoidal profile of s)."""
    n = len(joint_names)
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
    if len(times) == 1:   # nothing moves: a standstill of one command period or two
        t = np.array([0.0, config.min_segment_s])
        return JointTrajectory(header, tuple(joint_names), t, np.repeat(path[:1], 2, axis=0), np.zeros((2, n)),
                               np.zeros((2, n)))
    q = np.concatenate(qs)
    q[-1] = path[-1]   # exact goal, no rounding drift
    qd = np.concatenate(qds)
    qd[-1] = 0.0
    return JointTrajectory(header, tuple(joint_names), np.concatenate(times), q, qd, np.concatenate(qdds))


def time_parameterise_checked(path: np.ndarray, joint_names: tuple[str, ...], max_velocity: np.ndarray,
                              max_acceleration: np.ndarray, header: Header, path_free: Callable[[np.ndarray], bool],
                              config: TimeParameterisationConfig = TimeParameterisationConfig(),
                              spacings: tuple[float, ...] = SPLINE_SPACINGS,
                              position_limits: tuple[np.ndarray, np.ndarray] | None = None) -> JointTrajectory:
    """The fastest timing whose samples ``path_free`` accepts (e.g. a dense FCL check of the samples):
    the toppra spline with the corners rounded less and less (``spacings``), else the exact straight
    segments (trapezoid), which are also kept whenever they are as fast. With ``config.method ==
    "trapezoid"``, simply the trapezoid."""
    exact = time_parameterise(path, joint_names, max_velocity, max_acceleration, header,
                              dataclasses.replace(config, method="trapezoid"))
    if config.method != "toppra":
        return exact
    for spacing in spacings:
        spline = time_parameterise(path, joint_names, max_velocity, max_acceleration, header,
                                   dataclasses.replace(config, waypoint_spacing=spacing), position_limits)
        if spline.duration_s >= exact.duration_s:
            break        # rounding less only makes it slower
        if path_free(spline.q):
            return spline
    return exact
