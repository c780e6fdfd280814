"""Cameras on Zenoh: a simulated camera node that streams frames from where the platform is, and the
client side that waits for the first frame taken after the platform came to rest."""
from __future__ import annotations

import logging
import threading
import time

from harvest.bridge import keys
from harvest.bridge.bus import Bus, TransportTimeout
from harvest.control.types import JointState
from harvest.perception.types import RgbdFrame

log = logging.getLogger(__name__)


class SimCameraNode:
    """Publishes ``world.capture`` frames at ``rate_hz`` from the rail position it hears on the rail state."""

    def __init__(self, bus: Bus, world, camera_offset_x_m: float, robot: str = keys.DEFAULT_ROBOT,
                 rate_hz: float = 4.0):
        self.bus = bus
        self.world = world
        self.offset = camera_offset_x_m
        self.key = keys.rgbd_frame(robot)
        self.rate_hz = rate_hz
        self._rail: float | None = None
        self._stop = threading.Event()
        self._sub = bus.subscribe(keys.rail(robot).state, self._on_rail)
        self._thread = threading.Thread(target=self._loop, name="sim-camera", daemon=True)
        self._thread.start()

    def _on_rail(self, state: JointState) -> None:
        self._rail = float(state.position[0])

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
        self._thread.join(timeout=5.0)
        self._sub.close()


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
