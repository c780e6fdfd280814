"""Seeded synthetic sweet-pepper crop row with ground truth (Bac 2015 §2.2 and §4).

Plants stand 0.4 m apart and are pruned to two stems; stem spacing varies 0.1–0.3 m (average 0.2 m);
a support wire is twisted round each stem; fruit hang at the front, left, right or back of their stem.
World frame: x along the rail, y from the aisle into the crop, z up (m).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapping.fruit_geometry import SIDE_AZIMUTH_DEG, azimuth_direction, side_of_azimuth
from mapping.types import CylinderChain, FruitPrimitive, FruitSide, ObstacleMap
from perception.header import Header
from perception.types import Label

# Bac 2015 §4: fruit sides by measured azimuth φ_Fruit. Counts of the 158 accessible fruit (Table 3).
SIDE_COUNTS = {FruitSide.FRONT: 46, FruitSide.LEFT: 31, FruitSide.RIGHT: 32, FruitSide.BACK: 48}
@dataclass(frozen=True, slots=True)
class CropRowConfig:
    """Crop-row statistics; defaults after Bac 2015 §2.2 and §4 (narrow spacing)."""

    n_fruit: int = 3
    plant_spacing_m: float = 0.4          # §4: plants precisely 0.4 m apart
    stem_spacing_range_m: tuple[float, float] = (0.1, 0.3)   # §4: 0.1–0.3 m, average 0.2 m
    spacing_scale: float = 1.0            # 1.5 = the 'wide' variant (+50 %, §4)
    row_y_m: float = 0.65                 # stem line distance from the rail axis (assumed, not in the paper)
    row_start_x_m: float = 0.0
    stem_radius_m: float = 0.006          # assumed: sweet-pepper main stems are ~10–15 mm thick
    stem_lean_max_m: float = 0.03         # horizontal drift of a stem over its height
    stem_bottom_z_m: float = 0.2
    stem_top_z_m: float = 1.6
    wire_radius_m: float = 0.0015
    wire_pitch_m: float = 0.25            # one twist of the support wire round the stem per pitch
    fruit_width_range_m: tuple[float, float] = (0.07, 0.10)   # assumed typical sweet pepper
    fruit_height_range_m: tuple[float, float] = (0.08, 0.12)
    fruit_z_range_m: tuple[float, float] = (0.55, 1.25)  # §2.2.2: fruit within the ~1 m working height
    fruit_stem_offset_range_m: tuple[float, float] = (0.0, 0.02)   # gap fruit surface – stem (§2.2.1)
    fruit_min_separation_m: float = 0.015  # fruit surfaces do not interpenetrate
    side_weights: tuple[float, float, float, float] = tuple(float(SIDE_COUNTS[s]) for s in
                                                            (FruitSide.FRONT, FruitSide.RIGHT,
                                                             FruitSide.BACK, FruitSide.LEFT))


@dataclass(frozen=True, slots=True)
class CropRow:
    """Ground truth of one generated row: hard-obstacle primitives and the stem each fruit hangs on."""

    config: CropRowConfig
    stems: tuple[CylinderChain, ...]
    wires: tuple[CylinderChain, ...]
    fruit: tuple[FruitPrimitive, ...]
    x_range: tuple[float, float] = field(default=(0.0, 0.0))

    def as_obstacle_map(self, stamp_ns: int = 0) -> ObstacleMap:
        """The ground truth as an ObstacleMap (no octree), e.g. to plan on a perfect map."""
        return ObstacleMap(Header(stamp_ns, "world"), b"", 0.01, self.stems, self.wires, self.fruit)


def _stem_chain(rng: np.random.Generator, cfg: CropRowConfig, x: float, instance: int) -> CylinderChain:
    z = np.linspace(cfg.stem_bottom_z_m, cfg.stem_top_z_m, 8)
    lean = rng.uniform(-cfg.stem_lean_max_m, cfg.stem_lean_max_m, size=2)
    frac = (z - z[0]) / (z[-1] - z[0])
    pts = np.stack([x + lean[0] * frac, cfg.row_y_m + lean[1] * frac, z], axis=1)
    return CylinderChain(Label.STEM, instance, pts, cfg.stem_radius_m)


def _wire_chain(rng: np.random.Generator, cfg: CropRowConfig, stem: CylinderChain, instance: int) -> CylinderChain:
    """A helix hugging the stem surface: the support wire twisted round it (Bac 2015 §2.2.2)."""
    z = np.arange(stem.points[0, 2], stem.points[-1, 2], cfg.wire_pitch_m / 12.0)
    axis = np.stack([np.interp(z, stem.points[:, 2], stem.points[:, k]) for k in (0, 1)], axis=1)
    phase = rng.uniform(0.0, 2 * np.pi)
    ang = phase + 2 * np.pi * (z - z[0]) / cfg.wire_pitch_m
    r = stem.radius + cfg.wire_radius_m
    pts = np.stack([axis[:, 0] + r * np.cos(ang), axis[:, 1] + r * np.sin(ang), z], axis=1)
    return CylinderChain(Label.WIRE, instance, pts, cfg.wire_radius_m)


def generate_crop_row(config: CropRowConfig, rng: np.random.Generator) -> CropRow:
    """Generate a row holding ``config.n_fruit`` fruit on as many two-stem plants as needed."""
    cfg = config
    n_plants = max(1, int(np.ceil(cfg.n_fruit / 2.0)))
    stems: list[CylinderChain] = []
    lo, hi = cfg.stem_spacing_range_m
    for p in range(n_plants):
        centre = cfg.row_start_x_m + p * cfg.plant_spacing_m * cfg.spacing_scale
        # The two stems of a plant diverge; their spacing (and so the average) scales with the variant.
        gap = rng.uniform(lo, hi) * cfg.spacing_scale
        for side in (-0.5, 0.5):
            stems.append(_stem_chain(rng, cfg, centre + side * gap, len(stems)))
    wires = tuple(_wire_chain(rng, cfg, s, s.instance) for s in stems)

    side_order = (FruitSide.FRONT, FruitSide.RIGHT, FruitSide.BACK, FruitSide.LEFT)
    weights = np.asarray(cfg.side_weights, float)
    weights = weights / weights.sum()
    fruit: list[FruitPrimitive] = []
    attempts = 0
    while len(fruit) < cfg.n_fruit:
        attempts += 1
        if attempts > 200 * cfg.n_fruit:
            raise RuntimeError(f"could not place {cfg.n_fruit} non-overlapping fruit on {len(stems)} stems")
        stem = stems[len(fruit) % len(stems)] if attempts <= cfg.n_fruit else stems[rng.integers(len(stems))]
        side = side_order[rng.choice(4, p=weights)]
        a_lo, a_hi = SIDE_AZIMUTH_DEG[side]
        azimuth = float(np.radians(rng.uniform(a_lo, a_hi)))
        width = float(rng.uniform(*cfg.fruit_width_range_m))
        height = float(rng.uniform(*cfg.fruit_height_range_m))
        zc = float(rng.uniform(*cfg.fruit_z_range_m))
        axis_xy = np.array([np.interp(zc, stem.points[:, 2], stem.points[:, k]) for k in (0, 1)])
        dist = stem.radius + cfg.wire_radius_m * 2 + float(rng.uniform(*cfg.fruit_stem_offset_range_m)) + width / 2
        centre = np.array([*axis_xy, zc]) + dist * azimuth_direction(azimuth)
        candidate = FruitPrimitive(len(fruit), centre, width, height, azimuth, side_of_azimuth(azimuth),
                                   stem.instance)
        if _fruit_clear(candidate, fruit, stems, cfg):
            fruit.append(candidate)
    xs = np.concatenate([s.points[:, 0] for s in stems])
    return CropRow(cfg, tuple(stems), wires, tuple(fruit), (float(xs.min()), float(xs.max())))


def _fruit_clear(f: FruitPrimitive, placed: list[FruitPrimitive], stems: list[CylinderChain],
                 cfg: CropRowConfig) -> bool:
    """No overlap with placed fruit (vertical cylinders) nor with other stems."""
    for g in placed:
        dz = abs(f.centre[2] - g.centre[2]) < 0.5 * (f.height + g.height) + cfg.fruit_min_separation_m
        dxy = np.linalg.norm(f.centre[:2] - g.centre[:2]) < f.radius + g.radius + cfg.fruit_min_separation_m
        if dz and dxy:
            return False
    for s in stems:
        if s.instance == f.stem_instance:
            continue
        axis_xy = np.array([np.interp(f.centre[2], s.points[:, 2], s.points[:, k]) for k in (0, 1)])
        if np.linalg.norm(f.centre[:2] - axis_xy) < f.radius + s.radius + 2 * cfg.wire_radius_m + 0.005:
            return False
    return True
