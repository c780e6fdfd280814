"""Small valid examples of every registered message type, for codec, recorder and transport tests.

Each builder takes an ``np.random.Generator`` (randomness passed in) and returns a message whose arrays
have non-trivial values, so a round trip that scrambled bytes or dropped a dtype would be caught.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from harvest.control.types import (
    ControllerCancel,
    ControllerFeedback,
    ControllerGoal,
    ControllerHealth,
    ControllerMode,
    ControllerResult,
    ControllerStatus,
    EStop,
    Heartbeat,
    JointState,
    JointTrajectory,
)
from harvest.core.header import Header
from harvest.core.types import RecorderStatus
from harvest.mapping.types import CylinderChain, FruitPrimitive, FruitSide, ObstacleMap, OccupiedCells
from harvest.perception.types import (
    CameraModel,
    CaptureReply,
    CaptureRequest,
    Label,
    LabelledCloud,
    RgbdFrame,
    StereoFrame,
)
from harvest.planning.types import GoalConfiguration, GoalStatus, HarvestTarget, PlanResult, PlanStatus

ARM_JOINTS = ("j1", "j2", "j3", "j4", "j5", "j6", "j7", "j8", "j9")


def header(stamp_ns: int = 1_700_000_000_123_456_789, frame_id: str = "world") -> Header:
    return Header(stamp_ns, frame_id)


def pose(rng: np.random.Generator) -> np.ndarray:
    """A random proper rigid transform (4×4 float64)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    out = np.eye(4)
    out[:3, :3] = q
    out[:3, 3] = rng.normal(size=3)
    return out


def camera_model(rng: np.random.Generator, width: int = 8, height: int = 6) -> CameraModel:
    return CameraModel(header(frame_id="camera"), width, height, 525.0, 524.5, width / 2 - 0.5, height / 2 - 0.5,
                       pose(rng))


def rgbd_frame(rng: np.random.Generator, width: int = 8, height: int = 6) -> RgbdFrame:
    cam = camera_model(rng, width, height)
    colour = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
    depth = rng.uniform(0.2, 2.0, size=(height, width)).astype(np.float32)
    depth[0, 0] = 0.0  # a no-return pixel
    return RgbdFrame(header(frame_id="camera"), cam, colour, depth)


def stereo_frame(rng: np.random.Generator, width: int = 8, height: int = 6) -> StereoFrame:
    left, right = camera_model(rng, width, height), camera_model(rng, width, height)
    return StereoFrame(header(frame_id="camera_left"), left, right,
                       rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8),
                       rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8))


def labelled_cloud(rng: np.random.Generator, n: int = 50) -> LabelledCloud:
    return LabelledCloud(header(), rng.normal(size=(n, 3)).astype(np.float32),
                         rng.integers(0, 256, size=(n, 3), dtype=np.uint8),
                         rng.integers(0, max(Label) + 1, size=n, dtype=np.uint8),
                         rng.integers(-1, 5, size=n, dtype=np.int32), np.array([0.1, -0.2, 1.3]),
                         rng.normal(size=(n // 5, 3)).astype(np.float32),
                         rng.integers(0, 640, size=(n, 2)).astype(np.uint16))


def fruit(rng: np.random.Generator, instance: int = 7) -> FruitPrimitive:
    return FruitPrimitive(instance, rng.normal(size=3), 0.08, 0.1, 0.4, FruitSide.RIGHT, 3)


def obstacle_map(rng: np.random.Generator) -> ObstacleMap:
    stem = CylinderChain(Label.STEM, 3, rng.normal(size=(4, 3)), 0.006)
    wire = CylinderChain(Label.WIRE, 9, rng.normal(size=(2, 3)), 0.002)
    cells = OccupiedCells(rng.normal(size=(6, 3)), np.full(6, 0.01), rng.integers(0, 5, 6).astype(np.uint8))
    return ObstacleMap(header(), b"# Octomap OcTree binary file\nid OcTree\ndata\n\x00\x01\xff\x80", 0.01,
                       (stem,), (wire,), (fruit(rng), fruit(rng, 8)), cells)


def harvest_target(rng: np.random.Generator) -> HarvestTarget:
    return HarvestTarget(header(), fruit(rng))


def goal_configuration(rng: np.random.Generator) -> GoalConfiguration:
    return GoalConfiguration(header(), 7, GoalStatus.FOUND, rng.normal(size=len(ARM_JOINTS)), 0.3, 0.1, 1.25,
                             "")


def plan_result(rng: np.random.Generator) -> PlanResult:
    return PlanResult(header(), PlanStatus.SUCCESS, ARM_JOINTS, rng.normal(size=(5, len(ARM_JOINTS))), 1.25,
                      0.42, 3.1, 0.8, "")


def joint_trajectory(rng: np.random.Generator, names: tuple[str, ...] = ARM_JOINTS) -> JointTrajectory:
    k, n = 6, len(names)
    return JointTrajectory(header(frame_id="base"), names, np.linspace(0.0, 2.5, k), rng.normal(size=(k, n)),
                           rng.normal(size=(k, n)), rng.normal(size=(k, n)))


def joint_state(rng: np.random.Generator, names: tuple[str, ...] = ARM_JOINTS) -> JointState:
    return JointState(header(frame_id="base"), names, rng.normal(size=len(names)), rng.normal(size=len(names)))


def controller_goal(rng: np.random.Generator, goal_id: str = "goal-1") -> ControllerGoal:
    return ControllerGoal(header(), goal_id, "planner-1", joint_trajectory(rng))


def controller_cancel(rng: np.random.Generator) -> ControllerCancel:
    return ControllerCancel(header(), "goal-1", "planner-1")


def controller_feedback(rng: np.random.Generator) -> ControllerFeedback:
    return ControllerFeedback(header(), "goal-1", joint_state(rng), 0.5, 3)


def heartbeat(rng: np.random.Generator) -> Heartbeat:
    return Heartbeat(header(), "planner-1", int(rng.integers(0, 10**6)))


def estop(rng: np.random.Generator) -> EStop:
    return EStop(header(), "operator", True, "person in the row")


def controller_health(rng: np.random.Generator) -> ControllerHealth:
    return ControllerHealth(header(), "arm", ControllerMode.EXECUTING, "planner-1", "", 1200, 2, 1.7,
                            "cancel from viewer-1 refused: lease held by planner-1")


def controller_result(rng: np.random.Generator, goal_id: str = "goal-1",
                      status: ControllerStatus = ControllerStatus.SUCCEEDED) -> ControllerResult:
    return ControllerResult(header(), goal_id, status, joint_state(rng), "reached the goal")


def capture_request(rng: np.random.Generator) -> CaptureRequest:
    return CaptureRequest(header(), float(rng.uniform(-0.5, 1.5)))


def capture_reply(rng: np.random.Generator) -> CaptureReply:
    return CaptureReply(header(), True, 1_700_000_000_223_456_789, float(rng.uniform(-0.5, 1.5)), "")


def recorder_status(rng: np.random.Generator) -> RecorderStatus:
    return RecorderStatus(header(), "degraded", "[Errno 28] No space left on device", "sessions/run.mcap",
                          int(rng.integers(0, 10**6)), 17, 3)


BUILDERS: dict[type, Callable[[np.random.Generator], object]] = {
    CameraModel: camera_model,
    RgbdFrame: rgbd_frame,
    StereoFrame: stereo_frame,
    CaptureRequest: capture_request,
    CaptureReply: capture_reply,
    LabelledCloud: labelled_cloud,
    ObstacleMap: obstacle_map,
    HarvestTarget: harvest_target,
    GoalConfiguration: goal_configuration,
    PlanResult: plan_result,
    JointTrajectory: joint_trajectory,
    JointState: joint_state,
    ControllerGoal: controller_goal,
    ControllerCancel: controller_cancel,
    Heartbeat: heartbeat,
    EStop: estop,
    ControllerHealth: controller_health,
    ControllerFeedback: controller_feedback,
    ControllerResult: controller_result,
    RecorderStatus: recorder_status,
}


def example(cls: type, seed: int = 0) -> object:
    """A small valid example of message type ``cls``."""
    return BUILDERS[cls](np.random.default_rng(seed))


# ---------------------------------------------------------------------------------------------- payload edits
def varint(n: int) -> bytes:
    """Protobuf's base-128 varint of ``n`` (written here, independently of the codec, for hostile payloads)."""
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def nested(depth: int) -> bytes:
    """``depth`` length-delimited messages inside each other, on field 3 (header)."""
    inner = b""
    for _ in range(depth):
        inner = bytes([(3 << 3) | 2]) + varint(len(inner)) + inner
    return inner


def mutate(data: bytes, edits) -> bytes:
    """``data`` with each (where, value, how) edit applied: flip a byte, cut the rest, or insert one."""
    out = bytearray(data)
    for where, value, how in edits:
        i = where % (len(out) + 1)
        if how == "flip" and i < len(out):
            out[i] ^= value or 1
        elif how == "cut":
            del out[i:]
        else:
            out[i:i] = bytes([value])
    return bytes(out)
