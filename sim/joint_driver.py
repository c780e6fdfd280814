"""Simulated joint drivers that behave like servo hardware: latency, lag, saturation, limits, a watchdog,
injectable faults, and time that passes whether or not anybody commands them.

Each joint is a velocity- and acceleration-saturated position servo integrated every ``physics_step_s``:
v_cmd = clip(v_ref + k_p·(q_ref − q), ±v_hw), |dv/dt| ≤ a_hw. Each setpoint reaches the drive
``latency_s`` after it was written (bus latency) and the drive interpolates from the previous setpoint to
it over one period (cubic Hermite on position and velocity: CiA 402's interpolated position mode), so the
motor runs ``latency_s`` + one period behind the controller. Hard stops at the position limits, encoder
quantisation. ``update(now_s)`` integrates up to ``now_s`` exactly: on the wall clock the simulated arm moves in
real time, and a controller that misses its deadline sees the arm carry on under its last setpoint.
Without a write for ``watchdog_s`` the driver stops itself (decelerating at a_hw) and holds.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from harvest.control.joint_driver import DriverFault

__all__ = ["SimDriverConfig", "JointFault", "SimulatedJointDriver"]


@dataclass(frozen=True, slots=True)
class SimDriverConfig:
    """Servo model. ASSUMPTION throughout (typical of harmonic-drive servo joints), not from the papers."""

    period_s: float = 0.01            # the setpoint period the drive expects (100 Hz)
    physics_step_s: float = 0.002     # integration step of the motor model (500 Hz)
    latency_s: float = 0.02           # command bus latency
    kp_per_s: float = 25.0            # position-loop gain (bandwidth ≈ 4 Hz)
    velocity_headroom: float = 1.3    # hardware saturates at 1.3× the rated velocity limit
    acceleration_headroom: float = 1.5  # and at 1.5× the rated acceleration limit
    encoder_resolution: float = 1e-5  # rad or m per count
    watchdog_s: float = 0.1           # no setpoint for this long: the drive stops itself

    def __post_init__(self):
        for f in ("period_s", "physics_step_s", "kp_per_s", "velocity_headroom", "acceleration_headroom",
                  "encoder_resolution", "watchdog_s"):
            if not getattr(self, f) > 0:
                raise ValueError(f"SimDriverConfig.{f}: must be > 0, got {getattr(self, f)}")
        if self.latency_s < 0:
            raise ValueError(f"SimDriverConfig.latency_s: must be >= 0, got {self.latency_s}")


@dataclass(frozen=True, slots=True)
class JointFault:
    """A fault to inject: ``at_s`` after the driver's first update the joint ``joint`` stalls (stops
    moving) or trips (the driver raises DriverFault)."""

    joint: int
    at_s: float
    kind: str = "stall"   # "stall" or "trip"


class SimulatedJointDriver:
    """A group of simulated servos implementing :class:`harvest.control.joint_driver.JointDriver`."""

    def __init__(self, joint_names: tuple[str, ...], lower: np.ndarray, upper: np.ndarray,
                 velocity_limit: np.ndarray, acceleration_limit: np.ndarray, initial: np.ndarray,
                 config: SimDriverConfig = SimDriverConfig(), faults: tuple[JointFault, ...] = ()):
        self.joint_names = tuple(joint_names)
        self.config = config
        self.period_s = config.period_s
        self.watchdog_s = config.watchdog_s
        self.lower = np.asarray(lower, float)
        self.upper = np.asarray(upper, float)
        self.v_hw = np.asarray(velocity_limit, float) * config.velocity_headroom
        self.a_hw = np.asarray(acceleration_limit, float) * config.acceleration_headroom
        self._q = np.clip(np.asarray(initial, float).copy(), self.lower, self.upper)
        self._v = np.zeros_like(self._q)
        self._t: float | None = None          # physics time (s, the caller's clock); None before the first update
        self._t0 = 0.0
        self._last_write: float | None = None
        self._pending: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self._setpoint = (self._q.copy(), np.zeros_like(self._q))   # the newest setpoint the motor has
        self._previous = self._setpoint                                 # the reference when it arrived
        self._setpoint_t = 0.0                                          # when the newest became effective
        self._mode = "hold"                   # "track" (setpoints), "hold" (position lock), "stop" (quick stop)
        self._hold_at = self._q.copy()
        self.faults = list(faults)
        self.watchdog_trips = 0

    # -- JointDriver ---------------------------------------------------------------------------------
    def read(self) -> tuple[np.ndarray, np.ndarray]:
        res = self.config.encoder_resolution
        return np.round(self._q / res) * res, self._v.copy()

    def write(self, position: np.ndarray, velocity: np.ndarray) -> None:
        t = self._t if self._t is not None else 0.0
        self._pending.append((t, np.asarray(position, float).copy(), np.asarray(velocity, float).copy()))
        self._last_write = t
        self._mode = "track"

    def hold(self) -> None:
        self._mode, self._hold_at = "hold", self._q.copy()

    def stop(self) -> None:
        if self._mode != "stop":
            self._mode = "stop"

    def update(self, now_s: float) -> None:
        c = self.config
        if self._t is None:
            self._t = self._t0 = float(now_s)
            self._last_write = self._t
            return
        while self._t + c.physics_step_s <= now_s + 1e-12:
            self._step(c.physics_step_s)
        if now_s - self._t > 1e-9:
            # The remainder as a short step, so that what is read and written is at ``now_s`` exactly: a
            # controller woken at uneven times would otherwise see its setpoints stamped up to one physics
            # step early, a position jitter the position loop turns into acceleration spikes.
            self._step(now_s - self._t)

    # -- the motor model -----------------------------------------------------------------------------
    def _step(self, dt: float) -> None:
        c = self.config
        t = self._t
        elapsed = t - self._t0
        for fault in self.faults:
            if fault.kind == "trip" and elapsed >= fault.at_s:
                raise DriverFault(f"joint {self.joint_names[fault.joint]} tripped at t={elapsed:.2f} s")
        if self._mode == "track" and self._last_write is not None and t - self._last_write > c.watchdog_s:
            self.watchdog_trips += 1
            self._mode = "stop"                  # the watchdog: no setpoint for too long
        while self._pending and self._pending[0][0] <= t - c.latency_s:
            written, q_set, v_set = self._pending.popleft()
            arrived = written + c.latency_s
            # The interpolation starts from where the drive's reference is when the setpoint arrives, not
            # from the previous setpoint: setpoints written at uneven times (a controller woken late) then
            # leave the reference continuous in position and velocity instead of jumping back.
            self._previous = self._interpolated(arrived)
            self._setpoint, self._setpoint_t = (q_set, v_set), arrived
        if self._mode == "track":
            # Interpolated position mode: over one period after a setpoint arrives, the drive follows the
            # cubic Hermite curve from the previous setpoint to it (position and velocity), as CiA 402
            # drives do; the position loop then only corrects real tracking errors.
            q_ref, v_ref = self._interpolated(t)
            v_cmd = v_ref + c.kp_per_s * (q_ref - self._q)
        elif self._mode == "hold":
            v_cmd = c.kp_per_s * (self._hold_at - self._q)
        else:                                      # quick stop: brake at a_hw, then hold where it stands
            v_cmd = np.zeros_like(self._q)
            if not np.any(np.abs(self._v) > 1e-9):
                self._mode, self._hold_at = "hold", self._q.copy()
        v_cmd = np.clip(v_cmd, -self.v_hw, self.v_hw)
        v = self._v + np.clip(v_cmd - self._v, -self.a_hw * dt, self.a_hw * dt)
        for fault in self.faults:
            if fault.kind == "stall" and elapsed >= fault.at_s:
                v[fault.joint] = 0.0
        q = self._q + v * dt
        at_stop = (q <= self.lower) | (q >= self.upper)
        self._q = np.clip(q, self.lower, self.upper)
        self._v = np.where(at_stop, 0.0, v)
        self._t = t + dt

    def _interpolated(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Hermite interpolation from the reference at the newest setpoint's arrival to that setpoint, over
        one period (so the motor runs one period behind it)."""
        (q0, v0), (q1, v1) = self._previous, self._setpoint
        p = self.config.period_s
        s = min(max((t - self._setpoint_t) / p, 0.0), 1.0)
        if t - self._setpoint_t > p:       # no newer setpoint yet: go on from the newest with its velocity
            return q1 + v1 * (t - self._setpoint_t - p), v1
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
        q = h00 * q0 + h10 * p * v0 + h01 * q1 + h11 * p * v1
        v = (d00 * q0 + d01 * q1) / p + d10 * v0 + d11 * v1
        return q, v

    @property
    def time_s(self) -> float:
        """Simulated time since the first update (s)."""
        return 0.0 if self._t is None else self._t - self._t0

    @property
    def moving(self) -> bool:
        return bool(np.any(np.abs(self._v) > 1e-6))
