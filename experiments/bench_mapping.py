"""`harvest bench mapping`: a seeded demo row scanned along the rail, fused, and scored against the truth.

The row is the demo's (``demo_world(seed, fruit)``) with clutter added; the platform camera takes a frame every ``scan step``
along it, chosen from the camera's horizontal field of view so that each fruit is seen in about ``--views``
frames: step = footprint / views, footprint = 2 · d · tan(FOV/2) at the row's distance d from the camera.
Each frame goes RGB-D → cloud (``PipelineConfig().cloud``) → the ``--segmenter`` → ``ObstacleMapBuilder``.

Definitions:
- ``fusion_frame_ms``: wall time of ``ObstacleMapBuilder.insert`` of one segmented cloud (OctoMap update of
  every point plus the builder's bookkeeping), one core. ``fusion_full_frame_ms`` (extra): the same for a
  full 640×480 cloud, every pixel with a return (the scan's middle frame with its no-return pixels given a
  return at ``FULL_FRAME_WALL_M`` = 1.5 m depth), fused into the scanned map.
- Fruit metrics (``fruit_precision``, ``fruit_recall``, ``fruit_centre_error_m``, ``fruit_side_accuracy``,
  ``stem_radius_error_m``): ``harvest.experiments.fruit_truth.fruit_metrics`` (Hungarian matching, recall
  over the fruit visible in some frame), see that module.
- ``map_precision``: over the occupied leaves labelled hard (FRUIT, STEM, WIRE: what the collision world
  keeps hard), the share whose cube meets the true hard geometry within half a cell: the true signed distance
  (``CropRow.hard_distance``: stems, wires, fruit cylinders, clutter) at the leaf centre ≤ √3/2 · size + res/2.
  ``map_precision_all_cells`` (extra): the same over every occupied leaf (leaves and background included).
- ``map_recall``: over the true hard surface seen in at least one frame — the pixels with a depth return whose
  noise-free back-projection lies within 2 mm of hard truth, voxelised at the map resolution — the share of
  those cells within half a cell of an occupied cell (the cell or a neighbour half a cell away along an axis).
- ``unexplained_obstacles_blocked``: the row carries clutter (``sim/clutter.py``: two stem stubs, a loose
  wire, a box, all of which fitting rejects); the share of them the collision world of the map (the
  pipeline's ``CollisionScene``) blocks, by ``perceived_maps.unexplained_obstacles_blocked`` (≥ 95 % of an
  obstacle's surface samples within one cell of the world's volume); per obstacle in
  ``unexplained_obstacles`` (extra).
- ``octree_leaves``: leaves of the final OcTree (free and occupied, after pruning).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

#: Depth (m from the camera) given to no-return pixels for the full-frame timing: the dense foliage of the
#: next row behind this one. ASSUMPTION (a wall at 2.5 m, the cloud's depth limit, quadruples the free volume).
FULL_FRAME_WALL_M = 1.5
#: Back-projected truth within this distance (m) of hard geometry counts as seen hard surface.
TRUTH_SURFACE_TOL_M = 0.002


def scan_step(camera_config, row_distance_m: float, views: int) -> float:
    """Rail step (m) so that a point on the row is in about ``views`` frames."""
    footprint = 2.0 * row_distance_m * (0.5 * camera_config.width) / camera_config.fx
    return footprint / views


def _stats(values) -> dict:
    if not len(values):
        return {"median": None, "p95": None}
    return {"median": float(np.median(values)), "p95": float(np.percentile(values, 95))}


def _truth_surface(render, row, res: float) -> np.ndarray:
    """Cell keys (K, 3) of the hard truth surface a render saw (pixels with a return)."""
    cam = render.frame.camera
    seen = (render.frame.depth > 0) & (render.true_depth > 0)
    v, u = np.nonzero(seen)
    z = render.true_depth[v, u].astype(np.float64)
    pc = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], axis=1)
    world = pc @ cam.world_T_camera[:3, :3].T + cam.world_T_camera[:3, 3]
    hard = row.hard_distance(world) <= TRUTH_SURFACE_TOL_M
    return np.unique(np.floor(world[hard] / res).astype(np.int64), axis=0)


def _map_scores(fusion, cells, row, truth_keys: np.ndarray) -> dict:
    from harvest.perception.types import Label

    res = fusion.config.resolution_m
    if len(cells):
        ok = row.hard_distance(cells.centres) <= 0.5 * np.sqrt(3.0) * cells.sizes + 0.5 * res
        hard = np.isin(cells.labels, [Label.FRUIT, Label.STEM, Label.WIRE])
        precision = float(ok[hard].mean()) if hard.any() else None
        precision_all = float(ok.mean())
    else:
        precision = precision_all = None
    recall = None
    if len(truth_keys):
        centres = (truth_keys + 0.5) * res
        hit = np.zeros(len(centres), bool)
        for off in [np.zeros(3)] + [s * 0.5 * res * e for e in np.eye(3) for s in (-1.0, 1.0)]:
            hit |= fusion.log_odds_at(centres + off) >= 0.0
        recall = float(hit.mean())
    return {"map_precision": precision, "map_recall": recall, "map_precision_all_cells": precision_all}


def _full_frame(frame):
    """The frame with every no-return pixel given a return at FULL_FRAME_WALL_M depth (never nearer than the
    row's farthest returns)."""
    from harvest.perception.types import RgbdFrame

    depth = frame.depth.copy()
    depth[depth == 0] = max(FULL_FRAME_WALL_M, float(depth.max()))
    return RgbdFrame(frame.header, frame.camera, frame.colour, depth)


def run_bench(seed: int = 101, views: int = 5, n_fruit: int = 6, progress=lambda line: None,
              segmenter: str | None = None, frames_done=None) -> dict:
    """Scan, fuse and score one seeded demo row (see the module docstring); ``progress(line)`` narrates, and
    ``frames_done(done, total)``, when given, counts the fused frames instead of a line per frame."""
    import cv2

    from harvest.perception.segmenters import DEFAULT_SEGMENTER

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        return _bench(seed, views, n_fruit, progress, segmenter or DEFAULT_SEGMENTER, frames_done)
    finally:
        cv2.setNumThreads(threads)


def _bench(seed: int, views: int, n_fruit: int, progress, segmenter_name: str, frames_done=None) -> dict:
    from dataclasses import replace

    from harvest.app.demo import demo_world
    from harvest.app.pipeline import PipelineConfig
    from harvest.experiments.fruit_truth import fruit_metrics, visible_fruit
    from harvest.experiments.perceived_maps import unexplained_obstacles_blocked
    from harvest.mapping.collision_scene import CollisionScene
    from harvest.mapping.obstacle_map_builder import MapBuilderConfig, ObstacleMapBuilder
    from harvest.perception.rgbd_cloud import RgbdCloudConfig, rgbd_to_cloud
    from harvest.perception.segmenters import make_segmenter
    from harvest.sim.clutter import ClutterConfig
    from harvest.sim.world import SimWorld

    # The demo's row plus clutter (drawn after everything else, so the rest of the row is the demo's): the
    # obstacles fitting rejects, for unexplained_obstacles_blocked.
    base = demo_world(seed, n_fruit).config
    world = SimWorld(replace(base, row=replace(base.row, clutter=ClutterConfig())), np.random.default_rng(seed))
    row, wc = world.row, world.config
    step = scan_step(wc.camera, row.config.row_y_m - wc.camera_y_m, views)
    half = 0.5 * step * views
    xs = np.arange(row.x_range[0] - half, row.x_range[1] + half + 1e-9, step)
    cloud_config: RgbdCloudConfig = PipelineConfig().cloud
    config = MapBuilderConfig()
    builder, segmenter = ObstacleMapBuilder(config), make_segmenter(segmenter_name)
    # Compile (or load) the numba kernels outside the timing.
    ObstacleMapBuilder(config).insert(segmenter.segment(rgbd_to_cloud(world.capture(float(xs[0]), 0), cloud_config)))
    world.renders.clear()
    ms, points = [], []
    frames = [f for i, x in enumerate(xs) for f in world.capture_all(float(x), 10 * (i + 1))]   # the demo's rig
    for i, frame in enumerate(frames):
        x = frame.camera.world_T_camera[0, 3]
        cloud = segmenter.segment(rgbd_to_cloud(frame, cloud_config))
        t0 = time.perf_counter()
        builder.insert(cloud)
        ms.append(1e3 * (time.perf_counter() - t0))
        points.append(len(cloud))
        if frames_done is not None:
            frames_done(i + 1, len(frames))
        else:
            progress(f"frame {i + 1}/{len(frames)} at x = {x:+.3f} m: {len(cloud)} points fused in {ms[-1]:.1f} ms")
    t0 = time.perf_counter()
    omap = builder.build(0)
    build_ms = 1e3 * (time.perf_counter() - t0)
    progress(f"map built in {build_ms:.0f} ms: {len(omap.fruit)} fruit, {len(omap.stems)} stems, "
             f"{len(omap.cells)} occupied leaves")
    renders = list(world.renders)
    truth = np.unique(np.concatenate([_truth_surface(r, row, config.octomap.resolution_m) for r in renders]), axis=0)
    scores = _map_scores(builder.fusion, omap.cells, row, truth)
    fm = fruit_metrics(omap.fruit, row.fruit, omap.stems, row.stems, visible=visible_fruit(renders),
                       stem_radius_allowance_m=2 * config.fit.wire_radius_m)
    t0 = time.perf_counter()
    scene = CollisionScene(omap, PipelineConfig().scene)
    world_ms = 1e3 * (time.perf_counter() - t0)
    blocked, per_obstacle = unexplained_obstacles_blocked(scene, row, config.octomap.resolution_m)
    progress(f"collision world built in {world_ms:.0f} ms: {scene.blocking.counts()} map cubes; unexplained "
             f"obstacles blocked: {per_obstacle}")

    # Full 640×480 frames (every pixel a point), fused into a copy of the scanned map's state each time.
    full = rgbd_to_cloud(_full_frame(renders[len(renders) // 2].frame), RgbdCloudConfig(depth_max_m=np.inf))
    full = segmenter.segment(full)
    full_ms = []
    for _ in range(3):
        b = ObstacleMapBuilder(config)
        b.fusion._store = tuple(a.copy() if isinstance(a, np.ndarray) else a for a in builder.fusion._store)
        b.fusion._frame = builder.fusion.frames
        t0 = time.perf_counter()
        b.insert(full)
        full_ms.append(1e3 * (time.perf_counter() - t0))
    progress(f"full frame: {len(full)} points fused in {np.median(full_ms):.1f} ms (median of 3)")
    leaves = builder.fusion.tree.getNumLeafNodes()
    return {
        "fusion_frame_ms": _stats(ms),
        "fruit_precision": fm["fruit_precision"],
        "fruit_recall": fm["fruit_recall"],
        "fruit_centre_error_m": {k: fm["fruit_centre_error_m"].get(k) for k in ("median", "p95")},
        "fruit_side_accuracy": None if np.isnan(fm["fruit_side_accuracy"]) else fm["fruit_side_accuracy"],
        "stem_radius_error_m": {"median": fm["stem_radius_error_m"].get("median")},
        "map_precision": scores["map_precision"],
        "map_recall": scores["map_recall"],
        "unexplained_obstacles_blocked": blocked,
        "octree_leaves": int(leaves),
        "seed": seed, "views": views, "frames": len(xs), "scan_step_m": step, "fruit_per_row": n_fruit,
        "points_per_frame": {"median": float(np.median(points)), "max": int(np.max(points))},
        "fusion_full_frame_ms": _stats(full_ms), "full_frame_points": len(full),
        "map_build_ms": build_ms, "map_precision_all_cells": scores["map_precision_all_cells"],
        "occupied_leaves": len(omap.cells), "truth_surface_cells": int(len(truth)),
        "fruit_counts": {k: fm[k] for k in ("tp", "fp", "fn", "n_visible")},
        "unexplained_obstacles": per_obstacle, "collision_world_ms": world_ms,
        "map_cubes": scene.blocking.counts(),
    }


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")   # one core, before Open3D starts its pool
    if args.views < 1:
        print("harvest bench mapping: --views must be >= 1", file=sys.stderr)
        return 2
    if args.fruit < 1:
        print("harvest bench mapping: --fruit must be >= 1", file=sys.stderr)
        return 2
    from harvest.experiments.progress import eta_progress, narrate

    say = narrate("", args.json)
    bar = eta_progress("frames fused", args.json) if sys.stderr.isatty() else None
    result = run_bench(args.seed, args.views, args.fruit, say, args.segmenter, bar)
    if args.json:
        print(json.dumps(result))
        return 0
    for key, value in result.items():
        print(f"{key:32s} {value}")
    return 0


def register(subparsers) -> None:
    from harvest.perception.segmenters import DEFAULT_SEGMENTER, SEGMENTERS

    p = subparsers.add_parser(
        "mapping", help="OctoMap fusion speed and map accuracy on a scanned demo row",
        description="Scan a seeded demo row along the rail (each fruit in about --views frames), fuse every "
                    "frame into the obstacle map and score it: fusion time per frame (and of a full 640x480 "
                    "frame), fruit precision/recall/centre error/side accuracy, stem radius error, map "
                    "precision/recall of the occupied cells against the true hard geometry, and the share of "
                    "the row's clutter (stem stubs, a loose wire, a box: what fitting rejects) that the "
                    "collision world still blocks. Progress on stderr.")
    p.add_argument("--seed", type=int, default=101, help="seed of the demo row and the camera noise (default 101)")
    p.add_argument("--views", type=int, default=5, help="frames each fruit is seen in, about (default 5)")
    p.add_argument("--fruit", type=int, default=6, help="fruit in the row (default 6)")
    p.add_argument("--segmenter", choices=SEGMENTERS, default=DEFAULT_SEGMENTER,
                   help="segmenter of every frame: learned (the shipped network, default) or colour (HSV rules)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout instead of text")
    p.set_defaults(func=run)
