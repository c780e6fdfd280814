"""Mapped fruit (and stems) against the simulator's truth: the metrics of issue #11 and the loop measuring them.

``fruit_metrics(map_fruit, true_fruit, map_stems, true_stems, visible=...)`` is the one entry point the
benches call. Definitions:

- **Matching**: one-to-one, Hungarian (``scipy.optimize.linear_sum_assignment``) on the 3-D centre distance,
  with a gate: a pair farther apart than ``gate_fraction`` × the true fruit's width (half the width by
  default: the map centre lies inside the true fruit's section) cannot match. A second map fruit on the
  same true fruit is left unmatched and so is a **false positive**, as is a fragment.
- **Visibility**: recall is over the *visible* true fruit, ``visible`` (a set of true instance ids); ``None``
  = all true fruit. :func:`visible_fruit` gives the rule used by :func:`measure`: a fruit is visible when
  at least ``min_pixels`` (default 200) of its truth-labelled pixels carry a depth return in some frame.
  A map fruit matched to a non-visible true fruit is neither a true nor a false positive.
- ``fruit_precision`` = TP / (TP + FP), ``fruit_recall`` = TP / visible (1.0 when the denominator is 0).
- ``fruit_centre_error_m``: {median, p95, max} of the 3-D centre distance over the true positives.
- ``fruit_side_accuracy``: share of true positives whose map side (Bac 2015 §4) equals the true side.
- ``fruit_azimuth_error_deg``: {median, p95} of the wrapped |φ_map − φ_true| over true positives.
- ``fruit_width_error_m``, ``fruit_height_error_m``: {median} of the absolute errors over true positives.
- ``fruit_stem_offset_error_m``: {median, p95} of |offset_map − offset_true| over true positives with a map
  stem, the true offset computed from the true fruit and its true stem (collision radius: stem radius +
  ``stem_radius_allowance_m``), as ``FruitPrimitive.stem_offset_m`` defines it.
- ``stem_radius_error_m``: {median} over true stems of |r_map − r_true| for the map stem whose axis is
  nearest the true axis at the true stem's mid-height (within ``stem_gate_m``); ``stem_matched`` counts them.
  The map radius is the *collision* radius, which takes the wire in (``ObstacleMapBuilder``): pass
  ``stem_radius_allowance_m`` (the builder's 2 × wire radius) to subtract it.

``measure(seeds, ...)`` renders ``views`` platform-camera frames along each generated row, segments them with
the ColourSegmenter, builds the map and pools the metrics; ``python experiments/fruit_truth.py --seeds
100-119`` prints them as JSON.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from harvest.mapping.types import CylinderChain, FruitPrimitive

#: A fruit is visible when it has at least this many truth-labelled pixels with a depth return in one frame.
VISIBLE_MIN_PIXELS = 200


@dataclass(frozen=True, slots=True)
class FruitMatch:
    """The one-to-one assignment of map fruit to true fruit (indices into the sequences passed)."""

    pairs: tuple[tuple[int, int], ...]     # (map index, true index), within the gate
    unmatched_map: tuple[int, ...]
    unmatched_true: tuple[int, ...]


def match_fruit(map_fruit: Sequence[FruitPrimitive], true_fruit: Sequence[FruitPrimitive],
                gate_fraction: float = 0.5) -> FruitMatch:
    """Hungarian matching on centre distance; a pair beyond ``gate_fraction`` × true width never matches."""
    if not map_fruit or not true_fruit:
        return FruitMatch((), tuple(range(len(map_fruit))), tuple(range(len(true_fruit))))
    m = np.array([f.centre for f in map_fruit])
    t = np.array([f.centre for f in true_fruit])
    dist = np.linalg.norm(m[:, None] - t[None], axis=2)
    gate = gate_fraction * np.array([f.width for f in true_fruit])[None]
    # Gated pairs get a cost no in-gate assignment can beat, then are dropped after the assignment.
    big = 1e6
    rows, cols = linear_sum_assignment(np.where(dist <= gate, dist, big))
    pairs = tuple((int(r), int(c)) for r, c in zip(rows, cols) if dist[r, c] <= gate[0, c])
    mi = {p[0] for p in pairs}
    ti = {p[1] for p in pairs}
    return FruitMatch(pairs, tuple(i for i in range(len(map_fruit)) if i not in mi),
                      tuple(j for j in range(len(true_fruit)) if j not in ti))


def _stats(values: Sequence[float], *which: str) -> dict[str, float]:
    v = np.asarray(values, float)
    fns = {"median": np.median, "p95": lambda a: np.percentile(a, 95), "max": np.max, "mean": np.mean}
    return {k: (float(fns[k](v)) if len(v) else float("nan")) for k in which}


def _axis_xy_at(chain: CylinderChain, z: float) -> np.ndarray:
    p = chain.points
    return np.array([np.interp(z, p[:, 2], p[:, 0]), np.interp(z, p[:, 2], p[:, 1])]) if p[-1, 2] > p[0, 2] \
        else p[0, :2]


def fruit_metrics(map_fruit: Sequence[FruitPrimitive], true_fruit: Sequence[FruitPrimitive],
                  map_stems: Sequence[CylinderChain] = (), true_stems: Sequence[CylinderChain] = (), *,
                  visible: Iterable[int] | None = None, gate_fraction: float = 0.5,
                  stem_gate_m: float = 0.03, stem_radius_allowance_m: float = 0.0) -> dict:
    """Precision, recall, centre/side/size errors of map fruit and stem radius error against the truth.

    ``visible``: the true fruit *instances* recall is taken over (None = all). See the module docstring.
    Counts (``tp``, ``fp``, ``fn``, ``n_visible``) are included so callers can pool over rows.
    """
    vis = {f.instance for f in true_fruit} if visible is None else set(int(i) for i in visible)
    match = match_fruit(map_fruit, true_fruit, gate_fraction)
    tp_pairs = [(i, j) for i, j in match.pairs if true_fruit[j].instance in vis]
    # Matched to a fruit the camera never saw well: not counted either way.
    ignored = sum(1 for i, j in match.pairs if true_fruit[j].instance not in vis)
    tp, fp = len(tp_pairs), len(match.unmatched_map)
    n_vis = sum(1 for f in true_fruit if f.instance in vis)
    err = [float(np.linalg.norm(map_fruit[i].centre - true_fruit[j].centre)) for i, j in tp_pairs]
    side_ok = [map_fruit[i].side == true_fruit[j].side for i, j in tp_pairs]
    az = [abs((map_fruit[i].azimuth - true_fruit[j].azimuth + np.pi) % (2 * np.pi) - np.pi) for i, j in tp_pairs]
    out = {
        "tp": tp, "fp": fp, "fn": n_vis - tp, "n_visible": n_vis, "n_map": len(map_fruit), "ignored": ignored,
        "fruit_precision": tp / (tp + fp) if tp + fp else 1.0,
        "fruit_recall": tp / n_vis if n_vis else 1.0,
        "fruit_centre_error_m": _stats(err, "median", "p95", "max"),
        "fruit_side_accuracy": float(np.mean(side_ok)) if side_ok else float("nan"),
        "fruit_azimuth_error_deg": _stats(np.degrees(az), "median", "p95"),
        "fruit_width_error_m": _stats([abs(map_fruit[i].width - true_fruit[j].width) for i, j in tp_pairs],
                                      "median"),
        "fruit_height_error_m": _stats([abs(map_fruit[i].height - true_fruit[j].height) for i, j in tp_pairs],
                                       "median"),
        "_centre_errors": err, "_side_ok": side_ok,
    }
    # Stem offset (Bac 2015 §2.2.1) of the truth from its geometry: the simulator does not store it.
    by_instance = {s.instance: s for s in true_stems}
    off_err = []
    for i, j in tp_pairs:
        f, t = map_fruit[i], true_fruit[j]
        ts = by_instance.get(t.stem_instance)
        if ts is None or f.stem_offset_m < 0:
            continue
        d = float(np.linalg.norm(t.centre[:2] - _axis_xy_at(ts, float(t.centre[2]))))
        off_err.append(abs(f.stem_offset_m - max(d - t.radius - ts.radius - stem_radius_allowance_m, 0.0)))
    out["fruit_stem_offset_error_m"] = _stats(off_err, "median", "p95")
    out["_stem_offset_errors"] = off_err
    r_err = []
    for ts in true_stems:
        z = 0.5 * (ts.points[0, 2] + ts.points[-1, 2])
        t_xy = _axis_xy_at(ts, z)
        d = [float(np.linalg.norm(_axis_xy_at(s, z) - t_xy)) for s in map_stems]
        if d and min(d) <= stem_gate_m:
            r_err.append(abs(map_stems[int(np.argmin(d))].radius - stem_radius_allowance_m - ts.radius))
    out["stem_radius_error_m"] = _stats(r_err, "median")
    out["stem_matched"] = len(r_err)
    out["_stem_radius_errors"] = r_err
    return out


def pool_metrics(per_row: Sequence[dict]) -> dict:
    """Pool :func:`fruit_metrics` results of several rows: counts summed, statistics over all pairs."""
    tp = sum(r["tp"] for r in per_row)
    fp = sum(r["fp"] for r in per_row)
    n_vis = sum(r["n_visible"] for r in per_row)
    err = [e for r in per_row for e in r["_centre_errors"]]
    side = [s for r in per_row for s in r["_side_ok"]]
    stem = [e for r in per_row for e in r["_stem_radius_errors"]]
    offset = [e for r in per_row for e in r["_stem_offset_errors"]]
    return {"rows": len(per_row), "tp": tp, "fp": fp, "fn": n_vis - tp, "n_visible": n_vis,
            "fruit_precision": tp / (tp + fp) if tp + fp else 1.0,
            "fruit_recall": tp / n_vis if n_vis else 1.0,
            "fruit_centre_error_m": _stats(err, "median", "p95", "max"),
            "fruit_side_accuracy": float(np.mean(side)) if side else float("nan"),
            "fruit_stem_offset_error_m": _stats(offset, "median", "p95"),
            "stem_radius_error_m": _stats(stem, "median")}


def visible_fruit(renders: Iterable, min_pixels: int = VISIBLE_MIN_PIXELS) -> set[int]:
    """True fruit instances with ≥ ``min_pixels`` truth-labelled pixels that have a depth return in one frame."""
    from harvest.perception.types import Label

    seen: set[int] = set()
    for r in renders:
        sel = (r.true_labels == Label.FRUIT) & (r.frame.depth > 0)
        ids, counts = np.unique(r.true_instances[sel], return_counts=True)
        seen.update(int(i) for i, c in zip(ids, counts) if c >= min_pixels and i >= 0)
    return seen


def view_positions(x_range: tuple[float, float], views: int, margin_m: float = 0.15) -> np.ndarray:
    """``views`` platform-camera rail positions spread evenly over the row and a margin beyond its ends."""
    return np.linspace(x_range[0] - margin_m, x_range[1] + margin_m, views)


def measure_row(seed: int, views: int = 5, n_fruit: int = 4, preset: str = "sweet_pepper",
                builder_config=None) -> dict:
    """Map one generated row from ``views`` frames (RGB-D camera, ColourSegmenter) and score it."""
    from harvest.mapping.obstacle_map_builder import MapBuilderConfig, ObstacleMapBuilder
    from harvest.perception.colour_segmenter import ColourSegmenter
    from harvest.perception.rgbd_cloud import rgbd_to_cloud
    from harvest.sim.crop_row import PRESETS, generate_crop_row
    from harvest.sim.rgbd_camera import RgbdScene, SimRgbdCamera, platform_camera_pose

    row = generate_crop_row(PRESETS[preset](n_fruit=n_fruit), np.random.default_rng(seed))
    scene, cam, seg = RgbdScene(row), SimRgbdCamera(), ColourSegmenter()
    config = builder_config or MapBuilderConfig()
    builder = ObstacleMapBuilder(config)
    rng = np.random.default_rng([seed, 1])
    renders = []
    for i, x in enumerate(view_positions(row.x_range, views)):
        r = cam.render(scene, platform_camera_pose(float(x)), i, rng)
        renders.append(r)
        builder.insert(seg.segment(rgbd_to_cloud(r.frame)))
    omap = builder.build(0)
    out = fruit_metrics(omap.fruit, row.fruit, omap.stems, row.stems, visible=visible_fruit(renders),
                        stem_radius_allowance_m=2 * config.fit.wire_radius_m)
    out["seed"] = seed
    return out


def measure(seeds: Iterable[int], views: int = 5, n_fruit: int = 4, preset: str = "sweet_pepper",
            builder_config=None) -> dict:
    """:func:`measure_row` over ``seeds``, pooled; the per-row misses are listed under ``misses``."""
    rows = [measure_row(s, views, n_fruit, preset, builder_config) for s in seeds]
    pooled = pool_metrics(rows)
    pooled["misses"] = [{"seed": r["seed"], "fp": r["fp"], "fn": r["fn"]} for r in rows if r["fp"] or r["fn"]]
    pooled["views"] = views
    return pooled


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out.extend(range(int(lo), int(hi or lo) + 1))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="100-119", help="e.g. 100-119 or 0,3,5-9")
    p.add_argument("--views", type=int, default=5)
    p.add_argument("--fruit", type=int, default=4)
    p.add_argument("--preset", default="sweet_pepper")
    a = p.parse_args(argv)
    print(json.dumps(measure(_seeds(a.seeds), a.views, a.fruit, a.preset), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
