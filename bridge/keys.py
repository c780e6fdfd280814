"""Zenoh key expressions (= MCAP channel topics) of every stage boundary, and the one message type of each.

Layout: ``harvest/<robot>/<stage>/<topic>``, e.g. ``harvest/r1/perception/labelled_cloud`` or
``harvest/r1/control/arm/trajectory``. The ``*_TOPIC`` constants are the robot-relative part; the
functions prefix ``harvest/<robot>/``. One message type per topic (:func:`channel_type`), so a subscriber,
the recorder and replay all know what a key carries without looking at the payload.

Controllers (``arm``, ``rail``) take goals on a queryable (``.../goal``; its reply, the acceptance or
rejection, is recorded on ``.../goal/reply``) and report on feedback/result/state/health topics, with
cancel. Robot-wide: ``control/estop`` (every controller listens), ``control/heartbeat`` (commanders'
heartbeats) and ``recordings/status`` (every session recorder's RecorderStatus). Liveliness tokens live under ``harvest/<robot>/alive/{commander,controller}/<name>``.
QoS follows the key: streams (state, feedback, health) drop the oldest; commands (goal, cancel, result,
e-stop, heartbeat) are reliable at the highest priority (:func:`is_stream`, :func:`is_command`).
"""
from __future__ import annotations

import functools
import re
from typing import NamedTuple

from harvest.control.types import (
    ControllerCancel,
    ControllerFeedback,
    ControllerGoal,
    ControllerHealth,
    ControllerResult,
    EStop,
    Heartbeat,
    JointState,
    JointTrajectory,
)
from harvest.core.types import RecorderStatus
from harvest.mapping.types import ObstacleMap
from harvest.perception.types import (
    CameraModel,
    CaptureReply,
    CaptureRequest,
    LabelledCloud,
    RgbdFrame,
    StereoFrame,
)
from harvest.planning.types import GoalConfiguration, HarvestTarget, PlanResult

__all__ = [
    "PREFIX", "DEFAULT_ROBOT", "CONTROLLERS", "UnknownKey", "TopicTypeError", "ControllerKeys", "key",
    "camera_model", "rgbd_frame", "camera_capture", "stereo_frame", "labelled_cloud", "obstacle_map", "target", "goal", "plan",
    "controller", "arm", "rail", "estop", "estop_reset", "heartbeat", "channel_type", "check_type", "parse", "known_keys",
    "recorder_status", "robot_wildcard", "commander_token", "commander_tokens", "controller_token",
]

PREFIX = "harvest"
DEFAULT_ROBOT = "r1"
CONTROLLERS = ("arm", "rail")

# Robot-relative topics. Camera frames come from ``sim`` by default (the embedded synthetic cameras).
CAMERA_MODEL_TOPIC = "camera/camera_model"
RGBD_FRAME_TOPIC = "camera/rgbd_frame"
STEREO_FRAME_TOPIC = "camera/stereo_frame"
CAMERA_CAPTURE_TOPIC = "camera/capture"        # queryable of a triggered camera: CaptureRequest in
CAMERA_CAPTURE_REPLY_TOPIC = "camera/capture/reply"  # where its CaptureReply is recorded
LABELLED_CLOUD_TOPIC = "perception/labelled_cloud"
OBSTACLE_MAP_TOPIC = "mapping/obstacle_map"
TARGET_TOPIC = "planning/target"
GOAL_TOPIC = "planning/goal"
PLAN_TOPIC = "planning/plan"
ESTOP_TOPIC = "control/estop"            # every controller of the robot listens; latched until reset
ESTOP_RESET_TOPIC = "control/estop/reset"  # its own key, so access control can let anyone stop, few reset
HEARTBEAT_TOPIC = "control/heartbeat"    # commanders' heartbeats (each names its commander)
RECORDER_STATUS_TOPIC = "recordings/status"  # every session recorder's RecorderStatus (degraded = not on disk)

# Per controller (``control/<controller>/<name>``).
TRAJECTORY = "trajectory"
CONTROLLER_GOAL = "goal"              # queryable: ControllerGoal in, ControllerResult (ACCEPTED/REJECTED) out
CONTROLLER_GOAL_REPLY = "goal/reply"  # where the queryable's reply is recorded
FEEDBACK = "feedback"
RESULT = "result"
STATE = "state"
CANCEL = "cancel"
HEALTH = "health"

_CONTROLLER_TYPES: dict[str, type] = {
    TRAJECTORY: JointTrajectory,
    CONTROLLER_GOAL: ControllerGoal,
    CONTROLLER_GOAL_REPLY: ControllerResult,
    FEEDBACK: ControllerFeedback,
    RESULT: ControllerResult,
    STATE: JointState,
    CANCEL: ControllerCancel,
    HEALTH: ControllerHealth,
}

TOPIC_TYPES: dict[str, type] = {
    CAMERA_MODEL_TOPIC: CameraModel,
    RGBD_FRAME_TOPIC: RgbdFrame,
    STEREO_FRAME_TOPIC: StereoFrame,
    CAMERA_CAPTURE_TOPIC: CaptureRequest,
    CAMERA_CAPTURE_REPLY_TOPIC: CaptureReply,
    LABELLED_CLOUD_TOPIC: LabelledCloud,
    OBSTACLE_MAP_TOPIC: ObstacleMap,
    TARGET_TOPIC: HarvestTarget,
    GOAL_TOPIC: GoalConfiguration,
    PLAN_TOPIC: PlanResult,
    ESTOP_TOPIC: EStop,
    ESTOP_RESET_TOPIC: EStop,
    HEARTBEAT_TOPIC: Heartbeat,
    RECORDER_STATUS_TOPIC: RecorderStatus,
    **{f"control/{c}/{name}": t for c in CONTROLLERS for name, t in _CONTROLLER_TYPES.items()},
}

_ROBOT_RE = re.compile(r"[A-Za-z0-9_\-]+")


class UnknownKey(KeyError):
    """The key expression is not one of the stack's topics."""

    def __init__(self, key: str, problem: str):
        self.key = key
        self.problem = problem
        super().__init__(key)

    def __str__(self) -> str:
        return f"{self.key}: {self.problem}"


class TopicTypeError(TypeError):
    """A message of the wrong type for a topic (one message type per topic)."""

    def __init__(self, key: str, expected: str, got: str):
        self.key = key
        self.expected = expected
        self.got = got
        super().__init__(f"{key}: carries {expected}, refused a {got}")


def _check_robot(robot: str) -> str:
    if not isinstance(robot, str) or not _ROBOT_RE.fullmatch(robot):
        raise ValueError(f"robot name must match {_ROBOT_RE.pattern} (no '/', wildcards or spaces), got {robot!r}")
    return robot


def key(topic: str, robot: str = DEFAULT_ROBOT) -> str:
    """``harvest/<robot>/<topic>`` for a robot-relative topic such as ``"perception/labelled_cloud"``."""
    if topic not in TOPIC_TYPES:
        raise UnknownKey(topic, f"not a known topic (known: {sorted(TOPIC_TYPES)})")
    return f"{PREFIX}/{_check_robot(robot)}/{topic}"


def camera_model(robot: str = DEFAULT_ROBOT) -> str:
    return key(CAMERA_MODEL_TOPIC, robot)


def rgbd_frame(robot: str = DEFAULT_ROBOT) -> str:
    return key(RGBD_FRAME_TOPIC, robot)


def stereo_frame(robot: str = DEFAULT_ROBOT) -> str:
    return key(STEREO_FRAME_TOPIC, robot)


def camera_capture(robot: str = DEFAULT_ROBOT) -> str:
    return key(CAMERA_CAPTURE_TOPIC, robot)


def labelled_cloud(robot: str = DEFAULT_ROBOT) -> str:
    return key(LABELLED_CLOUD_TOPIC, robot)


def obstacle_map(robot: str = DEFAULT_ROBOT) -> str:
    return key(OBSTACLE_MAP_TOPIC, robot)


def target(robot: str = DEFAULT_ROBOT) -> str:
    return key(TARGET_TOPIC, robot)


def goal(robot: str = DEFAULT_ROBOT) -> str:
    return key(GOAL_TOPIC, robot)


def plan(robot: str = DEFAULT_ROBOT) -> str:
    return key(PLAN_TOPIC, robot)


def estop(robot: str = DEFAULT_ROBOT) -> str:
    return key(ESTOP_TOPIC, robot)


def estop_reset(robot: str = DEFAULT_ROBOT) -> str:
    return key(ESTOP_RESET_TOPIC, robot)


def heartbeat(robot: str = DEFAULT_ROBOT) -> str:
    return key(HEARTBEAT_TOPIC, robot)


def recorder_status(robot: str = DEFAULT_ROBOT) -> str:
    return key(RECORDER_STATUS_TOPIC, robot)


# Liveliness tokens (Zenoh liveliness, not pub/sub): a commander and a controller node each hold one while
# alive; the other side watches it, and sees it vanish when the process dies or its link breaks.
def commander_token(commander: str, robot: str = DEFAULT_ROBOT) -> str:
    return f"{PREFIX}/{_check_robot(robot)}/alive/commander/{_check_robot(commander)}"


def commander_tokens(robot: str = DEFAULT_ROBOT) -> str:
    return f"{PREFIX}/{_check_robot(robot)}/alive/commander/*"


def controller_token(name: str, robot: str = DEFAULT_ROBOT) -> str:
    if name not in CONTROLLERS:
        raise UnknownKey(f"control/{name}", f"unknown controller (known: {CONTROLLERS})")
    return f"{PREFIX}/{_check_robot(robot)}/alive/controller/{name}"


class ControllerKeys(NamedTuple):
    """Every key of one controller (``arm`` or ``rail``)."""

    trajectory: str
    goal: str
    goal_reply: str
    feedback: str
    result: str
    state: str
    cancel: str
    health: str


def controller(name: str, robot: str = DEFAULT_ROBOT) -> ControllerKeys:
    """Keys of controller ``name`` (one of CONTROLLERS) on ``robot``."""
    if name not in CONTROLLERS:
        raise UnknownKey(f"control/{name}", f"unknown controller (known: {CONTROLLERS})")
    return ControllerKeys(*(key(f"control/{name}/{t}", robot) for t in
                            (TRAJECTORY, CONTROLLER_GOAL, CONTROLLER_GOAL_REPLY, FEEDBACK, RESULT, STATE, CANCEL,
                             HEALTH)))


def arm(robot: str = DEFAULT_ROBOT) -> ControllerKeys:
    return controller("arm", robot)


def rail(robot: str = DEFAULT_ROBOT) -> ControllerKeys:
    return controller("rail", robot)


def parse(key_expr: str) -> tuple[str, str]:
    """(robot, robot-relative topic) of a concrete stack key; raises UnknownKey otherwise."""
    if not isinstance(key_expr, str):
        raise UnknownKey(str(key_expr), f"not of the form {PREFIX}/<robot>/<stage>/<topic>")
    return _parse(key_expr)


@functools.lru_cache(maxsize=4096)   # every sample's key is parsed a few times on its way: once is enough
def _parse(key_expr: str) -> tuple[str, str]:
    parts = key_expr.split("/", 2)
    if len(parts) != 3 or parts[0] != PREFIX:
        raise UnknownKey(str(key_expr), f"not of the form {PREFIX}/<robot>/<stage>/<topic>")
    robot, topic = parts[1], parts[2]
    if not _ROBOT_RE.fullmatch(robot):
        raise UnknownKey(key_expr, f"robot {robot!r} is not a plain name")
    if topic not in TOPIC_TYPES:
        raise UnknownKey(key_expr, f"topic {topic!r} is not a known topic")
    return robot, topic


def channel_type(key_expr: str) -> type:
    """The one message type the key carries; raises UnknownKey for keys outside the stack's layout."""
    return TOPIC_TYPES[parse(key_expr)[1]]


def check_type(key_expr: str, msg: object) -> None:
    """Raise TopicTypeError if ``key_expr`` is a stack key and ``msg`` is not its message type.

    Keys outside the stack's layout (tests, tools) are not constrained here; the recorder still holds
    them to one type per topic.
    """
    try:
        expected = channel_type(key_expr)
    except UnknownKey:
        return
    if type(msg) is not expected:
        raise TopicTypeError(key_expr, expected.__name__, type(msg).__name__)


#: Controller topics that are streams (the newest sample matters; dropped rather than queued under load).
STREAM_NAMES = frozenset({STATE, FEEDBACK, HEALTH})
#: Topics that command motion or stop it: sent reliably at the highest priority.
COMMAND_TOPICS = frozenset({ESTOP_TOPIC, ESTOP_RESET_TOPIC, HEARTBEAT_TOPIC, *(f"control/{c}/{n}" for c in CONTROLLERS
                                                           for n in (CONTROLLER_GOAL, CANCEL, RESULT))})


def _topic_of(key_expr: str) -> str | None:
    try:
        return parse(key_expr)[1]
    except UnknownKey:
        return None


def is_stream(key_expr: str) -> bool:
    """Whether a stack key is a stream (controller state, feedback, health)."""
    topic = _topic_of(key_expr)
    return topic is not None and topic.startswith("control/") and topic.rsplit("/", 1)[-1] in STREAM_NAMES


def is_command(key_expr: str) -> bool:
    """Whether a stack key commands or stops motion (goal, cancel, result, e-stop, heartbeat)."""
    return _topic_of(key_expr) in COMMAND_TOPICS


def known_keys(robot: str = DEFAULT_ROBOT) -> dict[str, type]:
    """Every stack key of ``robot`` with its message type."""
    return {key(t, robot): cls for t, cls in TOPIC_TYPES.items()}


def robot_wildcard(robot: str = DEFAULT_ROBOT) -> str:
    """``harvest/<robot>/**``: subscribe to (or record) everything a robot says."""
    return f"{PREFIX}/{_check_robot(robot)}/**"
