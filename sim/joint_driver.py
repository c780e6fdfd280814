"""Simulated joint drivers that behave like servo hardware: latency, lag, saturation, limits, faults.

Each joint is a velocity-saturated position servo: v = clip(v_ff + k_p·(q_set − q), ±v_hw), with the
setpoint reaching the motor ``latency_cycles`` periods late (bus latency), hard stops at the position
limits, and encoder quantisation. Time is simulated; ``real_time_factor`` > 0 paces it against the wall.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from harvest.control.joint_driver import DriverFault


@dataclass(frozen=True, slots=True)
class SimDriverConfig:
    period_s: float = 0.01            # 100 Hz servo cycle
    latency_cycles: int = 2           # command bus latency (20 ms)
    kp_per_s: float = 25.0            # position-loop gain (bandwidth ≈ 4 Hz)
    velocity_headroom: float = 1.3    # hardware saturates at 1.3× the rated velocity limit
    encoder_resolution: float = 1e-5  # rad or m per count
    real_time_factor: float = 0.0     # 0 = as fast as possible; 1 = wall-clock pace


@dataclass(frozen=True, slots=True)
class JointFault:
    """A fault to inject: from ``at_s`` (simulated time) the joint ``joint`` stalls (stops moving)."""

    joint: int
    at_s: float
    kind: str = "stall"   # "stall" (motor stops) or "trip" (driver raises DriverFault)


class SimulatedJointDriver:
    """A group of simulated servos implementing control.joint_driver.JointDriver."""

    def __init__(self, joint_names: tuple[str, ...], lower: np.ndarray, upper: np.ndarray,
                 velocity_limit: np.ndarray, initial: np.ndarray,
                 config: SimDriverConfig = SimDriverConfig(), faults: tuple[JointFault, ...] = ()):
        self.joint_names = tuple(joint_names)
        self.config = config
        self.period_s = config.period_s
        self.lower = np.asarray(lower, float)
        self.upper = np.asarray(upper, float)
        self.v_hw = np.asarray(velocity_limit, float) * config.velocity_headroom
        self._q = np.clip(np.asarray(initial, float).copy(), self.lower, self.upper)
        self._v = np.zeros_like(self._q)
        self._pipe: deque = deque([(self._q.copy(), np.zeros_like(self._q))] * (config.latency_cycles + 1),
                                  maxlen=config.latency_cycles + 1)
        self._t = 0.0
        self._wall0 = time.monotonic()
        self._epoch_ns = time.time_ns()
        self.faults = list(faults)

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        res = self.config.encoder_resolution
        return np.round(self._q / res) * res, self._v.copy()

    def write(self, position: np.ndarray, velocity: np.ndarray) -> None:
        self._pipe.append((np.asarray(position, float).copy(), np.asarray(velocity, float).copy()))

    def now_ns(self) -> int:
        return self._epoch_ns + int(round(self._t * 1e9))

    def wait_cycle(self) -> None:
        c = self.config
        q_set, v_ff = self._pipe[0]   # the command issued latency_cycles ago
        v = np.clip(v_ff + c.kp_per_s * (q_set - self._q), -self.v_hw, self.v_hw)
        for fault in self.faults:
            if self._t >= fault.at_s:
                if fault.kind == "trip":
                    raise DriverFault(f"joint {self.joint_names[fault.joint]} tripped at t={self._t:.2f} s")
                v[fault.joint] = 0.0
        q = self._q + v * c.period_s
        at_stop = (q <= self.lower) | (q >= self.upper)
        self._q = np.clip(q, self.lower, self.upper)
        self._v = np.where(at_stop, 0.0, v)
        self._t += c.period_s
        if c.real_time_factor > 0:
            ahead = self._t / c.real_time_factor - (time.monotonic() - self._wall0)
            if ahead > 0:
                time.sleep(ahead)
