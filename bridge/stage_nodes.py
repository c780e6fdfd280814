"""Perception and mapping as Zenoh nodes, each its own process (`harvest node perception|mapping`).

* PerceptionNode: every RGB-D frame on ``camera/rgbd_frame`` → the RGB-D cloud, segmented → one
  LabelledCloud on ``perception/labelled_cloud`` (stamped with the frame's stamp). Frames arrive
  drop-oldest (the camera QoS): a slow segmenter skips frames rather than falling behind.
* MappingNode: every LabelledCloud, in order, into one ObstacleMapBuilder; after the clouds that have
  arrived are in, the map is rebuilt and published on ``mapping/obstacle_map``, stamped with its newest
  cloud's stamp, so a commander knows which frames a map holds. One map per node lifetime (a static row).

A message the stage refuses (a cloud not in the world frame, a frame the segmenter cannot read) is logged
and counted (``refused``); the node goes on.
"""
from __future__ import annotations

import logging
import queue
import threading
import time

from harvest.bridge import keys
from harvest.bridge.bus import Bus
from harvest.mapping.obstacle_map_builder import MapBuilderConfig, ObstacleMapBuilder
from harvest.perception.rgbd_cloud import RgbdCloudConfig, rgbd_to_cloud
from harvest.perception.segmentation import Segmenter
from harvest.perception.segmenters import make_segmenter
from harvest.perception.types import LabelledCloud, RgbdFrame

log = logging.getLogger(__name__)


class PerceptionNode:
    """Segments each camera frame it receives and publishes the labelled cloud."""

    def __init__(self, bus: Bus, robot: str = keys.DEFAULT_ROBOT, cloud: RgbdCloudConfig = RgbdCloudConfig(),
                 segmenter: Segmenter | None = None):
        self.bus = bus
        self.cloud_config = cloud
        self.segmenter = segmenter if segmenter is not None else make_segmenter()
        self.out_key = keys.labelled_cloud(robot)
        self.frames = 0
        self.refused = 0
        self._sub = bus.subscribe(keys.rgbd_frame(robot), self._on_frame)

    def _on_frame(self, frame: RgbdFrame) -> None:
        try:
            cloud = self.segmenter.segment(rgbd_to_cloud(frame, self.cloud_config))
        except Exception as exc:   # a frame the stage cannot use: say so, keep going
            self.refused += 1
            log.warning("perception refused frame %d: %s: %s", frame.header.stamp_ns, type(exc).__name__, exc)
            return
        self.bus.publish(self.out_key, cloud)
        self.frames += 1

    def close(self) -> None:
        self._sub.close()


class MappingNode:
    """Fuses every labelled cloud into one map and publishes it after each batch of arrivals."""

    def __init__(self, bus: Bus, robot: str = keys.DEFAULT_ROBOT, config: MapBuilderConfig = MapBuilderConfig()):
        self.bus = bus
        self.builder = ObstacleMapBuilder(config)
        self.out_key = keys.obstacle_map(robot)
        self.clouds = 0
        self.refused = 0
        self._queue: queue.Queue[LabelledCloud | None] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="mapping", daemon=True)
        self._thread.start()
        # Clouds are stage data (reliable, in order): the Zenoh callback only queues, the fusion runs here.
        self._sub = bus.subscribe(keys.labelled_cloud(robot), self._queue.put)

    def _run(self) -> None:
        newest = None
        while True:
            cloud = self._queue.get()
            if cloud is None:
                return
            batch = [cloud]
            while True:            # take what else has arrived: one rebuild for all of it
                try:
                    nxt = self._queue.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    return
                batch.append(nxt)
            for c in batch:
                try:
                    self.builder.insert(c)
                except Exception as exc:
                    self.refused += 1
                    log.warning("mapping refused cloud %d: %s: %s", c.header.stamp_ns, type(exc).__name__, exc)
                    continue
                self.clouds += 1
                newest = c.header.stamp_ns if newest is None else max(newest, c.header.stamp_ns)
            if newest is None:
                continue
            t0 = time.perf_counter()
            omap = self.builder.build(newest)
            log.info("map of %d clouds: %d fruit, %d stems (built in %.0f ms)", self.clouds, len(omap.fruit),
                     len(omap.stems), 1e3 * (time.perf_counter() - t0))
            try:
                self.bus.publish(self.out_key, omap)
            except Exception as exc:   # the bus closed under us
                log.debug("mapping stopped: %s", exc)
                return

    def close(self) -> None:
        self._sub.close()
        self._queue.put(None)
        self._thread.join(timeout=10.0)
