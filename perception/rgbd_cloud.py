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
    stride: int = 1            # pixel stride; 2 quarters the cloud for a coarse map


def rgbd_to_cloud(frame: RgbdFrame, config: RgbdCloudConfig = RgbdCloudConfig()) -> LabelledCloud:
    """Back-project valid depth pixels into ``world``; every label OTHER (not yet segmented).

    An all-invalid frame gives an empty, valid cloud (the caller reports it; nothing downstream breaks).
    """
    cam = frame.camera
    depth = np.where((frame.depth >= config.depth_min_m) & (frame.depth <= config.depth_max_m), frame.depth, 0.0)
    rgbd = o3d.t.geometry.RGBDImage(o3d.t.geometry.Image(np.ascontiguousarray(frame.colour)),
                                    o3d.t.geometry.Image(np.ascontiguousarray(depth.astype(np.float32))))
    camera_T_world = np.linalg.inv(cam.world_T_camera)
    pcd = o3d.t.geometry.PointCloud.create_from_rgbd_image(
        rgbd, o3d.core.Tensor(cam.intrinsic_matrix), o3d.core.Tensor(camera_T_world),
        depth_scale=1.0, depth_max=config.depth_max_m, stride=config.stride)
    if "positions" in pcd.point and len(pcd.point.positions) > 0:
        points = pcd.point.positions.numpy().astype(np.float32)
        colours = np.rint(pcd.point.colors.numpy() * 255.0).astype(np.uint8)
    else:
        points = np.zeros((0, 3), np.float32)
        colours = np.zeros((0, 3), np.uint8)
    n = len(points)
    return LabelledCloud(Header(frame.header.stamp_ns, "world"), points, colours,
                         np.full(n, int(Label.OTHER), np.uint8), np.full(n, -1, np.int32),
                         cam.world_T_camera[:3, 3].copy())
