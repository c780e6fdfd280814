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
    """Which depths count, and what a pixel without a return says about free space.

    ``no_return_free_m``: a pixel with no return (depth 0) or one beyond ``depth_max_m`` saw nothing
    nearer than this, so mapping clears its beam up to here (ASSUMPTION: true of the simulator and of a
    RealSense looking into open space; a camera whose dropouts hide surfaces, e.g. glare on wet fruit,
    should set 0, and then unseen space stays unknown). Without it, the space beside every fruit whose
    beams pass into open background would stay unknown, and under the unknown-is-obstacle policy no
    fruit could be reached. ``no_return_stride``: one such beam per this many pixels each way (at 1.4 m,
    4 px of a 525 px focal length is 1.1 cm, about the map's resolution).
    """

    depth_min_m: float = 0.2   # nearer returns are sensor artefacts
    depth_max_m: float = 2.5   # beyond the crop row: the next row, the greenhouse wall
    no_return_free_m: float = 1.4
    no_return_stride: int = 4

    def __post_init__(self):
        if not (0 <= self.depth_min_m < self.depth_max_m):
            raise ValueError(f"RgbdCloudConfig: need 0 <= depth_min_m < depth_max_m, got {self.depth_min_m}, "
                             f"{self.depth_max_m}")
        if not np.isfinite(self.no_return_free_m) or self.no_return_free_m < 0:
            raise ValueError(f"RgbdCloudConfig.no_return_free_m: must be >= 0 m, got {self.no_return_free_m}")
        if int(self.no_return_stride) < 1:
            raise ValueError(f"RgbdCloudConfig.no_return_stride: must be >= 1, got {self.no_return_stride}")


def free_beam_ends(frame: RgbdFrame, config: RgbdCloudConfig) -> np.ndarray:
    """World points (K, 3) float32 ``no_return_free_m`` along the beams of the pixels without a return
    (every ``no_return_stride``-th pixel each way); empty when the policy is off. The caller gives none
    for a frame without any return."""
    if config.no_return_free_m <= 0:
        return np.zeros((0, 3), np.float32)
    cam = frame.camera
    k = int(config.no_return_stride)
    d = frame.depth[::k, ::k]
    v, u = np.nonzero((d == 0) | (d > config.depth_max_m))
    u, v = u * k, v * k
    ray = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones(len(u))], axis=1)
    ray *= config.no_return_free_m / np.linalg.norm(ray, axis=1)[:, None]
    t = cam.world_T_camera
    return (ray @ t[:3, :3].T + t[:3, 3]).astype(np.float32).reshape(-1, 3)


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
        # No free beams either: a frame without a single return is a blind sensor (a covered lens, a
        # fault), not proof of open space.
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
                          cam.world_T_camera[:3, 3].copy(), free_beam_ends(frame, config))
    return SensorCloud(cloud, pixel_index)


def rgbd_to_cloud(frame: RgbdFrame, config: RgbdCloudConfig = RgbdCloudConfig()) -> LabelledCloud:
    """The cloud of ``rgbd_to_sensor_cloud`` (all labels OTHER)."""
    return rgbd_to_sensor_cloud(frame, config).cloud
