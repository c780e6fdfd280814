"""Small RealSense recordings written through the SDK's software device: a known synthetic scene.

Depth (z16, 1 mm units) is 0.8 m everywhere but a rectangular hole of zeros (no return), at half the
colour's resolution so that playback must align it; colour is a gradient (R = 4·u, G = 5·v, B = 40·(frame mod 6)).
Both streams share the optical centre (identity extrinsics), the colour intrinsics are the depth's scaled ×2.

SDK 2.56 and later record only ROS 2 bags (``.db3``) and still play ROS 1 ``.bag``; the committed
``tests/data/realsense-software-device.bag`` was written by this file under pyrealsense2 2.55.1::

    python tests/realsense_recordings.py tests/data/realsense-software-device.bag
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys
import time
from pathlib import Path

import numpy as np

DATA_DIR = Path(__file__).resolve().parent / "data"
BAG = DATA_DIR / "realsense-software-device.bag"

DEPTH_W, DEPTH_H = 32, 24
COLOUR_W, COLOUR_H = 64, 48
FPS = 30
DEPTH_UNITS_M = 0.001
DEPTH_MM = 800
HOLE = (slice(6, 12), slice(8, 16))                     # depth pixels (rows, cols) with no return
HOLE_COLOUR = (slice(12, 24), slice(16, 32))            # the same rectangle in colour pixels
DEPTH_FX, DEPTH_FY, DEPTH_PPX, DEPTH_PPY = 25.0, 26.0, 15.5, 11.5
COLOUR_FX, COLOUR_FY = 2 * DEPTH_FX, 2 * DEPTH_FY
COLOUR_PPX, COLOUR_PPY = 2 * (DEPTH_PPX + 0.5) - 0.5, 2 * (DEPTH_PPY + 0.5) - 0.5
FRAMES = 4
PATTERNS = 6      # colour patterns, frame i showing pattern i mod 6
#: Bytes per pixel of the colour formats a SoftwareCamera can stream (yuyv: one the node refuses).
COLOUR_BPP = {"rgb8": 3, "bgr8": 3, "yuyv": 2}


def depth_image() -> np.ndarray:
    depth = np.full((DEPTH_H, DEPTH_W), DEPTH_MM, np.uint16)
    depth[HOLE] = 0
    return depth


def colour_image(index: int) -> np.ndarray:
    """RGB of frame ``index``."""
    index %= PATTERNS
    colour = np.zeros((COLOUR_H, COLOUR_W, 3), np.uint8)
    colour[..., 0] = 4 * np.arange(COLOUR_W)[None, :]
    colour[..., 1] = 5 * np.arange(COLOUR_H)[:, None]
    colour[..., 2] = 40 * index
    return colour


def _intrinsics(rs, width, height, fx, fy, ppx, ppy):
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = width, height, fx, fy, ppx, ppy
    intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
    return intr


def _video_stream(rs, kind, uid, fmt, bpp, intr):
    stream = rs.video_stream()
    stream.type, stream.index, stream.uid = kind, 0, uid
    stream.width, stream.height, stream.fps, stream.bpp, stream.fmt = intr.width, intr.height, FPS, bpp, fmt
    stream.intrinsics = intr
    return stream


class SoftwareCamera:
    """A software device with a depth and a colour sensor streaming into frame queues (``colour_format``:
    "rgb8" or "bgr8"); ``push(i)`` feeds frame i of the scene to both."""

    def __init__(self, rs, colour_format: str = "rgb8"):
        self.rs = rs
        self.colour_format = colour_format
        self.device = rs.software_device()
        self.depth_sensor = self.device.add_sensor("Depth")
        self.colour_sensor = self.device.add_sensor("Color")
        self.depth_profile = self.depth_sensor.add_video_stream(_video_stream(
            rs, rs.stream.depth, 0, rs.format.z16, 2,
            _intrinsics(rs, DEPTH_W, DEPTH_H, DEPTH_FX, DEPTH_FY, DEPTH_PPX, DEPTH_PPY)))
        self.depth_sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS_M)
        self.colour_profile = self.colour_sensor.add_video_stream(_video_stream(
            rs, rs.stream.color, 1, getattr(rs.format, colour_format), COLOUR_BPP[colour_format],
            _intrinsics(rs, COLOUR_W, COLOUR_H, COLOUR_FX, COLOUR_FY, COLOUR_PPX, COLOUR_PPY)))
        extrinsics = rs.extrinsics()
        extrinsics.rotation, extrinsics.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
        self.depth_profile.register_extrinsics_to(self.colour_profile, extrinsics)
        self._buffers: list[np.ndarray] = []    # the SDK reads the pixels later: keep them alive

    def start(self, depth_sink, colour_sink) -> None:
        self.depth_sensor.open(self.depth_profile)
        self.colour_sensor.open(self.colour_profile)
        self.depth_sensor.start(depth_sink)
        self.colour_sensor.start(colour_sink)

    def push(self, index: int) -> None:
        rs = self.rs
        stamp_ms = 1000.0 * (index + 1) / FPS
        colour = colour_image(index)
        if self.colour_format == "bgr8":
            colour = np.ascontiguousarray(colour[..., ::-1])
        elif self.colour_format == "yuyv":
            colour = np.ascontiguousarray(colour[..., :2])
        for sensor, profile, pixels, bpp in ((self.depth_sensor, self.depth_profile, depth_image(), 2),
                                             (self.colour_sensor, self.colour_profile, colour,
                                              COLOUR_BPP[self.colour_format])):
            self._buffers.append(pixels)
            frame = rs.software_video_frame()
            frame.pixels, frame.bpp, frame.stride = pixels, bpp, pixels.shape[1] * bpp
            frame.timestamp, frame.domain, frame.frame_number = stamp_ms, rs.timestamp_domain.hardware_clock, index
            frame.profile = profile.as_video_stream_profile()
            if sensor is self.depth_sensor:
                frame.depth_units = DEPTH_UNITS_M
            sensor.on_video_frame(frame)

    def stop(self) -> None:
        for sensor in (self.depth_sensor, self.colour_sensor):
            sensor.stop()
            sensor.close()


def write_recording(rs, path: str | Path, frames: int = FRAMES) -> None:
    """Record ``frames`` frames of the scene to ``path`` (``.db3`` from SDK 2.56 on, ``.bag`` before)."""
    camera = SoftwareCamera(rs)
    recorder = rs.recorder(str(path), camera.device)
    camera.start(rs.frame_queue(64), rs.frame_queue(64))
    for i in range(frames):
        camera.push(i)
        time.sleep(0.01)
    camera.stop()
    del recorder     # closes the file


if __name__ == "__main__":
    if not ctypes.util.find_library("usb-1.0"):
        import libusb_package

        ctypes.CDLL(str(libusb_package.get_library_path()), mode=ctypes.RTLD_GLOBAL)
    import pyrealsense2

    Path(sys.argv[1]).parent.mkdir(parents=True, exist_ok=True)
    write_recording(pyrealsense2, sys.argv[1])
