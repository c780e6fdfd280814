"""The one controlled stop: decelerate along the current path, within the acceleration limits, to standstill.

Industrial practice calls it a category-1, path-accurate stop. Here it is a time scaling of the running
trajectory q(τ): the trajectory's own clock τ advances at a rate r (1 while tracking) and a stop brings r
to 0, so the setpoint stays on the geometric path that was checked for collisions, with velocity
q̇ = qd(τ)·r. The stop works on the setpoint stream the drive receives: each period it takes the smallest
next rate r₁ ∈ [0, r₀] for which every joint's setpoint velocity changes by at most a_j·dt over the period
(found by bisection; the undisturbed trajectory, r₁ = r₀, always qualifies because it is within the
limits), so the commanded accelerations never exceed the limits, and r falls as fast as they allow.

Jerk is not limited (the path-parameterisation library, toppra, has no jerk constraint). The worst case
over a trajectory is computed before it is accepted (:func:`stop_bound`): the stop from every sample is
simulated, vectorised, and the longest time and joint travel are the goal's documented bound; a
controller refuses goals it could not stop within its cap.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest.control.types import JointTrajectory

__all__ = ["PathStop", "StopBound", "sample", "next_rate", "stop_bound"]

#: Bisection steps for the next rate (2⁻¹⁴ of the rate: far below what a servo resolves).
_BISECTIONS = 14


def sample(tr: JointTrajectory, tau: np.ndarray, field: np.ndarray) -> np.ndarray:
    """``field`` (K, n) of the trajectory (its q, qd or qdd) linearly interpolated at times ``tau`` (M,): (M, n)."""
    t = tr.times
    k = np.clip(np.searchsorted(t, tau, side="right") - 1, 0, len(t) - 2)
    w = np.clip((tau - t[k]) / (t[k + 1] - t[k]), 0.0, 1.0)[:, None]
    return field[k] * (1.0 - w) + field[k + 1] * w


def next_rate(tr: JointTrajectory, tau: np.ndarray, rate: np.ndarray, v0: np.ndarray, amax: np.ndarray,
              dt: float) -> np.ndarray:
    """The smallest next rate r₁ ∈ [0, r₀] (M,) with |qd(τ₁)·r₁ − v₀| ≤ a·dt on every joint, where
    τ₁ = τ + ½(r₀ + r₁)·dt and v₀ (M, n) is the setpoint velocity just sent."""
    limit = amax[None, :] * dt * (1.0 + 1e-9)

    def feasible(r1: np.ndarray) -> np.ndarray:
        tau1 = np.minimum(tau + 0.5 * (rate + r1) * dt, tr.duration_s)
        return np.all(np.abs(sample(tr, tau1, tr.qd) * r1[:, None] - v0) <= limit, axis=1)

    lo, hi = np.zeros_like(rate), rate.copy()
    done = feasible(lo)
    hi[done] = 0.0
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        ok = feasible(mid)
        hi = np.where(ok, mid, hi)
        lo = np.where(ok, lo, mid)
    return hi


@dataclass
class PathStop:
    """A stop in progress on trajectory ``trajectory`` from its time ``tau`` at rate ``rate``."""

    trajectory: JointTrajectory
    tau: float
    rate: float
    amax: np.ndarray

    def __post_init__(self):
        tau = np.array([self.tau])
        self._v = sample(self.trajectory, tau, self.trajectory.qd)[0] * self.rate   # the last setpoint's velocity

    @property
    def done(self) -> bool:
        return self.rate <= 0.0

    def step(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance one control period; the (position, velocity) setpoint."""
        tr = self.trajectory
        if self.rate > 0.0 and self.tau < tr.duration_s:
            r1 = float(next_rate(tr, np.array([self.tau]), np.array([self.rate]), self._v[None], self.amax, dt)[0])
            self.tau = min(tr.duration_s, self.tau + 0.5 * (self.rate + r1) * dt)
            self.rate = r1
        else:
            self.rate = 0.0
        tau = np.array([self.tau])
        self._v = sample(tr, tau, tr.qd)[0] * self.rate
        return sample(tr, tau, tr.q)[0], self._v


@dataclass(frozen=True, slots=True)
class StopBound:
    """Worst case over a trajectory of a controlled stop begun at any of its samples."""

    time_s: float          # longest time to standstill
    travel: float          # largest joint travel during a stop (rad or m)


def stop_bound(tr: JointTrajectory, amax: np.ndarray, dt: float = 0.01, max_steps: int = 100_000) -> StopBound:
    """Simulate the stop from every sample at once (the same steps as :class:`PathStop`)."""
    amax = np.asarray(amax, float)
    tau = tr.times.copy()
    rate = np.ones(len(tau))
    v = tr.qd.copy()
    start = tr.q.copy()
    steps = np.zeros(len(tau), np.int64)
    travel = np.zeros(len(tau))
    for _ in range(max_steps):
        active = (rate > 0.0) & (tau < tr.duration_s)
        if not active.any():
            break
        idx = np.flatnonzero(active)
        r1 = next_rate(tr, tau[idx], rate[idx], v[idx], amax, dt)
        tau[idx] = np.minimum(tr.duration_s, tau[idx] + 0.5 * (rate[idx] + r1) * dt)
        rate[idx] = r1
        v[idx] = sample(tr, tau[idx], tr.qd) * r1[:, None]
        steps[idx] += 1
        travel[idx] = np.max(np.abs(sample(tr, tau[idx], tr.q) - start[idx]), axis=1)
    return StopBound(float(steps.max() * dt), float(travel.max()))
