"""Quality of service per topic: reliability, congestion, priority, delivery and a size cap, from the key alone.

Three classes (the topic tells which; :func:`qos_for`):

* **commands** — goals, cancels, results, heartbeats, the e-stop and its reset: reliable, blocking rather
  than dropped, sent at once (``express``), at the highest priorities (the e-stop above everything).
* **streams** — controller state, feedback and health, recorder status, camera models and frames: the newest sample is
  what matters. The publisher drops under congestion (``DROP``), so a stalled subscriber can never hold it
  back, the servo loop included; the subscriber keeps only the newest ``latest_depth`` samples and hands
  them to its callback on its own thread, dropping the oldest when the callback falls behind.
* **stage data** — clouds, maps, targets, goals, plans, trajectories: reliable and blocking (a stage
  message must not vanish), normal priority.

Every topic has a size cap (``max_bytes``): a publisher refuses a larger message with PayloadTooLarge and a
subscriber drops (and counts) one, before decoding it. The caps are a few times the largest message the
stack makes: a 640×480 RGB-D frame is 2.1 MB, a 300k-point labelled cloud 6 MB.
"""
from __future__ import annotations

from dataclasses import dataclass

import zenoh

from harvest.bridge import keys

__all__ = ["TopicQos", "qos_for", "COMMAND", "STREAM", "CAMERA", "STAGE_DATA", "MAX_GOAL_BYTES"]

MiB = 1024 * 1024
#: A goal carries a whole timed trajectory (a 9-joint arm at 100 Hz for minutes is a few MB).
MAX_GOAL_BYTES = 20 * MiB


@dataclass(frozen=True, slots=True)
class TopicQos:
    """How one topic travels."""

    reliable: bool
    block: bool               # congestion control BLOCK (else DROP: the publisher never waits)
    priority: zenoh.Priority
    express: bool             # sent without batching
    max_bytes: int            # larger payloads are refused by publishers and dropped by subscribers
    latest_depth: int = 0     # > 0: subscribers keep only the newest N samples (drop-oldest)

    def publisher_options(self) -> dict:
        return {"congestion_control": zenoh.CongestionControl.BLOCK if self.block else zenoh.CongestionControl.DROP,
                "reliability": zenoh.Reliability.RELIABLE if self.reliable else zenoh.Reliability.BEST_EFFORT,
                "priority": self.priority, "express": self.express}


COMMAND = TopicQos(reliable=True, block=True, priority=zenoh.Priority.INTERACTIVE_HIGH, express=True,
                   max_bytes=64 * 1024)
ESTOP = TopicQos(reliable=True, block=True, priority=zenoh.Priority.REAL_TIME, express=True, max_bytes=64 * 1024)
GOAL = TopicQos(reliable=True, block=True, priority=zenoh.Priority.INTERACTIVE_HIGH, express=True,
                max_bytes=MAX_GOAL_BYTES)
STREAM = TopicQos(reliable=True, block=False, priority=zenoh.Priority.DATA_HIGH, express=True,
                  max_bytes=256 * 1024, latest_depth=8)
CAMERA = TopicQos(reliable=True, block=False, priority=zenoh.Priority.DATA, express=False,
                  max_bytes=64 * MiB, latest_depth=2)
STAGE_DATA = TopicQos(reliable=True, block=True, priority=zenoh.Priority.DATA, express=False, max_bytes=256 * MiB)
#: Keys outside the stack's layout (tools, tests): treated as stage data.
DEFAULT = STAGE_DATA

_CONTROLLER_QOS = {
    keys.CONTROLLER_GOAL: GOAL, keys.CONTROLLER_GOAL_REPLY: COMMAND, keys.CANCEL: COMMAND, keys.RESULT: COMMAND,
    keys.STATE: STREAM, keys.FEEDBACK: STREAM, keys.HEALTH: STREAM, keys.TRAJECTORY: STAGE_DATA,
}
TOPIC_QOS: dict[str, TopicQos] = {
    keys.CAMERA_MODEL_TOPIC: CAMERA, keys.RGBD_FRAME_TOPIC: CAMERA, keys.STEREO_FRAME_TOPIC: CAMERA,
    keys.CAMERA_CAPTURE_TOPIC: COMMAND, keys.CAMERA_CAPTURE_REPLY_TOPIC: COMMAND,
    keys.LABELLED_CLOUD_TOPIC: STAGE_DATA, keys.OBSTACLE_MAP_TOPIC: STAGE_DATA, keys.TARGET_TOPIC: STAGE_DATA,
    keys.GOAL_TOPIC: STAGE_DATA, keys.PLAN_TOPIC: STAGE_DATA,
    keys.ESTOP_TOPIC: ESTOP, keys.ESTOP_RESET_TOPIC: COMMAND, keys.HEARTBEAT_TOPIC: COMMAND,
    keys.RECORDER_STATUS_TOPIC: STREAM,    # like health: the newest status is what matters
    **{f"control/{c}/{name}": q for c in keys.CONTROLLERS for name, q in _CONTROLLER_QOS.items()},
}
assert TOPIC_QOS.keys() == keys.TOPIC_TYPES.keys(), "every topic has its QoS"


def qos_for(key_expr: str) -> TopicQos:
    """The QoS of a concrete stack key; DEFAULT for keys outside the layout (and for wildcards)."""
    try:
        return TOPIC_QOS[keys.parse(key_expr)[1]]
    except keys.UnknownKey:
        return DEFAULT
