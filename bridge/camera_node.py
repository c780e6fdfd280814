"""Cameras on Zenoh: what platform camera nodes share (rail position, capture service), a simulated camera
node (streaming, or triggered by capture requests), and the client side that waits for the first streamed
frame taken after the platform came to rest. The RealSense node is :mod:`harvest.bridge.realsense_node`."""
from __future__ import annotations

import logging
import threading
import time
from typing import Sequence

from harvest.bridge import keys
from harvest.bridge.bus import Bus, TransportTimeout
from harvest.control.types import JointState
from harvest.core.header import Header
from harvest.perception.types import CaptureReply, CaptureRequest, RgbdFrame

log = logging.getLogger(__name__)


#: A triggered camera refuses a capture when the measured rail position is farther than this from where
#: the commander expects it (the platform not yet there): the same 1 cm as ZenohCamera's check.
POSITION_TOLERANCE_M = 0.01


class CaptureRefused(RuntimeError):
    """A camera cannot take the frames of an accepted request (no frame came, the recording ended); the
    text is the CaptureReply's reason."""


class RailCamera:
    """What every platform camera node shares: the rail position it hears (``keys.rail(robot).state``) and,
    when triggered, the ``camera/capture`` service that checks the camera stands where the commander
    expects before a subclass takes the frames (:meth:`_take`) that are published on the frame key.

    Subclasses set their own attributes before calling ``__init__`` (the service may answer at once).
    ``rail_position_m`` fixes the rail position instead (a camera on a bench, no rail node): nothing is heard.
    """

    def __init__(self, bus: Bus, camera_offset_x_m: float, robot: str, trigger: bool, state_timeout_s: float,
                 rail_position_m: float | None = None):
        self.bus = bus
        self.offset = camera_offset_x_m
        self.key = keys.rgbd_frame(robot)
        self.state_timeout_s = state_timeout_s
        self._rail: float | None = None if rail_position_m is None else float(rail_position_m)
        self._rail_seen = threading.Condition()
        self._capture_lock = threading.Lock()     # one capture at a time (the sim: its noise draws stay in order)
        self._sub = bus.subscribe(keys.rail(robot).state, self._on_rail) if rail_position_m is None else None
        self._service = bus.serve(keys.camera_capture(robot), self._on_capture, on_bad_request=self._refuse) \
            if trigger else None

    def _on_rail(self, state: JointState) -> None:
        with self._rail_seen:
            self._rail = float(state.position[0])
            self._rail_seen.notify_all()

    def _refuse(self, problem: str) -> CaptureReply:
        return CaptureReply(Header(time.time_ns(), "world"), False, 0, 0.0, f"bad request: {problem}")

    def _take(self, request: CaptureRequest) -> Sequence[RgbdFrame]:
        """The frames of one accepted capture request (at least one), not yet published."""
        raise NotImplementedError

    def _on_capture(self, request: CaptureRequest) -> CaptureReply:
        with self._rail_seen:
            self._rail_seen.wait_for(lambda: self._rail is not None, self.state_timeout_s)
            rail = self._rail
        if rail is None:
            return CaptureReply(Header(time.time_ns(), "world"), False, 0, request.camera_x,
                                f"no rail state heard in {self.state_timeout_s:.0f} s: camera pose unknown")
        here = rail + self.offset
        if abs(here - request.camera_x) > POSITION_TOLERANCE_M:
            return CaptureReply(Header(time.time_ns(), "world"), False, 0, here,
                                f"camera at x={here:.3f} m, asked for x={request.camera_x:.3f} m "
                                f"(tolerance {POSITION_TOLERANCE_M} m)")
        with self._capture_lock:
            try:
                frames = self._take(request)
            except CaptureRefused as exc:
                return CaptureReply(Header(time.time_ns(), "world"), False, 0, here, str(exc))
            for frame in frames:
                self.bus.publish(self.key, frame)
        return CaptureReply(Header(time.time_ns(), "world"), True, frames[-1].header.stamp_ns, request.camera_x, "",
                            len(frames))

    def close(self) -> None:
        if self._service is not None:
            self._service.close()
        if self._sub is not None:
            self._sub.close()


class SimCameraNode(RailCamera):
    """A simulated platform camera on Zenoh, streaming or triggered.

    Streaming (``trigger=False``): publishes ``world.capture`` frames at ``rate_hz`` from the rail position
    it hears on the rail state. Triggered: serves ``camera/capture``; each CaptureRequest gets the scan
    rig's frames (``world.capture_all``: one per camera height), published on the frame key, rendered at the requested camera x once the measured rail position agrees
    within ``POSITION_TOLERANCE_M`` (as the demo's in-process camera renders where the commander stands
    the platform), and a CaptureReply naming its stamp. Triggered frames are the scan's frames only, so a
    perception node downstream fuses no frame taken on the move.
    """

    def __init__(self, bus: Bus, world, camera_offset_x_m: float, robot: str = keys.DEFAULT_ROBOT,
                 rate_hz: float = 4.0, trigger: bool = False, state_timeout_s: float = 5.0):
        self.world = world
        self.rate_hz = rate_hz
        self._stop = threading.Event()
        super().__init__(bus, camera_offset_x_m, robot, trigger, state_timeout_s)
        self._thread = None if trigger else threading.Thread(target=self._loop, name="sim-camera", daemon=True)
        if self._thread is not None:
            self._thread.start()

    def _take(self, request: CaptureRequest) -> Sequence[RgbdFrame]:
        stamp = max(time.time_ns(), request.header.stamp_ns)
        return self.world.capture_all(request.camera_x, stamp)   # one per camera of the scan rig

    def _loop(self) -> None:
        while not self._stop.wait(1.0 / self.rate_hz):
            if self._rail is None:
                continue
            try:
                self.bus.publish(self.key, self.world.capture(self._rail + self.offset, time.time_ns()))
            except Exception as exc:  # the bus closed under us
                log.debug("camera stopped: %s", exc)
                return

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        super().close()


class ZenohCamera:
    """``capture(camera_x, stamp_ns)`` for HarvestPipeline: the first frame stamped after ``stamp_ns``.

    ``camera_x`` is where the pipeline expects the camera; a frame taken elsewhere (the platform not
    yet there) is refused with TransportTimeout once ``timeout_s`` passes.
    """

    def __init__(self, bus: Bus, robot: str = keys.DEFAULT_ROBOT, timeout_s: float = 10.0,
                 position_tolerance_m: float = 0.01):
        self.timeout_s = timeout_s
        self.tolerance = position_tolerance_m
        self.key = keys.rgbd_frame(robot)
        self._latest: RgbdFrame | None = None
        self._cond = threading.Condition()
        bus.subscribe(self.key, self._on_frame)

    def _on_frame(self, frame: RgbdFrame) -> None:
        with self._cond:
            self._latest = frame
            self._cond.notify_all()

    def capture(self, camera_x: float, stamp_ns: int) -> RgbdFrame:
        deadline = time.monotonic() + self.timeout_s
        with self._cond:
            while True:
                f = self._latest
                if f is not None and f.header.stamp_ns >= stamp_ns and \
                        abs(f.camera.world_T_camera[0, 3] - camera_x) <= self.tolerance:
                    return f
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TransportTimeout(self.key, f"no frame from camera x={camera_x:.3f} m after the request",
                                           self.timeout_s)
                self._cond.wait(left)
