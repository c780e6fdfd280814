"""Maps as the robot would perceive them: a generated row sensed along the rail, segmented, fused.

`--map perceived` in the planner bench and the azimuth study plans on these instead of the row's true
primitives, so perception and mapping errors show in Suc_Goal, success rates and paths. The scan is the
pipeline's (`HarvestPipeline.scan`): one platform-camera frame every ``scan_step_m`` along the row and its
margins, each segmented by the colour segmenter and fused by the map builder.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest.sim.world import SimWorldConfig

__all__ = ["MAP_SOURCES", "SensingConfig", "SensedRow", "sense_row", "match_targets"]

MAP_SOURCES = ("truth", "perceived")


@dataclass(frozen=True, slots=True)
class SensingConfig:
    """How a row is sensed; the defaults are the demo pipeline's and the simulated world's.

    ``camera_heights_m``: a frame from each height at every stop; the default is the demo robot's scan rig
    (``SimWorldConfig.scan_heights_m``). With one height (0.9 m) the approach corridors of fruit near the
    top and bottom of the view pass through space the camera never sees, which the unknown-is-obstacle
    policy blocks.
    """

    scan_step_m: float = 0.35
    scan_margin_m: float = 0.25
    camera_y_m: float = -0.25
    camera_heights_m: tuple[float, ...] = SimWorldConfig().scan_heights_m
    camera: object = None            # RgbdCameraConfig; None = its defaults
    cloud: object = None             # RgbdCloudConfig; None = its defaults
    mapping: object = None           # MapBuilderConfig; None = its defaults


@dataclass(frozen=True)
class SensedRow:
    """The perceived map of a row, what the camera saw of each fruit, and the per-frame fusion times."""

    obstacle_map: object             # ObstacleMap
    visible_fruit: frozenset[int]    # true fruit instances seen with enough pixels (fruit_truth.visible_fruit)
    frames: int
    fusion_ms: tuple[float, ...]


def sense_row(row, rng: np.random.Generator, config: SensingConfig = SensingConfig(),
              progress=None) -> SensedRow:
    """Scan ``row`` with the simulated RGB-D camera (noise from ``rng``) and fuse it into an ObstacleMap."""
    import time

    from harvest.experiments.fruit_truth import visible_fruit
    from harvest.mapping.obstacle_map_builder import MapBuilderConfig, ObstacleMapBuilder
    from harvest.perception.colour_segmenter import ColourSegmenter
    from harvest.perception.rgbd_cloud import RgbdCloudConfig, rgbd_to_cloud
    from harvest.sim.rgbd_camera import RgbdCameraConfig, RgbdScene, SimRgbdCamera, platform_camera_pose

    c = config
    scene = RgbdScene(row)
    camera = SimRgbdCamera(c.camera if c.camera is not None else RgbdCameraConfig())
    cloud_config = c.cloud if c.cloud is not None else RgbdCloudConfig()
    builder = ObstacleMapBuilder(c.mapping if c.mapping is not None else MapBuilderConfig())
    segmenter = ColourSegmenter()
    xs = np.arange(row.x_range[0] - c.scan_margin_m, row.x_range[1] + c.scan_margin_m + 1e-9, c.scan_step_m)
    poses = [(float(x), float(z)) for x in xs for z in c.camera_heights_m]
    seen: set[int] = set()
    fusion = []
    for i, (x, z) in enumerate(poses):
        render = camera.render(scene, platform_camera_pose(x, c.camera_y_m, z), i, rng)
        seen |= visible_fruit([render])
        cloud = segmenter.segment(rgbd_to_cloud(render.frame, cloud_config))
        t0 = time.perf_counter()
        builder.insert(cloud)
        fusion.append(1e3 * (time.perf_counter() - t0))
        if progress:
            progress(i + 1, len(poses))
    return SensedRow(builder.build(0), frozenset(seen), len(poses), tuple(fusion))


def match_targets(map_fruit, true_fruit) -> dict[int, object]:
    """For each true fruit index, the map fruit the robot would target for it (one-to-one, as the fruit
    metrics match them); true fruit the map missed are absent."""
    from harvest.experiments.fruit_truth import match_fruit

    m = match_fruit(list(map_fruit), list(true_fruit))
    return {t: map_fruit[k] for k, t in m.pairs}


#: An unexplained obstacle counts as blocked when at least this share of its surface samples is covered.
BLOCKED_MIN_SHARE = 0.95


def unexplained_obstacles_blocked(scene, row, resolution: float) -> tuple[float, dict[str, float]]:
    """The share of the row's clutter obstacles (those fitting rejects: stubs, a stray wire, a box; see
    :mod:`harvest.sim.clutter`) that the collision world ``scene`` blocks, and each one's covered share of
    surface samples. A sample is covered when the world's volume holds a point within one map cell of it
    (its cell or one of the 26 round it): an occupancy map resolves surfaces to a cell, and a cell a
    surface only clips can be cleared by a beam through its empty part. 1.0 when the row has none."""
    offsets = resolution * np.stack(np.meshgrid(*([np.arange(-1, 2)] * 3), indexing="ij"), -1).reshape(-1, 3)
    covered = {}
    for name, points in row.unexplained_obstacles():
        near = scene.contains((points[:, None, :] + offsets[None]).reshape(-1, 3)).reshape(len(points), -1)
        covered[name] = float(np.mean(near.any(axis=1)))
    if not covered:
        return 1.0, covered
    return float(np.mean([v >= BLOCKED_MIN_SHARE for v in covered.values()])), covered
