"""RGB-D frame → coloured point cloud in the world frame, by Open3D back-projection."""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from harvest.core.header import Header, InvalidMessage
from harvest.perception.open3d_loader import o3d
from harvest.perception.types import Label, LabelledCloud, RgbdFrame, SensorCloud

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class RgbdCloudConfig:
    depth_min_m: float = 0.2   # nearer returns are sensor artefacts
    depth_max_m: float = 2.5   # beyond the crop row: the next row, the greenhouse wall


def empty_cloud(stamp_ns: int, origin: np.ndarray) -> LabelledCloud:
    return LabelledCloud(Header(stamp_ns, "world"), np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8),
                         np.zeros(0, np.uint8), np.zeros(0, np.int32), np.asarray(origin, np.float64).copy())


def rgbd_to_sensor_cloud(frame: RgbdFrame, config: RgbdCloudConfig = RgbdCloudConfig()) -> SensorCloud:
    """Back-project valid depth pixels into ``world``; every label OTHER (not yet segmented).

    Points come in row-major pixel order, deterministically (replay compares them bit for bit). An
    all-invalid frame gives an empty, valid cloud with the reason (nothing downstream breaks).
    """
    if not isinstance(frame, RgbdFrame):
        raise InvalidMessage("RgbdFrame", "frame", f"expected an RgbdFrame, got {type(frame).__name__}")
    cam = frame.camera
    in_range = (frame.depth >= config.depth_min_m) & (frame.depth <= config.depth_max_m)
    pixel_index = np.flatnonzero(in_range).astype(np.int64)
    if len(pixel_index) == 0:
        reason = f"no valid depth in {frame.depth.size} pixels (range {config.depth_min_m}–{config.depth_max_m} m)"
        log.warning("RGB-D frame %d: %s", frame.header.stamp_ns, reason)
        return SensorCloud(empty_cloud(frame.header.stamp_ns, cam.world_T_camera[:3, 3]), pixel_index, reason)
    depth = np.where(in_range, frame.depth, 0.0).astype(np.float32)
    # Open3D's legacy back-projection: deterministic and in row-major pixel order (the tensor API's
    # parallel version returns points in a different order on every call, which would break replay).
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(frame.colour)), o3d.geometry.Image(depth),
        depth_scale=1.0, depth_trunc=config.depth_max_m + 1.0, convert_rgb_to_intensity=False)
    intrinsic = o3d.camera.PinholeCameraIntrinsic(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
    pcd = o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, intrinsic, np.linalg.inv(cam.world_T_camera))
    points = np.asarray(pcd.points, dtype=np.float32).reshape(-1, 3)
    colours = np.rint(np.asarray(pcd.colors).reshape(-1, 3) * 255.0).astype(np.uint8)
    n = len(points)
    if n != len(pixel_index):   # pragma: no cover - Open3D keeps exactly the depth > 0 pixels
        raise RuntimeError(f"Open3D back-projected {n} points for {len(pixel_index)} valid pixels")
    cloud = LabelledCloud(Header(frame.header.stamp_ns, "world"), points, colours,
                          np.full(n, int(Label.OTHER), np.uint8), np.full(n, -1, np.int32),
                          cam.world_T_camera[:3, 3].copy())
    return SensorCloud(cloud, pixel_index)


def rgbd_to_cloud(frame: RgbdFrame, config: RgbdCloudConfig = RgbdCloudConfig()) -> LabelledCloud:
    """The cloud of ``rgbd_to_sensor_cloud`` (all labels OTHER)."""
    return rgbd_to_sensor_cloud(frame, config).cloud
