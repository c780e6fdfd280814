"""`harvest bench perception`: both sensor paths against the renderer's ground truth on fresh seeded rows.

Each frame generates a new row of the chosen preset (seeded from ``--seed`` and the frame number), puts
the platform camera at a random place along it, renders an RGB-D frame and a stereo pair from the same
pose, runs RGB-D → cloud → segmentation and stereo → cloud → segmentation, and compares with the truth.

Definitions (all pooled over frames):
- ``iou[c]``: over the pixels for which the sensor path produced a point, |pred = c ∧ true = c| /
  |pred = c ∨ true = c| (pixels without a return are no prediction, so missing depth is not counted here).
- A fruit *counts* when ≥ 50 % of it is visible: its pixels in the rendered image over its pixels when
  rendered alone in a camera with a 160-px margin (so the image border also hides).
- Predicted fruit instances are matched to the truth fruit holding most of their points; a match to a
  counting fruit is a true positive (once per fruit), a match to a non-fruit is a false positive, a
  match to a non-counting fruit is ignored. Recall over counting fruit, precision over TP + FP.
- ``fruit_centre_error_m``: 3-D distance of the mapping stage's single-view fruit fit (vertical cylinder,
  ``mapping.primitive_fitting.fit_fruit``) of each true positive from the true centre.
- ``stem_axis_error_m``: per visible true stem, the largest predicted stem instance on it is fitted
  (``fit_stem``, a single view) and its horizontal distance from the true axis is taken at the height of
  the points' median.
- ``frame_ms``: sensor frame → labelled cloud (back-projection or rectification + SGBM + cloud, then
  segmentation), wall time with one thread, after one untimed warm-up run of each path on the first frame
  (compiling kernels and starting the network's session cost 0.2–0.3 s once, which a p95 over a few
  frames would otherwise report); ``warm_up_ms`` is that first run's time.
- ``fruit_recall_by_colour``: recall over the counting fruit of each ripeness colour (red, yellow, green:
  green fruit share the leaves' hue, so shape must tell them apart).
- ``background_hard_fraction``: of the points on background surfaces (the next row, the floor, pipes,
  posts: ``--domain randomised``), the share labelled FRUIT, STEM or WIRE (null without a background).

``--domain randomised`` renders issue 14's greenhouse (``sim.sensor_domain``); ``--config FILE`` changes
any row or camera field on top of it; ``--segmenter`` picks the segmenter of both paths.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

CLASSES = ("fruit", "stem", "wire", "leaf")
PAD_PX = 160


@dataclass
class _Tally:
    inter: np.ndarray
    union: np.ndarray
    counting: int = 0
    tp: int = 0
    fp: int = 0

    def __init__(self):
        self.inter = np.zeros(5, np.int64)
        self.union = np.zeros(5, np.int64)
        self.centre_err: list[float] = []
        self.stem_err: list[float] = []
        self.ms: list[float] = []
        self.warm_up_ms: float | None = None
        self.counting_by_colour: dict[str, int] = {}
        self.tp_by_colour: dict[str, int] = {}
        self.background = 0        # points on background surfaces (the next row, floor, pipes, posts)
        self.background_hard = 0   # ... of them labelled FRUIT, STEM or WIRE


def _fruit_full_pixels(row, cam) -> dict[int, int]:
    """Pixels each fruit would cover unoccluded, in a camera with a margin round the image."""
    from harvest.perception.open3d_loader import o3d
    from harvest.sim.rgbd_camera import _fruit_mesh, cast_view

    class _Only:
        pass

    only = _Only()
    only.scene = o3d.t.geometry.RaycastingScene()
    for f in row.fruit:
        only.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(_fruit_mesh(f)))
    only.geometry_label = np.zeros(len(row.fruit) + 1, np.uint8)
    k = cam.intrinsic_matrix.copy()
    k[0, 2] += PAD_PX
    k[1, 2] += PAD_PX
    hits = cast_view(only, k, cam.world_T_camera, cam.width + 2 * PAD_PX, cam.height + 2 * PAD_PX)
    counts = np.bincount(hits.ids[hits.valid].ravel(), minlength=len(row.fruit))
    return {f.instance: int(counts[i]) for i, f in enumerate(row.fruit)}


def _score(tally: _Tally, row, cloud, pixel_index, true_labels, true_instances, full, origin,
           true_background) -> None:
    from harvest.mapping.primitive_fitting import PrimitiveFitConfig, fit_fruit, fit_stem
    from harvest.perception.types import Label

    tl = true_labels.reshape(-1)[pixel_index]
    ti = true_instances.reshape(-1)[pixel_index]
    pl = cloud.labels
    for c in range(1, 5):
        a, b = pl == c, tl == c
        tally.inter[c] += int(np.count_nonzero(a & b))
        tally.union[c] += int(np.count_nonzero(a | b))
    back = true_background.reshape(-1)[pixel_index]
    tally.background += int(np.count_nonzero(back))
    tally.background_hard += int(np.count_nonzero(back & ((pl == Label.FRUIT) | (pl == Label.STEM)
                                                          | (pl == Label.WIRE))))

    visible = np.bincount(true_instances[true_labels == Label.FRUIT].ravel(), minlength=len(row.fruit))
    counting = {f.instance for f in row.fruit if full[f.instance] > 0 and visible[f.instance] >= 0.5 * full[f.instance]}
    tally.counting += len(counting)
    colour_of = {f.instance: (row.fruit_colours[i].value if i < len(row.fruit_colours) else "red")
                 for i, f in enumerate(row.fruit)}
    for truth in counting:
        tally.counting_by_colour[colour_of[truth]] = tally.counting_by_colour.get(colour_of[truth], 0) + 1
    pts = cloud.points.astype(np.float64)
    fit_cfg = PrimitiveFitConfig()
    matched: set[int] = set()
    fruit_by_id = {f.instance: f for f in row.fruit}
    pred_ids = np.unique(cloud.instances[pl == Label.FRUIT])
    sizes = [(int(np.count_nonzero((pl == Label.FRUIT) & (cloud.instances == p))), int(p)) for p in pred_ids]
    for _, p in sorted(sizes, reverse=True):
        sel = (pl == Label.FRUIT) & (cloud.instances == p)
        is_fruit = tl[sel] == Label.FRUIT
        if is_fruit.sum() * 2 < sel.sum():
            tally.fp += 1
            continue
        truth = int(np.bincount(ti[sel][is_fruit]).argmax())
        if truth not in counting:
            continue
        if truth in matched:
            tally.fp += 1          # a second instance on one fruit: over-segmentation
            continue
        matched.add(truth)
        tally.tp += 1
        tally.tp_by_colour[colour_of[truth]] = tally.tp_by_colour.get(colour_of[truth], 0) + 1
        fitted = fit_fruit(pts[sel], 0, origin, [], fit_cfg)
        if fitted is not None:
            tally.centre_err.append(float(np.linalg.norm(fitted.centre - fruit_by_id[truth].centre)))

    stems_by_id = {s.instance: s for s in row.stems}
    for truth in np.unique(ti[tl == Label.STEM]):
        on = (tl == Label.STEM) & (ti == truth) & (pl == Label.STEM)
        if not on.any():
            continue
        pred = int(np.bincount(cloud.instances[on] + 1).argmax()) - 1
        if pred < 0:
            continue
        sel = (pl == Label.STEM) & (cloud.instances == pred)
        fitted = fit_stem(pts[sel], 0, origin, 0.0, fit_cfg)
        if fitted is None:
            continue
        z = float(np.median(pts[sel, 2]))
        t = stems_by_id[int(truth)].points
        true_xy = np.array([np.interp(z, t[:, 2], t[:, k]) for k in (0, 1)])
        p0, p1 = fitted.points[0], fitted.points[-1]
        fit_xy = (p0 + (z - p0[2]) / (p1[2] - p0[2]) * (p1 - p0))[:2]
        tally.stem_err.append(float(np.linalg.norm(fit_xy - true_xy)))


def _summary(t: _Tally) -> dict:
    def stats(values):
        if not values:
            return {"median": None, "p95": None}
        return {"median": float(np.median(values)), "p95": float(np.percentile(values, 95))}

    iou = {name: (float(t.inter[c] / t.union[c]) if t.union[c] else None) for c, name in enumerate(CLASSES, 1)}
    return {"iou": iou,
            "fruit_recall": float(t.tp / t.counting) if t.counting else None,
            "fruit_precision": float(t.tp / (t.tp + t.fp)) if (t.tp + t.fp) else None,
            "fruit_centre_error_m": stats(t.centre_err),
            "stem_axis_error_m": stats(t.stem_err),
            "frame_ms": stats(t.ms),
            "warm_up_ms": t.warm_up_ms,
            "fruit_counted": t.counting,
            "fruit_recall_by_colour": {c: t.tp_by_colour.get(c, 0) / n for c, n in sorted(t.counting_by_colour.items())},
            "background_points": t.background,
            "background_hard_fraction": float(t.background_hard / t.background) if t.background else None}


def camera_pose(row, rng: np.random.Generator, z_range_m: tuple[float, float] = (0.8, 1.0)) -> np.ndarray:
    """The platform camera at a random place along the row, 0.15–0.3 m into the aisle."""
    from harvest.sim.rgbd_camera import platform_camera_pose

    x = float(rng.uniform(*row.x_range))
    return platform_camera_pose(x, y=float(rng.uniform(-0.3, -0.15)), z=float(rng.uniform(*z_range_m)))


@dataclass(frozen=True)
class RenderedFrame:
    """One bench or training frame: a fresh row, the platform camera's pose, and both sensors' renders."""

    row: object
    pose: np.ndarray
    rgbd: object      # sim.rgbd_camera.RgbdRender
    stereo: object    # sim.stereo_camera.StereoRender


def render_frame(row_config, setup, rng: np.random.Generator, stamp_ns: int) -> RenderedFrame:
    """Generate a row, place the camera and render RGB-D, then stereo, in that order of random draws."""
    from harvest.sim.crop_row import generate_crop_row
    from harvest.sim.rgbd_camera import RgbdScene, SimRgbdCamera
    from harvest.sim.stereo_camera import SimStereoCamera

    row = generate_crop_row(row_config, rng)
    scene = RgbdScene(row)
    pose = camera_pose(row, rng)
    rgbd = SimRgbdCamera(setup.rgbd_camera).render(scene, pose, stamp_ns, rng)
    stereo = SimStereoCamera(setup.stereo_camera).render(scene, pose, stamp_ns, rng)
    return RenderedFrame(row, pose, rgbd, stereo)


def sensor_clouds(frame: RenderedFrame) -> dict:
    """Per sensor: (unsegmented cloud, truth Label per point) of a rendered frame."""
    from harvest.perception.rgbd_cloud import rgbd_to_sensor_cloud
    from harvest.perception.stereo_cloud import StereoCloud

    out = {}
    for name, render, build in (("rgbd", frame.rgbd, rgbd_to_sensor_cloud), ("stereo", frame.stereo, StereoCloud())):
        sc = build(render.frame)
        out[name] = (sc.cloud, render.true_labels.reshape(-1)[sc.pixel_index])
    return out


def run_bench(seed: int = 0, frames: int = 10, preset: str = "sweet_pepper", n_fruit: int = 8,
              segmenter: str | None = None, domain: str = "default", config_file: str | None = None,
              progress=None) -> dict:
    import cv2

    from harvest.experiments.perception_setup import perception_setup
    from harvest.perception.segmenters import DEFAULT_SEGMENTER

    setup = perception_setup(preset, domain, config_file, n_fruit=n_fruit)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)          # one core, as the speed targets say; restored for whoever runs next
    try:
        out = _bench(seed, frames, setup, segmenter or DEFAULT_SEGMENTER, progress)
    finally:
        cv2.setNumThreads(threads)
    out["config"] = {"seed": seed, "frames": frames, "preset": preset, "fruit_per_row": n_fruit,
                     "segmenter": segmenter or DEFAULT_SEGMENTER, "domain": domain,
                     **({"config_file": str(config_file)} if config_file else {})}
    return out


def _bench(seed: int, frames: int, setup, segmenter_name: str, progress) -> dict:
    from harvest.perception.rgbd_cloud import rgbd_to_sensor_cloud
    from harvest.perception.segmentation import segment_sensor_cloud
    from harvest.perception.segmenters import make_segmenter
    from harvest.perception.stereo_cloud import StereoCloud

    segmenter = make_segmenter(segmenter_name)
    stereo_segmenter = make_segmenter(segmenter_name, stereo=True)
    stereo = StereoCloud()
    tallies = {"rgbd": _Tally(), "stereo": _Tally()}
    for f in range(frames):
        rendered = render_frame(setup.row, setup, np.random.default_rng([seed, f]), f)
        row, pose, r, s = rendered.row, rendered.pose, rendered.rgbd, rendered.stereo
        full = _fruit_full_pixels(row, r.frame.camera)
        if f == 0:
            for name, build, seg, frame in (("rgbd", rgbd_to_sensor_cloud, segmenter, r.frame),
                                            ("stereo", stereo, stereo_segmenter, s.frame)):
                t0 = time.perf_counter()
                segment_sensor_cloud(seg, build(frame))
                tallies[name].warm_up_ms = 1e3 * (time.perf_counter() - t0)

        t0 = time.perf_counter()
        sc = rgbd_to_sensor_cloud(r.frame)
        labelled = segment_sensor_cloud(segmenter, sc)
        tallies["rgbd"].ms.append(1e3 * (time.perf_counter() - t0))
        _score(tallies["rgbd"], row, labelled, sc.pixel_index, r.true_labels, r.true_instances, full,
               pose[:3, 3], r.true_background)

        t0 = time.perf_counter()
        sc = stereo(s.frame)
        labelled = segment_sensor_cloud(stereo_segmenter, sc)
        tallies["stereo"].ms.append(1e3 * (time.perf_counter() - t0))
        _score(tallies["stereo"], row, labelled, sc.pixel_index, s.true_labels, s.true_instances, full,
               pose[:3, 3], s.true_background)
        if progress:
            progress(f + 1, frames)
    return {k: _summary(t) for k, t in tallies.items()}


def _fmt(v, scale=1.0, digits=3):
    return "  n/a" if v is None else f"{v * scale:.{digits}f}"


def run(args: argparse.Namespace) -> int:
    from harvest.core.config_file import ConfigError
    from harvest.experiments.progress import eta_progress
    from harvest.perception.learned_segmenter import ModelError

    # One core, as the speed targets say. Only this command: set before Open3D (imported lazily in
    # run_bench) starts its OpenMP pool; OpenCV is limited by cv2.setNumThreads(1) in run_bench.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if args.frames < 1:
        print("harvest bench perception: --frames must be >= 1", file=sys.stderr)
        return 2
    try:
        result = run_bench(args.seed, args.frames, args.preset, args.fruit, args.segmenter, args.domain,
                           args.config, eta_progress("frame", args.json))
    except (ValueError, ConfigError, ModelError) as exc:
        print(f"harvest bench perception: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result))
        return 0
    cfg = result["config"]
    print(f"perception bench: preset {args.preset}, {cfg['domain']} sensor domain, {cfg['segmenter']} segmenter, "
          f"seed {args.seed}, {args.frames} frames" + (f", what-ifs from {args.config}" if args.config else ""))
    print(f"{'':28s}{'rgbd':>10s}{'stereo':>10s}")
    rows = [(f"IoU {c}", lambda r, c=c: _fmt(r['iou'][c])) for c in CLASSES]
    rows += [("fruit recall", lambda r: _fmt(r["fruit_recall"])),
             ("fruit precision", lambda r: _fmt(r["fruit_precision"])),
             ("fruit centre err median mm", lambda r: _fmt(r["fruit_centre_error_m"]["median"], 1e3, 1)),
             ("fruit centre err p95 mm", lambda r: _fmt(r["fruit_centre_error_m"]["p95"], 1e3, 1)),
             ("stem axis err median mm", lambda r: _fmt(r["stem_axis_error_m"]["median"], 1e3, 1)),
             ("stem axis err p95 mm", lambda r: _fmt(r["stem_axis_error_m"]["p95"], 1e3, 1)),
             ("frame ms median", lambda r: _fmt(r["frame_ms"]["median"], 1, 1)),
             ("frame ms p95", lambda r: _fmt(r["frame_ms"]["p95"], 1, 1)),
             ("warm-up run ms (untimed)", lambda r: _fmt(r["warm_up_ms"], 1, 1)),
             ("background as hard/fruit", lambda r: _fmt(r["background_hard_fraction"]))]
    for name, get in rows:
        print(f"{name:28s}{get(result['rgbd']):>10s}{get(result['stereo']):>10s}")
    return 0


def register(subparsers) -> None:
    from harvest.perception.segmenters import SEGMENTERS

    p = subparsers.add_parser("perception", help="RGB-D and stereo perception against ground truth",
                              description="Segmentation IoU, fruit recall/precision, fruit-centre and stem-axis "
                                          "errors and frame time of both sensor paths on fresh seeded rows.")
    p.add_argument("--seed", type=int, default=0, help="seed of the rows and sensor noise (default 0)")
    p.add_argument("--frames", type=int, default=10, help="frames, each of a fresh row (default 10)")
    p.add_argument("--preset", default="sweet_pepper",
                   help="crop-row preset: sweet_pepper, sweet_pepper_wide, tomato, cucumber")
    p.add_argument("--fruit", type=int, default=8, help="fruit per generated row (default 8)")
    p.add_argument("--segmenter", choices=SEGMENTERS,
                   help="segmenter of both sensor paths: colour (HSV rules and shape fits) or learned (the "
                        "shipped network, then the same shape fits); default learned")
    p.add_argument("--domain", choices=("default", "randomised"), default="default",
                   help="sensor domain: the simulator's default light, or the randomised greenhouse (exposure, "
                        "white balance, noise, highlights, shadows, partly ripe fruit, occluding leaves, a "
                        "background with depth returns); default: default")
    p.add_argument("--config", metavar="FILE",
                   help="YAML or TOML what-ifs for the row and cameras (sections row, rgbd_camera, "
                        "stereo_camera), on top of the preset and domain")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=run)
