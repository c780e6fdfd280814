"""RGB-D frame → coloured point cloud in the world frame, by pinhole back-projection of the valid pixels."""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numba
import numpy as np

from harvest.core.header import Header, InvalidMessage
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
    # depth > 0 as well: a zero depth is no return even with depth_min_m = 0 (it is no point at the lens).
    in_range = (frame.depth > 0) & (frame.depth >= config.depth_min_m) & (frame.depth <= config.depth_max_m)
    pixel_index = np.flatnonzero(in_range).astype(np.int64)
    if len(pixel_index) == 0:
        reason = f"no valid depth in {frame.depth.size} pixels (range {config.depth_min_m}–{config.depth_max_m} m)"
        log.warning("RGB-D frame %d: %s", frame.header.stamp_ns, reason)
        # No free beams either: a frame without a single return is a blind sensor (a covered lens, a
        # fault), not proof of open space.
        return SensorCloud(empty_cloud(frame.header.stamp_ns, cam.world_T_camera[:3, 3]), pixel_index, reason,
                           image=frame.colour)
    points, colours, pixels = back_project(frame, pixel_index)
    n = len(points)
    cloud = LabelledCloud(Header(frame.header.stamp_ns, "world"), points, colours,
                          np.full(n, int(Label.OTHER), np.uint8), np.full(n, -1, np.int32),
                          cam.world_T_camera[:3, 3].copy(), free_beam_ends(frame, config), pixels)
    return SensorCloud(cloud, pixel_index, image=frame.colour)


def check_pixel_image(width: int, height: int) -> None:
    """ValueError unless every pixel of a ``width`` × ``height`` image fits ``LabelledCloud.pixels`` (uint16)."""
    if max(width, height) > np.iinfo(np.uint16).max + 1:
        raise ValueError(f"image {width}×{height}: LabelledCloud.pixels holds at most 65536 columns and rows")


def pixel_coordinates(pixel_index: np.ndarray, width: int, height: int) -> np.ndarray:
    """(K, 2) uint16 column and row of the row-major pixels ``pixel_index`` of a ``width`` × ``height`` image
    (``LabelledCloud.pixels``)."""
    check_pixel_image(width, height)
    v, u = np.divmod(np.asarray(pixel_index, np.int64), width)
    return np.stack([u, v], axis=1).astype(np.uint16)


def back_project(frame: RgbdFrame, pixel_index: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points (K, 3) float32, colours (K, 3) uint8 and pixels (K, 2) uint16 (``pixel_coordinates``) of
    the pixels ``pixel_index`` (row-major) of ``frame``, in one pass.

    The pinhole back-projection x = (u − cx)·z/fx, y = (v − cy)·z/fy in float64, then ``world_T_camera``,
    rounded to float32: the same points as Open3D's legacy ``PointCloud.create_from_rgbd_image`` (which
    this replaces, with its RGBD image: a third of the time), bit for bit on every one of 3.6 M points of
    36 randomised frames checked (its float64 arithmetic may order the pose product differently, a last-bit
    difference that survives the rounding to float32 about once in 10⁹ coordinates).
    """
    cam = frame.camera
    check_pixel_image(cam.width, cam.height)
    return _back_project(frame.depth.reshape(-1), frame.colour.reshape(-1, 3), np.asarray(pixel_index, np.int64),
                         cam.width, float(cam.cx), float(cam.cy), float(cam.fx), float(cam.fy),
                         np.ascontiguousarray(cam.world_T_camera, np.float64))


@numba.njit(cache=True)
def _back_project(depth, colour, pixel_index, width, cx, cy, fx, fy, t):
    """One pass over the valid pixels: each pose row's products added left to right, as numpy adds its
    columns ``t[r,0]·x + t[r,1]·y + t[r,2]·z + t[r,3]``."""
    n = pixel_index.shape[0]
    points = np.empty((n, 3), np.float32)
    colours = np.empty((n, 3), np.uint8)
    pixels = np.empty((n, 2), np.uint16)
    for k in range(n):
        i = pixel_index[k]
        v, u = i // width, i % width
        pixels[k, 0] = u
        pixels[k, 1] = v
        z = np.float64(depth[i])
        x = (u - cx) * z / fx
        y = (v - cy) * z / fy
        for r in range(3):
            points[k, r] = np.float32(t[r, 0] * x + t[r, 1] * y + t[r, 2] * z + t[r, 3])
            colours[k, r] = colour[i, r]
    return points, colours, pixels


def rgbd_to_cloud(frame: RgbdFrame, config: RgbdCloudConfig = RgbdCloudConfig()) -> LabelledCloud:
    """The cloud of ``rgbd_to_sensor_cloud`` (all labels OTHER)."""
    return rgbd_to_sensor_cloud(frame, config).cloud
