"""Intel RealSense on Zenoh: a live device or a recording (``.bag``; ``.db3`` from SDK 2.56 on) published as
the same ``RgbdFrame`` on the same key as the simulated camera (``keys.rgbd_frame(robot)``).

Each frameset's depth is aligned to the colour image (``rs.align(rs.stream.color)``) and scaled by the
depth sensor's ``get_depth_scale()`` (else the frame's units) into float32 metres, 0 kept as no return;
colour becomes RGB uint8; intrinsics come from the colour stream profile. The pose is a static mount
``rail_T_camera`` (default: the simulated platform camera's) at the latest rail position heard, as
:class:`~harvest.bridge.camera_node.SimCameraNode` places its camera.

Stamps: the SDK's ``get_timestamp()`` (ms) is used, in ns, when its domain is the host clock
(``system_time`` or ``global_time``) on a live device; otherwise (``hardware_clock``, and always for a
recording, whose times are of the session that recorded it) the host's ``time.time_ns()`` when the
frameset arrived. pyrealsense2 is imported lazily: the rest of the stack imports without it.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import threading
import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from harvest.bridge import keys
from harvest.bridge.bus import Bus
from harvest.bridge.camera_node import CaptureRefused, RailCamera
from harvest.core.header import Header
from harvest.perception.types import CameraModel, CaptureRequest, RgbdFrame

__all__ = [
    "RealSenseError", "RealSenseNotInstalled", "UnsupportedColourFormat", "RealSenseSource", "import_pyrealsense2",
    "default_rail_T_camera", "world_T_rail", "FramesetConverter", "RealSenseStream", "RealSenseCameraNode",
]

log = logging.getLogger(__name__)

INSTALL_HINT = "pyrealsense2 is not installed: pip install pyrealsense2 (or the project's [realsense] extra)"
#: Colour formats taken as they come, and the channel order that makes each RGB.
COLOUR_CHANNELS = {"rgb8": (0, 1, 2), "bgr8": (2, 1, 0), "rgba8": (0, 1, 2), "bgra8": (2, 1, 0)}
#: A live device's streams (both at this size, colour asked for in rgb8: the SDK converts from YUYV).
LIVE_WIDTH, LIVE_HEIGHT, LIVE_FPS = 640, 480, 30
#: How long one wait for a frameset lasts before the reader checks for close and for the end of a recording.
FRAME_WAIT_MS = 500
#: After a recording's playback says it has ended, how long a frameset still in the SDK is waited for.
END_DRAIN_MS = 1000
#: A triggered capture waits this long for a frameset that arrived after the request.
CAPTURE_WAIT_S = 2.0
#: SDK timestamp domains that are the host clock (ms since the epoch).
HOST_CLOCK_DOMAINS = ("system_time", "global_time")
RECORDING_SUFFIXES = (".bag", ".db3")


class RealSenseError(RuntimeError):
    """A RealSense source cannot be opened or read; ``source`` names it (a file, a serial, "device")."""

    def __init__(self, source: str, problem: str):
        self.source = source
        self.problem = problem
        super().__init__(f"{source}: {problem}")


class RealSenseNotInstalled(RealSenseError):
    """pyrealsense2 (or the libusb it links) cannot be imported."""


class UnsupportedColourFormat(RealSenseError):
    """The colour stream's pixel format is none of ``COLOUR_CHANNELS``."""


def _preload_libusb() -> None:
    """pyrealsense2 links libusb-1.0; load the ``libusb-package`` copy globally when the system has none
    (as :mod:`harvest.perception.open3d_loader` does for Open3D)."""
    if ctypes.util.find_library("usb-1.0"):
        return
    try:
        import libusb_package
    except ImportError:  # pragma: no cover - a declared dependency
        return
    path = libusb_package.get_library_path()
    if path is not None:
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


def import_pyrealsense2():
    """The ``pyrealsense2`` module, or RealSenseNotInstalled saying how to install it."""
    try:
        _preload_libusb()
        import pyrealsense2 as rs
    except ImportError as exc:
        raise RealSenseNotInstalled("pyrealsense2", f"{INSTALL_HINT} ({exc})") from None
    return rs


@dataclass(frozen=True, slots=True)
class RealSenseSource:
    """Where frames come from: a recording ``bag`` (played once, ``real_time`` at its recorded rate or as
    fast as it is read), else a live device (``serial``, or the first one connected)."""

    bag: str | None = None
    serial: str | None = None
    real_time: bool = True

    def describe(self) -> str:
        if self.bag is not None:
            return f"recording {self.bag}"
        return f"RealSense device {self.serial}" if self.serial else "RealSense device (the first connected)"


#: The default mount on the rail carriage, that of the simulated platform camera: 0.5 m ahead of the arm
#: base (``PipelineConfig.camera_offset_x_m``), 0.25 m into the aisle and 0.9 m up (``SimWorldConfig``),
#: optical axis +y into the row, image x along the rail, image y down (``sim.rgbd_camera.platform_camera_pose``).
#: Written out because the deployment path never imports ``sim``; ``tests/test_realsense_camera.py`` pins the
#: equality. A real robot gives its calibrated mount instead.
DEFAULT_RAIL_T_CAMERA = np.array([[1.0, 0.0, 0.0, 0.5],
                                  [0.0, 0.0, 1.0, -0.25],
                                  [0.0, -1.0, 0.0, 0.9],
                                  [0.0, 0.0, 0.0, 1.0]])


def default_rail_T_camera() -> np.ndarray:
    """A copy of ``DEFAULT_RAIL_T_CAMERA``."""
    return DEFAULT_RAIL_T_CAMERA.copy()


def world_T_rail(rail_position_m: float) -> np.ndarray:
    """The rail carriage's pose: the rail runs along world x from the origin."""
    pose = np.eye(4)
    pose[0, 3] = float(rail_position_m)
    return pose


def _name(value: Any) -> str:
    """``rs.format.rgb8`` -> ``"rgb8"`` (the enums print as ``format.rgb8``)."""
    return str(value).rpartition(".")[2]


class FramesetConverter:
    """pyrealsense2 framesets -> RgbdFrame: depth aligned to colour in float32 metres, colour RGB uint8,
    intrinsics from the colour profile. ``depth_scale_m``: metres per depth unit (None: each frame's units)."""

    def __init__(self, depth_scale_m: float | None = None, source: str = "RealSense"):
        self.rs = import_pyrealsense2()
        self.depth_scale_m = depth_scale_m
        self.source = source
        self._align = self.rs.align(self.rs.stream.color)

    def convert(self, frameset, world_T_camera: np.ndarray, stamp_ns: int, frame_id: str = "world") -> RgbdFrame:
        """One frameset (colour + depth) as an RgbdFrame stamped ``stamp_ns``, posed at ``world_T_camera``."""
        aligned = self._align.process(frameset)
        colour_frame, depth_frame = aligned.get_color_frame(), aligned.get_depth_frame()
        if not colour_frame or not depth_frame:
            raise RealSenseError(self.source, "a frameset without both a colour and a depth frame")
        profile = colour_frame.get_profile().as_video_stream_profile()
        fmt = _name(profile.format())
        if fmt not in COLOUR_CHANNELS:
            raise UnsupportedColourFormat(self.source, f"colour format {fmt} is not one of {sorted(COLOUR_CHANNELS)}")
        intr = profile.get_intrinsics()
        pixels = np.asanyarray(colour_frame.get_data())
        colour = np.ascontiguousarray(pixels.reshape(intr.height, intr.width, -1)[..., list(COLOUR_CHANNELS[fmt])],
                                      dtype=np.uint8)
        scale = self.depth_scale_m if self.depth_scale_m is not None else depth_frame.get_units()
        raw = np.asanyarray(depth_frame.get_data()).reshape(intr.height, intr.width)
        depth = (raw.astype(np.float32) * np.float32(scale)).astype(np.float32)   # 0 stays 0: no return
        header = Header(int(stamp_ns), frame_id)
        camera = CameraModel(header, intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy,
                             np.asarray(world_T_camera, np.float64))
        return RgbdFrame(header, camera, colour, depth)


def frameset_stamp_ns(frameset, arrival_ns: int, recording: bool) -> int:
    """The SDK timestamp in ns when it is the host clock on a live device, else ``arrival_ns`` (see module)."""
    if not recording and _name(frameset.get_frame_timestamp_domain()) in HOST_CLOCK_DOMAINS:
        return int(round(frameset.get_timestamp() * 1e6))
    return int(arrival_ns)


class RealSenseStream:
    """An open pipeline on a device or a recording: framesets one at a time, the end of a recording told
    apart from a slow frame. Opening checks the source and its streams (RealSenseError naming it)."""

    def __init__(self, source: RealSenseSource):
        rs = self.rs = import_pyrealsense2()
        self.source = source
        self.name = source.bag if source.bag is not None else (source.serial or "device")
        config = rs.config()
        if source.bag is not None:
            if not os.path.isfile(source.bag):
                raise RealSenseError(source.bag, "no such recording file")
            if not source.bag.endswith(RECORDING_SUFFIXES):
                raise RealSenseError(source.bag, f"not a RealSense recording (expected {' or '.join(RECORDING_SUFFIXES)})")
            config.enable_device_from_file(source.bag, repeat_playback=False)
        else:
            if source.serial:
                config.enable_device(source.serial)
            config.enable_stream(rs.stream.depth, LIVE_WIDTH, LIVE_HEIGHT, rs.format.z16, LIVE_FPS)
            config.enable_stream(rs.stream.color, LIVE_WIDTH, LIVE_HEIGHT, rs.format.rgb8, LIVE_FPS)
        self._pipeline = rs.pipeline()
        try:
            profile = self._pipeline.start(config)
        except RuntimeError as exc:
            what = "not a readable RealSense recording" if source.bag is not None else \
                f"no {source.describe()} could be started (is one connected?)"
            raise RealSenseError(self.name, f"{what}: {exc}") from None
        try:
            self.playback = profile.get_device().as_playback() if source.bag is not None else None
            if self.playback is not None:
                self.playback.set_real_time(source.real_time)
                self.playback.pause()    # until the node knows where the camera stands
            streams = {_name(s.stream_type()): s for s in profile.get_streams()}
            for needed in ("depth", "color"):
                if needed not in streams:
                    raise RealSenseError(self.name, f"no {needed} stream (has {sorted(streams)})")
            fmt = _name(streams["color"].format())
            if fmt not in COLOUR_CHANNELS:
                raise UnsupportedColourFormat(self.name, f"colour format {fmt} is not one of {sorted(COLOUR_CHANNELS)}")
            try:
                self.depth_scale_m: float | None = profile.get_device().first_depth_sensor().get_depth_scale()
            except RuntimeError:   # no depth-sensor extension: each frame's own units
                self.depth_scale_m = None
        except BaseException:
            self._pipeline.stop()
            raise
        self._stopped = False

    @property
    def recording(self) -> bool:
        return self.playback is not None

    def resume(self) -> None:
        if self.playback is not None:
            self.playback.resume()

    def ended(self) -> bool:
        """A resumed recording played to its end: no longer playing (a live device never ends)."""
        return self.playback is not None and self.playback.current_status() != self.rs.playback_status.playing

    def next(self, timeout_ms: int = FRAME_WAIT_MS):
        """The next frameset, or None when none came within ``timeout_ms``."""
        ok, frames = self._pipeline.try_wait_for_frames(timeout_ms)
        return frames if ok else None

    def close(self) -> None:
        if not self._stopped:
            self._stopped = True
            try:
                self._pipeline.stop()
            except RuntimeError:   # already stopped by the end of the recording
                pass


class RealSenseCameraNode(RailCamera):
    """A RealSense camera on Zenoh, publishing ``RgbdFrame`` on ``keys.rgbd_frame(robot)`` like SimCameraNode.

    Streaming: every frameset, once the rail position is known (a recording waits paused until then).
    Triggered: serves ``camera/capture`` as the sim camera does (the same position check), publishing the
    first frameset that arrived after the request. At the end of a recording the node stops: ``finished``
    is set and ``reason`` says why (also set, with ``failed``, when reading fails).
    """

    def __init__(self, bus: Bus, source: RealSenseSource | RealSenseStream, robot: str = keys.DEFAULT_ROBOT,
                 rail_T_camera: np.ndarray | None = None, trigger: bool = False, state_timeout_s: float = 5.0,
                 rail_position_m: float | None = None):
        self.stream = source if isinstance(source, RealSenseStream) else RealSenseStream(source)
        try:
            self.rail_T_camera = default_rail_T_camera() if rail_T_camera is None else np.asarray(rail_T_camera, float)
            self.converter = FramesetConverter(self.stream.depth_scale_m, self.stream.name)
        except BaseException:
            self.stream.close()
            raise
        self.trigger = trigger
        self.finished = threading.Event()
        self.failed = False
        self.reason = ""
        self.frames_published = 0
        self._stop = threading.Event()
        self._latest: tuple[int, Any] | None = None     # (arrival ns, frameset) in triggered mode
        self._arrived = threading.Condition()
        super().__init__(bus, float(self.rail_T_camera[0, 3]), robot, trigger, state_timeout_s, rail_position_m)
        self._thread = threading.Thread(target=self._read, name="realsense-camera", daemon=True)
        self._thread.start()

    def camera_pose(self, rail_position_m: float) -> np.ndarray:
        """world_T_camera at a rail position: the carriage's pose times the static mount."""
        return world_T_rail(rail_position_m) @ self.rail_T_camera

    def _read(self) -> None:
        name = self.stream.name
        try:
            with self._rail_seen:     # no pose without a rail position: a recording waits paused
                while self._rail is None and not self._stop.is_set():
                    self._rail_seen.wait(FRAME_WAIT_MS / 1e3)
            self.stream.resume()
            while not self._stop.is_set():
                frames = self.stream.next()
                if frames is None:
                    if not self.stream.ended():
                        continue
                    frames = self.stream.next(END_DRAIN_MS)   # the SDK's syncer may still hold the last one
                    if frames is None:
                        self._finish(f"{name}: end of the recording after {self.frames_published} frames")
                        return
                arrival = time.time_ns()
                if self.trigger:
                    with self._arrived:
                        self._latest = (arrival, frames)
                        self._arrived.notify_all()
                    continue
                stamp = frameset_stamp_ns(frames, arrival, self.stream.recording)
                frame = self.converter.convert(frames, self.camera_pose(self._rail), stamp)
                self.bus.publish(self.key, frame)
                self.frames_published += 1
        except Exception as exc:  # a bad frame, a device unplugged, the bus closed under us
            if not self._stop.is_set():
                self._finish(f"{name}: {type(exc).__name__}: {exc}", failed=True)

    def _finish(self, reason: str, failed: bool = False) -> None:
        self.reason, self.failed = reason, failed
        (log.error if failed else log.info)("camera stopped: %s", reason)
        self.stream.close()
        self.finished.set()
        with self._arrived:
            self._arrived.notify_all()

    def _take(self, request: CaptureRequest) -> Sequence[RgbdFrame]:
        asked = time.time_ns()
        with self._arrived:
            self._arrived.wait_for(lambda: self.finished.is_set() or
                                   (self._latest is not None and self._latest[0] >= asked), CAPTURE_WAIT_S)
            latest = self._latest
        if latest is None or latest[0] < asked:
            raise CaptureRefused(self.reason if self.finished.is_set() else
                                 f"no frame from {self.stream.name} in {CAPTURE_WAIT_S:g} s")
        arrival, frames = latest
        stamp = max(frameset_stamp_ns(frames, arrival, self.stream.recording), request.header.stamp_ns)
        frame = self.converter.convert(frames, self.camera_pose(self._rail), stamp)
        self.frames_published += 1
        return [frame]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.stream.close()
        super().close()
