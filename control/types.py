"""Messages at the control boundary: timed trajectories, controller goals, feedback, results, joint states,
and the safety traffic: commander heartbeats, the e-stop, controller health."""
from __future__ import annotations

import re
from dataclasses import dataclass
from enum import Enum

import numpy as np

from harvest.core.header import Header, InvalidMessage, check_array, check_finite_scalar, check_type

__all__ = ["JointTrajectory", "JointState", "ControllerGoal", "ControllerFeedback", "ControllerResult",
           "ControllerStatus", "ControllerCancel", "Heartbeat", "EStop", "ControllerMode", "ControllerHealth",
           "check_commander"]

#: A commander is named in key expressions (its liveliness token): a plain name.
_COMMANDER_RE = re.compile(r"[A-Za-z0-9_\-]{1,64}")


def check_commander(owner, field: str = "commander") -> str:
    """The commander id of ``owner.field``: 1–64 letters, digits, '_' or '-' (InvalidMessage otherwise)."""
    value = getattr(owner, field)
    if not isinstance(value, str) or not _COMMANDER_RE.fullmatch(value):
        raise InvalidMessage(type(owner).__name__, field, f"must be 1-64 letters, digits, '_' or '-', got {value!r}")
    return value


#: Joint-name tuples already validated, each kept as one canonical tuple: a controller sends the same names
#: in every state, result and trajectory, so a received message is checked by one dict lookup (hashing and
#: comparing its strings) instead of building two sets, and shares the canonical tuple's strings.
_VALID_NAMES: dict[tuple, tuple[str, ...]] = {}
_VALID_NAMES_MAX = 256   # distinct joint sets remembered (a robot has a handful)


def _check_names(owner, field="joint_names") -> tuple[str, ...]:
    names = tuple(getattr(owner, field))
    try:
        known = _VALID_NAMES.get(names)
    except TypeError:        # an unhashable item: not a string, refused below
        known = None
    if known is not None:    # equal to validated names: the message holds those (real str, whatever was given)
        object.__setattr__(owner, field, known)
        return known
    if not names or set(map(type, names)) != {str} or "" in names:   # C-speed: names ride on every state
        raise InvalidMessage(type(owner).__name__, field, "must be a non-empty tuple of non-empty strings")
    if len(set(names)) != len(names):
        raise InvalidMessage(type(owner).__name__, field, f"duplicate names in {names}")
    if len(_VALID_NAMES) < _VALID_NAMES_MAX:
        _VALID_NAMES[names] = names
    object.__setattr__(owner, field, names)
    return names


@dataclass(frozen=True, slots=True)
class JointTrajectory:
    """Positions, velocities and accelerations at strictly increasing times from the trajectory start."""

    header: Header
    joint_names: tuple[str, ...]
    times: np.ndarray   # (K,) float64 s, times[0] == 0
    q: np.ndarray       # (K, n) float64 rad or m
    qd: np.ndarray      # (K, n) float64 rad/s or m/s
    qdd: np.ndarray     # (K, n) float64 rad/s² or m/s²

    def __post_init__(self):
        check_type(self, "header", Header)
        n = len(_check_names(self))
        t = check_array(self, "times", np.float64, (None,))
        if len(t) < 2:
            raise InvalidMessage("JointTrajectory", "times", f"needs at least 2 samples, got {len(t)}")
        if t[0] != 0.0:
            raise InvalidMessage("JointTrajectory", "times", f"must start at 0, got {t[0]}")
        if np.any(np.diff(t) <= 0):
            raise InvalidMessage("JointTrajectory", "times", "must be strictly increasing")
        for f in ("q", "qd", "qdd"):
            check_array(self, f, np.float64, (len(t), n))

    @property
    def duration_s(self) -> float:
        return float(self.times[-1])


@dataclass(frozen=True, slots=True)
class JointState:
    """Measured joint positions and velocities."""

    header: Header
    joint_names: tuple[str, ...]
    position: np.ndarray  # (n,) float64
    velocity: np.ndarray  # (n,) float64

    def __post_init__(self):
        check_type(self, "header", Header)
        n = len(_check_names(self))
        check_array(self, "position", np.float64, (n,))
        check_array(self, "velocity", np.float64, (n,))


@dataclass(frozen=True, slots=True)
class ControllerGoal:
    """Execute ``trajectory`` for ``commander``; ``goal_id`` ties feedback, result and cancel requests to it.

    The commander must hold the controller's lease (its liveliness token and heartbeat alive) for as long
    as the goal runs; ids should be unguessable (the client draws 64 random bits).
    """

    header: Header
    goal_id: str
    commander: str
    trajectory: JointTrajectory

    def __post_init__(self):
        check_type(self, "header", Header)
        if not isinstance(self.goal_id, str) or not self.goal_id:
            raise InvalidMessage("ControllerGoal", "goal_id", "must be a non-empty string")
        check_commander(self)
        check_type(self, "trajectory", JointTrajectory)


@dataclass(frozen=True, slots=True)
class ControllerFeedback:
    header: Header
    goal_id: str
    state: JointState
    progress: float  # 0..1 of the trajectory duration
    overruns: int    # servo cycles that missed their deadline since the goal began

    def __post_init__(self):
        check_type(self, "header", Header)
        check_type(self, "state", JointState)
        p = check_finite_scalar(self, "progress")
        if not 0.0 <= p <= 1.0:
            raise InvalidMessage("ControllerFeedback", "progress", f"must be in [0, 1], got {p}")
        if isinstance(self.overruns, bool) or not isinstance(self.overruns, int) or self.overruns < 0:
            raise InvalidMessage("ControllerFeedback", "overruns", f"must be an integer >= 0, got {self.overruns!r}")


class ControllerStatus(Enum):
    ACCEPTED = "accepted"
    SUCCEEDED = "succeeded"
    REJECTED = "rejected"      # goal refused before motion (limits, names, busy)
    ABORTED = "aborted"        # a fault during motion (tracking error, e-stop)
    CANCELLED = "cancelled"


@dataclass(frozen=True, slots=True)
class ControllerResult:
    header: Header
    goal_id: str
    status: ControllerStatus
    final_state: JointState
    reason: str

    def __post_init__(self):
        check_type(self, "header", Header)
        check_type(self, "status", ControllerStatus)
        check_type(self, "final_state", JointState)
        check_type(self, "reason", str)


@dataclass(frozen=True, slots=True)
class ControllerCancel:
    """Request from ``commander`` to stop its goal ``goal_id`` (a controlled stop, then hold)."""

    header: Header
    goal_id: str
    commander: str

    def __post_init__(self):
        check_type(self, "header", Header)
        if not isinstance(self.goal_id, str) or not self.goal_id:
            raise InvalidMessage("ControllerCancel", "goal_id", "must be a non-empty string")
        check_commander(self)


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """A commander's sign of life, sent every few tens of milliseconds while it holds a lease."""

    header: Header
    commander: str
    sequence: int

    def __post_init__(self):
        check_type(self, "header", Header)
        check_commander(self)
        if isinstance(self.sequence, bool) or not isinstance(self.sequence, int) or self.sequence < 0:
            raise InvalidMessage("Heartbeat", "sequence", f"must be an integer >= 0, got {self.sequence!r}")


@dataclass(frozen=True, slots=True)
class EStop:
    """Emergency stop of every controller of a robot (``engage``), latched until a message with
    ``engage=False`` resets it. ``source`` says who, ``reason`` why."""

    header: Header
    source: str
    engage: bool
    reason: str

    def __post_init__(self):
        check_type(self, "header", Header)
        if not isinstance(self.source, str) or not self.source:
            raise InvalidMessage("EStop", "source", "must be a non-empty string")
        check_type(self, "engage", bool)
        check_type(self, "reason", str)


class ControllerMode(Enum):
    IDLE = "idle"              # holding position, no goal
    EXECUTING = "executing"    # tracking a goal
    STOPPING = "stopping"      # the controlled stop in progress
    ESTOPPED = "estopped"      # stopped by the e-stop and latched until reset


@dataclass(frozen=True, slots=True)
class ControllerHealth:
    """What a controller is doing and why: its mode, who holds its lease, the e-stop latch, and how well
    its servo loop keeps time (cycles run, deadlines missed, the slowest cycle)."""

    header: Header
    controller: str
    mode: ControllerMode
    lease_holder: str          # "" when nobody holds it
    estop: str                 # "" when not engaged, else who engaged it and why
    cycles: int
    overruns: int
    worst_cycle_ms: float
    last_refusal: str          # the latest goal or cancel it refused, and why ("" when none)

    def __post_init__(self):
        check_type(self, "header", Header)
        check_type(self, "controller", str)
        check_type(self, "last_refusal", str)
        check_type(self, "mode", ControllerMode)
        check_type(self, "lease_holder", str)
        check_type(self, "estop", str)
        for f in ("cycles", "overruns"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise InvalidMessage("ControllerHealth", f, f"must be an integer >= 0, got {v!r}")
        check_finite_scalar(self, "worst_cycle_ms", minimum=0.0)
