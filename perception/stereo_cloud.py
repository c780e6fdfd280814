"""Stereo pair → rectification → disparity (OpenCV SGBM + post-filter) → coloured cloud in ``world``.

opencv-python-headless has no ``ximgproc`` (the WLS disparity filter is in opencv-contrib), so the
post-filter is SGBM's own speckle filter plus a 3×3 median on the disparity, then the halo guard (the
near side of depth edges, where matching fattens the nearer surface; the lit pixels SGBM left unmatched, mostly
occlusions, count as the far side); disparities of unlit
(background-dark) pixels are dropped since such pixels have no texture to match.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from harvest.core.header import Header, InvalidMessage
from harvest.perception.rgbd_cloud import empty_cloud, pixel_coordinates
from harvest.perception.types import Label, LabelledCloud, SensorCloud, StereoFrame

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class StereoCloudConfig:
    """SGBM parameters (OpenCV units: pixels; disparities) and the metric range kept."""

    # Disparities 0–63: z ≥ fx·b/64 ≈ 0.43 m at fx 460 px, b 60 mm, and everything beyond, so that the
    # background (the next row, the floor, 1.5–4 m) matches at its own disparity; with a search window
    # that starts at 16 px (z ≤ 1.7 m, as before issue 14) SGBM forced it onto the crop's depth.
    min_disparity: int = 0
    num_disparities: int = 64      # multiple of 16. Cost grows linearly with it
    block_size: int = 5
    uniqueness_ratio: int = 10
    speckle_window_size: int = 100  # px: disparity blobs smaller than this are removed
    speckle_range: int = 2
    disp12_max_diff: int = 1        # left-right consistency (px)
    median_ksize: int = 3           # 0 = no median post-filter
    # The halo guard (issue #14): block matching fattens a near surface onto what lies behind it, so pixels
    # within ``edge_guard_px`` of a disparity jump of ``edge_jump_px`` or more, on its near side, are dropped.
    # ASSUMED values, chosen on seed 9001 (sweet pepper, randomised domain: guard 2–5 px, jumps 2–8 px) and
    # measured on seed 6262: fruit IoU sweet pepper 0.867 → 0.884, tomato 0.601 → 0.810, cucumber 0.658 →
    # 0.693; background labelled hard 3.5 → 2.0 %, 0.9 → 0.4 %, 3.6 → 1.9 %. Cost: the true edge pixels
    # go too: a randomised frame keeps about 80 % of its crop points, and default-domain fruit IoU goes
    # 0.900 → 0.896 (sweet pepper), 0.339 → 0.336 (cucumber). 0 = off.
    edge_guard_px: int = 4
    edge_jump_px: float = 2.0
    # Lit pixels SGBM left unmatched (its left-right check fails where the right camera cannot see the
    # point, i.e. beside a near surface on its far side; its uniqueness test fails along horizontally
    # uniform structures such as pipes and the floor's edge) count as the far side of the halo guard, as
    # disparity 0. Without it, a near surface fattened onto such pixels showed no jump: measured on seed
    # 2626 (8 randomised frames, chosen there), background labelled hard 2.84 → 0.76 % (sweet pepper),
    # 0.33 → 0.14 % (tomato), 1.61 → 0.31 % (cucumber); fruit IoU 0.739 → 0.801, 0.645 → 0.715,
    # 0.748 → 0.761; 7–12 % fewer fruit points. False = such pixels take part in neither side.
    unmatched_is_far: bool = True
    min_intensity: int = 30         # grey level below which a pixel is unlit background: no match
    depth_min_m: float = 0.2
    depth_max_m: float = 2.5
    mode: int = cv2.STEREO_SGBM_MODE_SGBM_3WAY   # the fastest of OpenCV's SGBM modes

    def __post_init__(self):
        if not (isinstance(self.edge_guard_px, int) and 0 <= self.edge_guard_px <= 32):
            raise ValueError(f"StereoCloudConfig.edge_guard_px: 0 (off) to 32 px, got {self.edge_guard_px!r}")
        if not self.edge_jump_px > 0:
            raise ValueError(f"StereoCloudConfig.edge_jump_px: must be > 0 px, got {self.edge_jump_px}")
        # OpenCV's medianBlur takes 16-bit disparities only with a 3 or 5 pixel aperture.
        if self.median_ksize not in (0, 3, 5):
            raise ValueError(f"StereoCloudConfig.median_ksize: 0 (off), 3 or 5 (OpenCV's median of 16-bit "
                             f"disparities), got {self.median_ksize}")


@dataclass(frozen=True, slots=True)
class _Rectification:
    identity: bool
    maps: tuple | None
    left_R_rect: np.ndarray      # rotation rectified-left → left camera
    fx: float
    fy: float
    cx: float
    cy: float
    baseline: float


def _rectification(frame: StereoFrame) -> _Rectification:
    lc, rc = frame.left_camera, frame.right_camera
    right_T_left = np.linalg.inv(rc.world_T_camera) @ lc.world_T_camera
    t = right_T_left[:3, 3]
    baseline = float(np.linalg.norm(t))
    if baseline < 1e-4 or abs(t[0]) < 0.9 * baseline:
        raise InvalidMessage("StereoFrame", "right_camera",
                             f"baseline {t.round(4).tolist()} m is not a horizontal stereo baseline")
    k1, k2 = lc.intrinsic_matrix, rc.intrinsic_matrix
    size = (lc.width, lc.height)
    if np.allclose(right_T_left[:3, :3], np.eye(3), atol=1e-9) and np.allclose(t[1:], 0, atol=1e-9) \
            and np.allclose(k1, k2) and t[0] < 0:
        return _Rectification(True, None, np.eye(3), lc.fx, lc.fy, lc.cx, lc.cy, baseline)
    d0 = np.zeros(5)
    r1, r2, _p1, _p2, _q, _, _ = cv2.stereoRectify(k1, d0, k2, d0, size, right_T_left[:3, :3].copy(), t.reshape(3, 1).copy(),
                                                   flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    # Both rectified views keep the left intrinsics, so rectified pixels are comparable to the left image.
    maps = (cv2.initUndistortRectifyMap(k1, d0, r1, k1, size, cv2.CV_32FC1),
            cv2.initUndistortRectifyMap(k2, d0, r2, k1, size, cv2.CV_32FC1))
    return _Rectification(False, maps, r1.T, lc.fx, lc.fy, lc.cx, lc.cy, baseline)


#: Beyond any disparity (px): what invalid pixels count as in the halo guard's window.
_NO_DISPARITY = 1e6


def _near_side_of_edges(disp: np.ndarray, valid: np.ndarray, guard_px: int, jump_px: float,
                        far_side: np.ndarray | None = None) -> np.ndarray:
    """Pixels within ``guard_px`` of a disparity jump (``disp``, float32 px) of at least ``jump_px`` that lie on
    its near (high disparity) side: where block matching fattens the nearer surface onto the farther one (the
    halo), a pixel's match is not to be trusted. Invalid pixels take part in neither side, except those in
    ``far_side`` (bool, optional), which count as disparity 0 (the farthest)."""
    k = np.ones((2 * guard_px + 1, 2 * guard_px + 1), np.uint8)
    far = np.float32(_NO_DISPARITY)   # finite, so a window of invalid pixels only gives no NaN
    hi = cv2.dilate(np.where(valid, disp, -far), k)   # the window's nearest valid disparity
    farthest = np.where(valid, disp, far)
    if far_side is not None:
        farthest = np.where(~valid & far_side, np.float32(0.0), farthest)
    lo = cv2.erode(farthest, k)                       # and its farthest
    return valid & (hi - lo >= jump_px) & (disp > 0.5 * (hi + lo))


class StereoCloud:
    """A reusable SGBM matcher (construction allocates; keep one per camera stream)."""

    def __init__(self, config: StereoCloudConfig = StereoCloudConfig()):
        c = config
        if c.num_disparities <= 0 or c.num_disparities % 16:
            raise ValueError(f"num_disparities must be a positive multiple of 16, got {c.num_disparities}")
        self.config = c
        ch = 1
        self.matcher = cv2.StereoSGBM.create(
            minDisparity=c.min_disparity, numDisparities=c.num_disparities, blockSize=c.block_size,
            P1=8 * ch * c.block_size ** 2, P2=32 * ch * c.block_size ** 2, disp12MaxDiff=c.disp12_max_diff,
            uniquenessRatio=c.uniqueness_ratio, speckleWindowSize=c.speckle_window_size,
            speckleRange=c.speckle_range, mode=c.mode)

    def __call__(self, frame: StereoFrame) -> SensorCloud:
        if not isinstance(frame, StereoFrame):
            raise InvalidMessage("StereoFrame", "frame", f"expected a StereoFrame, got {type(frame).__name__}")
        c = self.config
        rect = _rectification(frame)
        left, right = frame.left, frame.right
        if not rect.identity:
            (l1, l2), (r1, r2) = rect.maps
            left = cv2.remap(left, l1, l2, cv2.INTER_LINEAR)
            right = cv2.remap(right, r1, r2, cv2.INTER_LINEAR)
        grey_l = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
        grey_r = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
        disp16 = self.matcher.compute(grey_l, grey_r)
        if c.median_ksize:
            disp16 = cv2.medianBlur(disp16, c.median_ksize)
        disp = disp16.astype(np.float32) / 16.0
        lit = grey_l >= c.min_intensity
        valid = (disp16 >= 16 * c.min_disparity) & lit
        if c.edge_guard_px > 0:
            valid &= ~_near_side_of_edges(disp, valid, c.edge_guard_px, c.edge_jump_px,
                                          lit if c.unmatched_is_far else None)
        z = np.where(valid, rect.fx * rect.baseline / np.maximum(disp, 1e-3), 0.0)
        valid &= (z >= c.depth_min_m) & (z <= c.depth_max_m)
        pixel_index = np.flatnonzero(valid).astype(np.int64)
        origin = frame.left_camera.world_T_camera[:3, 3]
        if len(pixel_index) == 0:
            reason = f"no valid disparity in {valid.size} pixels"
            log.warning("stereo frame %d: %s", frame.header.stamp_ns, reason)
            return SensorCloud(empty_cloud(frame.header.stamp_ns, origin), pixel_index, reason, image=left)
        pixels = pixel_coordinates(pixel_index, frame.left_camera.width, frame.left_camera.height)
        u, v = pixels[:, 0].astype(np.int64), pixels[:, 1].astype(np.int64)
        zs = z.reshape(-1)[pixel_index]
        rect_pts = np.stack([(u - rect.cx) * zs / rect.fx, (v - rect.cy) * zs / rect.fy, zs], axis=1)
        world_T_rect = frame.left_camera.world_T_camera[:3, :3] @ rect.left_R_rect
        points = (rect_pts @ world_T_rect.T + origin).astype(np.float32)
        colours = left.reshape(-1, 3)[pixel_index]
        n = len(points)
        cloud = LabelledCloud(Header(frame.header.stamp_ns, "world"), points, np.ascontiguousarray(colours),
                              np.full(n, int(Label.OTHER), np.uint8), np.full(n, -1, np.int32),
                              np.asarray(origin, np.float64).copy(), pixels=pixels)
        return SensorCloud(cloud, pixel_index, image=left)


def stereo_to_sensor_cloud(frame: StereoFrame, config: StereoCloudConfig = StereoCloudConfig()) -> SensorCloud:
    """One-shot convenience: build a matcher and run it (keep a ``StereoCloud`` for streams)."""
    return StereoCloud(config)(frame)


def stereo_to_cloud(frame: StereoFrame, config: StereoCloudConfig = StereoCloudConfig()) -> LabelledCloud:
    return stereo_to_sensor_cloud(frame, config).cloud
