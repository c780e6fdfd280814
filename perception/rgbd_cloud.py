"""RGB-D frame → coloured point cloud in the world frame, by Open3D back-projection."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception.header import Header
from perception.open3d_loader import o3d
from perception.types import Label, LabelledCloud, RgbdFrame


@dataclass(frozen=True, slots=True)
class RgbdCloudConfig:
    depth_min_m: float = 0.2   # nearer returns are sensor artefacts
    depth_max_m: float = 2.5   # beyond the crop row: the next row, the greenhouse wall


def rgbd_to_cloud(frame: RgbdFrame, config: RgbdCloudConfig = RgbdCloudConfig()) -> LabelledCloud:
    """Back-project valid depth pixels into ``world``; every label OTHER (not yet segmented).

    An all-invalid frame gives an empty, valid cloud (the caller reports it; nothing downstream breaks).
    """
    cam = frame.camera
    depth = np.where((frame.depth >= config.depth_min_m) & (frame.depth <= config.depth_max_m), frame.depth, 0.0)
    # Open3D's legacy back-projection: deterministic and in row-major pixel order (the tensor API's
    # parallel version returns points in a different order on every call, which would break replay).
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(frame.colour)),
        o3d.geometry.Image(np.ascontiguousarray(depth, dtype=np.float32)),
        depth_scale=1.0, depth_trunc=config.depth_max_m, convert_rgb_to_intensity=False)
    intrinsic = o3d.camera.PinholeCameraIntrinsic(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
    pcd = o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, intrinsic, np.linalg.inv(cam.world_T_camera))
    points = np.asarray(pcd.points, dtype=np.float32).reshape(-1, 3)
    colours = np.rint(np.asarray(pcd.colors).reshape(-1, 3) * 255.0).astype(np.uint8)
    n = len(points)
    return LabelledCloud(Header(frame.header.stamp_ns, "world"), points, colours,
                         np.full(n, int(Label.OTHER), np.uint8), np.full(n, -1, np.int32),
                         cam.world_T_camera[:3, 3].copy())
