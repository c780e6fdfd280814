"""The scan with perception and mapping on other nodes: a triggered camera (`harvest node camera`), a
perception node and a mapping node, reached over Zenoh; the planner node runs the rest of the job.

Per scan position the platform moves, the camera is asked for its frames there (``camera/capture``: one
per camera of its rig), and the scan waits for each frame's labelled cloud and for a map that holds them (stamped at least the frame's
stamp). The frames, clouds and the final map are what the in-process scan makes of the same frames.
"""
from __future__ import annotations

import threading
import time

import numpy as np

from harvest.app.pipeline import HarvestPipeline, PipelineError, ScanOutcome
from harvest.bridge import keys
from harvest.bridge.bus import Bus, TransportError
from harvest.core.header import Header
from harvest.mapping.types import ObstacleMap
from harvest.perception.types import CaptureReply, CaptureRequest, LabelledCloud


class StageTimeout(PipelineError):
    """A remote stage did not answer in time; names which and for which frame."""


class RemoteStages:
    """``scanner`` for HarvestPipeline: the scan through the camera, perception and mapping nodes."""

    def __init__(self, bus: Bus, robot: str = keys.DEFAULT_ROBOT, timeout_s: float = 30.0):
        self.bus = bus
        self.robot = robot
        self.timeout_s = timeout_s
        self._cond = threading.Condition()
        self._clouds: dict[int, tuple[int, float]] = {}     # frame stamp → (points, arrival perf time)
        self._map: ObstacleMap | None = None
        self._map_at = 0.0
        self._subs = [bus.subscribe(keys.labelled_cloud(robot), self._on_cloud),
                      bus.subscribe(keys.obstacle_map(robot), self._on_map)]

    def _on_cloud(self, cloud: LabelledCloud) -> None:
        with self._cond:
            self._clouds[cloud.header.stamp_ns] = (len(cloud), time.perf_counter())
            self._cond.notify_all()

    def _on_map(self, omap: ObstacleMap) -> None:
        with self._cond:
            if self._map is None or omap.header.stamp_ns >= self._map.header.stamp_ns:
                self._map, self._map_at = omap, time.perf_counter()
            self._cond.notify_all()

    def _wait(self, ready, what: str):
        with self._cond:
            if not self._cond.wait_for(ready, self.timeout_s):
                raise StageTimeout(f"{what} within {self.timeout_s:.0f} s")
            return ready()

    def capture(self, camera_x: float) -> CaptureReply:
        try:
            reply = self.bus.request(keys.camera_capture(self.robot),
                                     CaptureRequest(Header(time.time_ns(), "world"), camera_x), self.timeout_s)
        except TransportError as exc:
            raise StageTimeout(f"no camera answered at {keys.camera_capture(self.robot)}: {exc}") from None
        if not reply.ok:
            raise PipelineError(f"the camera refused a frame at x={camera_x:.3f} m: {reply.reason}")
        return reply

    def __call__(self, pipeline: HarvestPipeline, x_range: tuple[float, float]) -> ScanOutcome:
        c = pipeline.config
        xs = pipeline.scan_positions(x_range)
        per_frame, map_s, points, frames = [], 0.0, 0, 0
        omap = None
        for x in xs:
            pipeline.move_rail(float(x))
            t0 = time.perf_counter()
            reply = self.capture(float(x) + c.camera_offset_x_m)
            last = reply.frame_stamp_ns
            for stamp in range(last - max(reply.frames, 1) + 1, last + 1):   # a rig: one frame per camera
                n, cloud_at = self._wait(lambda: self._clouds.get(stamp),
                                         f"no labelled cloud of frame {stamp} from the perception node")
                per_frame.append(cloud_at - t0)
                points += n
                frames += 1
            omap = self._wait(lambda: self._map if self._map is not None and self._map.header.stamp_ns >= last
                              else None, f"no map holding frame {last} from the mapping node")
            map_s += max(0.0, self._map_at - cloud_at)
        if omap is None:
            raise PipelineError(f"the scan of {x_range} has no positions")
        return ScanOutcome(frames, points, 1e3 * float(np.median(per_frame)), 1e3 * map_s, omap)

    def close(self) -> None:
        for sub in self._subs:
            sub.close()
