"""Foxglove-drawable views derived from stage messages, recorded beside the canonical channels.

The canonical channel (protobuf, our schema) is what replay decodes. Clouds and images are drawn from it
directly by the Foxglove extension in ``tools/foxglove-extension`` (converters to foxglove.PointCloud and
foxglove.RawImage), so their megabytes are written once. What Foxglove cannot draw from a message's own
fields is derived here, small, on ``<key>/foxglove`` channels: the obstacle primitives (SceneUpdate), the
camera pose and the rail (FrameTransform) and the arm's links posed by forward kinematics (SceneUpdate).
Views are never read back.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.message import Message

from harvest.bridge import keys
from harvest.control.types import JointState
from harvest.mapping.collision_scene import cylinder_pose_along
from harvest.mapping.types import ObstacleMap
from harvest.perception.types import RgbdFrame
from harvest.planning.arm_model import link_poses, make_workspace
from harvest.planning.crops_arm import build_crops_arm
from harvest.planning.platform import world_T_base
from harvest.recordings.reader import VIEW_SUFFIX

ARM_BASE_FRAME = "arm_base"

_LABEL_COLOUR = {"STEM": (0.2, 0.7, 0.2, 0.8), "WIRE": (0.6, 0.6, 0.65, 0.9), "FRUIT": (0.9, 0.15, 0.1, 0.8)}


def is_view(topic: str) -> bool:
    return topic.endswith(VIEW_SUFFIX)


def _pose(t: np.ndarray) -> Pose:
    """4×4 → foxglove Pose (quaternion x, y, z, w)."""
    p = Pose()
    p.position.x, p.position.y, p.position.z = (float(v) for v in t[:3, 3])
    q = _quaternion_xyzw(t[:3, :3])
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = q
    return p


def _quaternion_xyzw(r: np.ndarray) -> tuple[float, float, float, float]:
    w = np.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = np.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) / 2
    y = np.sqrt(max(0.0, 1.0 - r[0, 0] + r[1, 1] - r[2, 2])) / 2
    z = np.sqrt(max(0.0, 1.0 - r[0, 0] - r[1, 1] + r[2, 2])) / 2
    x = np.copysign(x, r[2, 1] - r[1, 2])
    y = np.copysign(y, r[0, 2] - r[2, 0])
    z = np.copysign(z, r[1, 0] - r[0, 1])
    return float(x), float(y), float(z), float(w)


def _colour(rgba) -> Color:
    c = Color()
    c.r, c.g, c.b, c.a = rgba
    return c


def obstacle_view(omap: ObstacleMap) -> SceneUpdate:
    update = SceneUpdate()
    entity = update.entities.add(frame_id=omap.header.frame_id, id="obstacles")
    entity.timestamp.FromNanoseconds(omap.header.stamp_ns)
    for chain in (*omap.stems, *omap.wires):
        for p0, p1 in zip(*chain.segments):
            pose, length = cylinder_pose_along(p0, p1)
            cyl = entity.cylinders.add(pose=_pose(pose), color=_colour(_LABEL_COLOUR[chain.label.name]))
            cyl.size.x = cyl.size.y = 2 * chain.radius
            cyl.size.z = length
            cyl.bottom_scale = cyl.top_scale = 1.0
    for fruit in omap.fruit:
        t = np.eye(4)
        t[:3, 3] = fruit.centre
        cyl = entity.cylinders.add(pose=_pose(t), color=_colour(_LABEL_COLOUR["FRUIT"]))
        cyl.size.x = cyl.size.y = fruit.width
        cyl.size.z = fruit.height
        cyl.bottom_scale = cyl.top_scale = 1.0
    return update


def camera_transform(frame: RgbdFrame) -> FrameTransform:
    t = frame.camera.world_T_camera
    msg = FrameTransform(parent_frame_id="world", child_frame_id=frame.header.frame_id)
    msg.timestamp.FromNanoseconds(frame.header.stamp_ns)
    msg.translation.x, msg.translation.y, msg.translation.z = (float(v) for v in t[:3, 3])
    q = _quaternion_xyzw(t[:3, :3])
    msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = q
    return msg


class FoxgloveViews:
    """Callable ``views(key, msg) -> [(view topic, protobuf message)]`` for McapRecorder."""

    def __init__(self):
        self._arm = build_crops_arm()
        self._ws = make_workspace(self._arm)
        self._boxes = self._arm.link_boxes

    def arm_view(self, state: JointState) -> SceneUpdate:
        """The arm's collision boxes posed by FK, in the arm base frame."""
        update = SceneUpdate()
        entity = update.entities.add(frame_id=ARM_BASE_FRAME, id="arm")
        entity.timestamp.FromNanoseconds(state.header.stamp_ns)
        poses = link_poses(self._arm, self._ws, state.position)
        for box, pose in zip(self._boxes, poses):
            cube = entity.cubes.add(pose=_pose(pose), color=_colour((0.3, 0.4, 0.9, 0.7)))
            cube.size.x, cube.size.y, cube.size.z = (float(v) for v in box.size)
        return update

    def rail_view(self, state: JointState) -> FrameTransform:
        t = world_T_base(float(state.position[0]))
        msg = FrameTransform(parent_frame_id="world", child_frame_id=ARM_BASE_FRAME)
        msg.timestamp.FromNanoseconds(state.header.stamp_ns)
        msg.translation.x, msg.translation.y, msg.translation.z = (float(v) for v in t[:3, 3])
        msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = _quaternion_xyzw(t[:3, :3])
        return msg

    def __call__(self, key: str, msg: Any) -> list[tuple[str, Message]]:
        if isinstance(msg, ObstacleMap):
            return [(key + VIEW_SUFFIX, obstacle_view(msg))]
        if isinstance(msg, RgbdFrame):
            return [(key + "/tf" + VIEW_SUFFIX, camera_transform(msg))]
        if isinstance(msg, JointState):
            if key == keys.arm().state and len(msg.position) == self._arm.nq:
                return [(key + VIEW_SUFFIX, self.arm_view(msg))]
            if key == keys.rail().state and len(msg.position) == 1:
                return [(key + VIEW_SUFFIX, self.rail_view(msg))]
        return []
