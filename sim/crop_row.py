"""Seeded synthetic crop rows with ground truth: sweet pepper (Bac 2015 §2.2 and §4), tomato (Chen 2023
§3.1) and high-wire cucumber (Van Henten 2009 §3).

Sweet pepper: plants stand 0.4 m apart and are pruned to two stems; stem spacing varies 0.1–0.3 m
(average 0.2 m); a support wire is twisted round each stem; fruit hang at the front, left, right or back
of their stem. Leaves are soft obstacles (Bac 2015 §2.2.1): thin elliptic discs on petioles that occlude
but are not hard primitives. World frame: x along the rail, y from the aisle into the crop, z up (m).

The random stream is drawn in a fixed order: stems, wires, fruit (the hard obstacles, unchanged by the
appearance fields added later), then fruit colours, then leaves; so adding leaves never moves a fruit.
Clutter (``CropRowConfig.clutter``, off by default: ``sim/clutter.py``) is drawn after that. The randomised
sensor domain of issue 14 (partly ripe fruit, leaves occluding fruit, a background: all off by default) is
drawn last, from child generators seeded by one draw of the row's generator made only when one of them is
on; so with them off the row is the row of before, bit for bit, and with them on nothing above moves.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np

from harvest.core.header import Header, check_array, check_finite_scalar
from harvest.mapping.fruit_geometry import SIDE_AZIMUTH_DEG, azimuth_direction, side_of_azimuth
from harvest.mapping.types import CylinderChain, FruitPrimitive, FruitSide, ObstacleMap
from harvest.perception.types import Label
from harvest.sim.background import BackgroundConfig, RowBackground, generate_structures
from harvest.sim.clutter import (
    ClutterConfig,
    RowClutter,
    chain_distance,
    clutter_distance,
    fruit_distance,
    generate_clutter,
    surface_points,
)

# Bac 2015 §4: fruit sides by measured azimuth φ_Fruit. Counts of the 158 accessible fruit (Table 3).
SIDE_COUNTS = {FruitSide.FRONT: 46, FruitSide.LEFT: 31, FruitSide.RIGHT: 32, FruitSide.BACK: 48}


class CropRowError(ValueError):
    """The settings ask for a row that cannot be built (e.g. more fruit than fit without overlapping)."""


class FruitColour(str, Enum):
    """Ripeness colour of a fruit; green fruit share the hue of leaves and stems."""

    RED = "red"
    YELLOW = "yellow"
    GREEN = "green"


FRUIT_COLOURS = (FruitColour.RED, FruitColour.YELLOW, FruitColour.GREEN)


@dataclass(frozen=True, slots=True)
class LeafPrimitive:
    """A leaf: a flat elliptic disc (a soft obstacle, Bac 2015 §2.2.1) on a petiole from its stem."""

    instance: int
    centre: np.ndarray     # (3,) float64 m, world
    normal: np.ndarray     # (3,) float64 unit normal of the blade
    major: np.ndarray      # (3,) float64 unit direction of the blade's length, ⟂ normal
    length: float          # m, along ``major``
    width: float           # m, across
    stem_instance: int

    def __post_init__(self):
        for f in ("centre", "normal", "major"):
            check_array(self, f, np.float64, (3,))
        check_finite_scalar(self, "length", positive=True)
        check_finite_scalar(self, "width", positive=True)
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
    # ---- fields added for perception (issue 3); defaults keep the hard obstacles above unchanged ----
    stems_per_plant: int = 2                # §4: plants pruned to two stems
    fruit_per_stem: float = 2.75            # §2.2.1: 165 fruit recorded on 60 stems
    fruit_colour_weights: tuple[float, float, float] = (0.5, 0.3, 0.2)  # red, yellow, green (assumed)
    leaves_per_stem: int = 5                # assumed: a lightly de-leafed canopy round the working height
    leaf_length_range_m: tuple[float, float] = (0.08, 0.15)   # assumed blade length
    leaf_aspect_range: tuple[float, float] = (0.45, 0.65)     # blade width / length (assumed)
    leaf_petiole_range_m: tuple[float, float] = (0.02, 0.06)  # stem axis to the blade's base (assumed)
    leaf_z_range_m: tuple[float, float] = (0.35, 1.5)
    leaf_fruit_clearance_m: float = 0.02    # leaf centres this far outside a fruit's bounding sphere
    leaf_free_band_m: float = 0.0           # no leaves within ± this height of a fruit (cucumber practice)
    # ---- what-if statistics for the goal study (not in Bac 2015); 0 keeps the row above unchanged ----
    fruit_cluster_sd_m: float = 0.0         # >0: a stem's fruit set in one flush, heights N(stem's flush, sd)
    stem_depth_offset_max_m: float = 0.0    # >0: each stem shifted U(±this) across the row (not in one line)
    # ---- issue 11: obstacles primitive fitting rejects (stubs, a stray wire, a box); None = none, the row above
    clutter: ClutterConfig | None = None
    # ---- issue 14: the randomised sensor domain; the defaults (off) keep the row above unchanged ----
    partly_ripe_fraction: float = 0.0       # share of red/yellow fruit rendered partly ripe (green → ripe)
    # ASSUMPTION: a turning fruit's ripe share (its level along a random direction) and the width of the
    # blend between its green and ripe parts, both as fractions of the fruit's extent along that direction.
    partly_ripe_level_range: tuple[float, float] = (0.2, 0.8)
    partly_ripe_band: float = 0.3
    occluding_leaves_per_fruit: float = 0.0  # mean extra leaves per fruit hung between it and the aisle
    occluding_leaf_cover_range: tuple[float, float] = (0.1, 0.7)  # share of the fruit (seen from the aisle) hidden
    background: BackgroundConfig | None = None   # second row, floor, pipes, posts (sim/background.py)

    def __post_init__(self):
        for name in ("plant_spacing_m", "spacing_scale", "stem_radius_m", "fruit_per_stem"):
            if not getattr(self, name) > 0:
                raise ValueError(f"CropRowConfig.{name}: must be > 0, got {getattr(self, name)}")
        for name in ("fruit_cluster_sd_m", "stem_depth_offset_max_m", "stem_lean_max_m", "fruit_min_separation_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"CropRowConfig.{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("stem_spacing_range_m", "fruit_width_range_m", "fruit_height_range_m", "fruit_z_range_m",
                     "fruit_stem_offset_range_m"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"CropRowConfig.{name}: need low <= high, got ({lo}, {hi})")
        if not 0.0 <= self.partly_ripe_fraction <= 1.0:
            raise ValueError(f"CropRowConfig.partly_ripe_fraction: must be in [0, 1], got {self.partly_ripe_fraction}")
        for name in ("partly_ripe_level_range", "occluding_leaf_cover_range"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi <= 1.0:
                raise ValueError(f"CropRowConfig.{name}: need 0 <= low <= high <= 1, got ({lo}, {hi})")
        if not self.partly_ripe_band > 0:
            raise ValueError(f"CropRowConfig.partly_ripe_band: must be > 0, got {self.partly_ripe_band}")
        if not self.occluding_leaves_per_fruit >= 0:
            raise ValueError(f"CropRowConfig.occluding_leaves_per_fruit: must be >= 0, "
                             f"got {self.occluding_leaves_per_fruit}")
        if self.background is not None and not isinstance(self.background, BackgroundConfig):
            raise ValueError(f"CropRowConfig.background: must be a BackgroundConfig or None, "
                             f"got {type(self.background).__name__}")

    @property
    def randomised_domain_on(self) -> bool:
        """Whether any issue-14 row knob is on (then the row draws its child generators)."""
        return self.partly_ripe_fraction > 0 or self.occluding_leaves_per_fruit > 0 or self.background is not None

    @classmethod
    def randomised(cls, base: "CropRowConfig | None" = None, **overrides) -> "CropRowConfig":
        """``base`` (default: sweet pepper) in issue 14's randomised sensor domain: 30 % of the red/yellow
        fruit partly ripe, half a leaf per fruit in front of it on average, and a background (second row,
        floor, pipes, posts). See ``sim/sensor_domain.py`` for the camera side."""
        return replace(base if base is not None else cls(), partly_ripe_fraction=0.3, occluding_leaves_per_fruit=0.5,
                       background=BackgroundConfig(), **overrides)

    @classmethod
    def sweet_pepper(cls, **overrides) -> "CropRowConfig":
        """Bac 2015 §2.2/§4, narrow stem spacing (the defaults)."""
        return replace(cls(), **overrides)

    @classmethod
    def sweet_pepper_wide(cls, **overrides) -> "CropRowConfig":
        """Bac 2015 §4 'wide' variant: plant and stem spacing +50 %."""
        return replace(cls(spacing_scale=1.5), **overrides)

    @classmethod
    def tomato(cls, **overrides) -> "CropRowConfig":
        """Chen 2023 §3.1: single-stem plants bearing fruit in all directions, defoliated before picking.

        The paper gives plant spacing as 1.2–1.7 m (its mean 1.45 m is used; unclear whether it means
        plants or rows); fruit size and stem thickness are not given and are assumed (cherry-to-round
        tomato, 10 mm stems).
        """
        return replace(cls(
            plant_spacing_m=1.45, stems_per_plant=1, stem_spacing_range_m=(0.0, 0.0), stem_radius_m=0.005,
            stem_top_z_m=2.0, fruit_width_range_m=(0.05, 0.07), fruit_height_range_m=(0.045, 0.065),
            fruit_stem_offset_range_m=(0.0, 0.03), side_weights=(1.0, 1.0, 1.0, 1.0),
            fruit_colour_weights=(0.7, 0.0, 0.3), leaves_per_stem=2), **overrides)

    @classmethod
    def cucumber(cls, **overrides) -> "CropRowConfig":
        """Van Henten 2009 §3: high-wire single stems 350 mm apart; leaves removed round ripe fruit.

        Fruit centres 100 mm from the stem (the 'left/right' positions of Case 2); cucumber size is
        not in the paper and is assumed (40 mm × 300 mm).
        """
        return replace(cls(
            plant_spacing_m=0.35, stems_per_plant=1, stem_spacing_range_m=(0.0, 0.0), stem_radius_m=0.007,
            stem_top_z_m=2.2, fruit_width_range_m=(0.035, 0.045), fruit_height_range_m=(0.25, 0.35),
            fruit_z_range_m=(0.7, 1.1), fruit_stem_offset_range_m=(0.07, 0.075),
            side_weights=(1.0, 1.0, 1.0, 1.0), fruit_colour_weights=(0.0, 0.0, 1.0),
            leaves_per_stem=6, leaf_length_range_m=(0.15, 0.25), leaf_free_band_m=0.25), **overrides)


#: Named presets for the CLI and the bench.
PRESETS = {"sweet_pepper": CropRowConfig.sweet_pepper, "sweet_pepper_wide": CropRowConfig.sweet_pepper_wide,
           "tomato": CropRowConfig.tomato, "cucumber": CropRowConfig.cucumber}


@dataclass(frozen=True, slots=True)
class PartialRipeness:
    """A turning fruit (issue 14): ripe colour on one side, its green colour on the other.

    Per surface point p the ripe weight is smoothstep((t − (1 − level) + band/2) / band) with
    t = ((p − centre) / semi-axes · direction + 1) / 2 ∈ [0, 1]: about ``level`` of the fruit along
    ``direction`` is ripe, the rest green, with a blend ``band`` wide between them."""

    level: float
    direction: np.ndarray   # (3,) float64 unit, world
    band: float

    def __post_init__(self):
        check_array(self, "direction", np.float64, (3,))
        check_finite_scalar(self, "band", positive=True)


@dataclass(frozen=True, slots=True)
class CropRow:
    """Ground truth of one generated row: hard-obstacle primitives and the stem each fruit hangs on."""

    config: CropRowConfig
    stems: tuple[CylinderChain, ...]
    wires: tuple[CylinderChain, ...]
    fruit: tuple[FruitPrimitive, ...]
    x_range: tuple[float, float] = field(default=(0.0, 0.0))
    leaves: tuple[LeafPrimitive, ...] = ()             # soft obstacles: never in the ObstacleMap
    fruit_colours: tuple[FruitColour, ...] = ()        # per fruit, in the order of ``fruit``
    clutter: RowClutter = field(default_factory=RowClutter)   # hard, but never in the ObstacleMap (issue 11)
    # Issue 14: per fruit (order of ``fruit``) a PartialRipeness or None; empty when none is partly ripe.
    fruit_ripeness: tuple[PartialRipeness | None, ...] = ()
    # Issue 14: what lies behind the row; not an obstacle of the row (out of reach), so neither in the
    # ObstacleMap nor in ``hard_distance``.
    background: RowBackground = field(default_factory=RowBackground)
    n_occluding_leaves: int = 0   # issue 14: the last this many of ``leaves`` hang in front of fruit

    def as_obstacle_map(self, stamp_ns: int = 0) -> ObstacleMap:
        """The ground truth as an ObstacleMap (no octree), e.g. to plan on a perfect map.

        Only the primitives a perfect fitter returns (stems, wires, fruit): clutter is left out, since
        fitting rejects it; ``hard_distance`` and ``unexplained_obstacles`` hold it.
        """
        return ObstacleMap(Header(stamp_ns, "world"), b"", 0.01, self.stems, self.wires, self.fruit)

    def hard_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) signed distance (m) from points (N, 3) to the nearest true hard surface: stems, wires, fruit
        (their collision cylinders, the hull of the rendered ellipsoids) and clutter; <= 0 inside. For map
        precision: an occupied cell is right when its centre lies within a tolerance of hard truth. The
        background (``background``, 1–2 m behind the row, out of the arm's reach) is ignored."""
        pts = np.asarray(points, float).reshape(-1, 3)
        d = np.minimum(chain_distance(pts, (*self.stems, *self.wires)), fruit_distance(pts, self.fruit))
        return np.minimum(d, clutter_distance(pts, self.clutter))

    def unexplained_obstacles(self, spacing_m: float = 0.005) -> tuple[tuple[str, np.ndarray], ...]:
        """(name, surface points (K, 3)) per clutter object (``stub_0``, ``wire_0``, ``box_0`` ...): the hard
        obstacles fitting rejects, sampled every ``spacing_m``, to test whether a collision world blocks them."""
        return tuple((name, surface_points(obj, spacing_m)) for name, obj in self.clutter.named())


def _stem_chain(rng: np.random.Generator, cfg: CropRowConfig, x: float, instance: int) -> CylinderChain:
    z = np.linspace(cfg.stem_bottom_z_m, cfg.stem_top_z_m, 8)
    lean = rng.uniform(-cfg.stem_lean_max_m, cfg.stem_lean_max_m, size=2)
    depth = rng.uniform(-cfg.stem_depth_offset_max_m, cfg.stem_depth_offset_max_m) if cfg.stem_depth_offset_max_m > 0 else 0.0
    frac = (z - z[0]) / (z[-1] - z[0])
    pts = np.stack([x + lean[0] * frac, np.full_like(z, cfg.row_y_m + depth) + lean[1] * frac, z], axis=1)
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
    """Generate a row holding ``config.n_fruit`` fruit, ``fruit_per_stem`` on average, on as many plants as needed."""
    cfg = config
    per_plant = max(1, int(cfg.stems_per_plant))
    n_plants = max(1, int(np.ceil(cfg.n_fruit / (per_plant * cfg.fruit_per_stem))))
    stems: list[CylinderChain] = []
    lo, hi = cfg.stem_spacing_range_m
    for p in range(n_plants):
        centre = cfg.row_start_x_m + p * cfg.plant_spacing_m * cfg.spacing_scale
        if per_plant == 1:
            stems.append(_stem_chain(rng, cfg, centre, len(stems)))
            continue
        # The two stems of a plant diverge; their spacing (and so the average) scales with the variant.
        gap = rng.uniform(lo, hi) * cfg.spacing_scale
        for side in np.linspace(-0.5, 0.5, per_plant):
            stems.append(_stem_chain(rng, cfg, centre + side * gap, len(stems)))
    wires = tuple(_wire_chain(rng, cfg, s, s.instance) for s in stems)

    # Drawn only when asked for, so that the default row keeps its random stream.
    flush_z = rng.uniform(*cfg.fruit_z_range_m, size=len(stems)) if cfg.fruit_cluster_sd_m > 0 else None
    side_order = (FruitSide.FRONT, FruitSide.RIGHT, FruitSide.BACK, FruitSide.LEFT)
    weights = np.asarray(cfg.side_weights, float)
    weights = weights / weights.sum()
    fruit: list[FruitPrimitive] = []
    placed = _PlacedFruit(cfg.n_fruit)
    stem_x = np.array([(s.points[:, 0].min(), s.points[:, 0].max(), s.radius) for s in stems]).reshape(-1, 3)
    attempts = 0
    while len(fruit) < cfg.n_fruit:
        attempts += 1
        if attempts > 200 * cfg.n_fruit:
            raise CropRowError(f"could not place {cfg.n_fruit} non-overlapping fruit on {len(stems)} stems "
                               f"(fruit_per_stem {cfg.fruit_per_stem}, fruit_z_range_m {cfg.fruit_z_range_m}, "
                               f"fruit_cluster_sd_m {cfg.fruit_cluster_sd_m}): the row is too crowded")
        stem = stems[len(fruit) % len(stems)] if attempts <= cfg.n_fruit else stems[rng.integers(len(stems))]
        side = side_order[rng.choice(4, p=weights)]
        a_lo, a_hi = SIDE_AZIMUTH_DEG[side]
        azimuth = float(np.radians(rng.uniform(a_lo, a_hi)))
        width = float(rng.uniform(*cfg.fruit_width_range_m))
        height = float(rng.uniform(*cfg.fruit_height_range_m))
        if flush_z is None:
            zc = float(rng.uniform(*cfg.fruit_z_range_m))
        else:
            zc = float(np.clip(flush_z[stem.instance] + rng.normal(0.0, cfg.fruit_cluster_sd_m), *cfg.fruit_z_range_m))
        axis_xy = np.array([np.interp(zc, stem.points[:, 2], stem.points[:, k]) for k in (0, 1)])
        dist = stem.radius + cfg.wire_radius_m * 2 + float(rng.uniform(*cfg.fruit_stem_offset_range_m)) + width / 2
        centre = np.array([*axis_xy, zc]) + dist * azimuth_direction(azimuth)
        candidate = FruitPrimitive(len(fruit), centre, width, height, azimuth, side_of_azimuth(azimuth),
                                   stem.instance)
        if _fruit_clear(candidate, placed, stems, stem_x, cfg):
            fruit.append(candidate)
            placed.add(candidate)
    xs = np.concatenate([s.points[:, 0] for s in stems])
    w = np.asarray(cfg.fruit_colour_weights, float)
    colours = tuple(FRUIT_COLOURS[i] for i in rng.choice(3, size=len(fruit), p=w / w.sum()))
    leaves = _leaves(rng, cfg, stems, fruit)
    # Last of all, so that clutter never moves anything above.
    clutter = RowClutter() if cfg.clutter is None else generate_clutter(
        cfg.clutter, rng, tuple(stems), wires, tuple(fruit), cfg.stem_radius_m, cfg.wire_radius_m, len(stems))
    x_range = (float(xs.min()), float(xs.max()))
    ripeness: tuple[PartialRipeness | None, ...] = ()
    background = RowBackground()
    n_occluding = 0
    if cfg.randomised_domain_on:
        # Issue 14: after everything above and only when on; one stream per knob, so that turning one on
        # or off never changes what another draws.
        ripe_rng, leaf_rng, bg_rng = (np.random.default_rng(s) for s in
                                      np.random.SeedSequence(int(rng.integers(2**63))).spawn(3))
        if cfg.partly_ripe_fraction > 0:
            ripeness = _ripeness(ripe_rng, cfg, colours)
        if cfg.occluding_leaves_per_fruit > 0:
            extra = _occluding_leaves(leaf_rng, cfg, fruit, len(leaves))
            leaves, n_occluding = leaves + extra, len(extra)
        if cfg.background is not None:
            background = _background(bg_rng, cfg, x_range)
    return CropRow(cfg, tuple(stems), wires, tuple(fruit), x_range, leaves, colours, clutter, ripeness, background,
                   n_occluding)


def _ripeness(rng: np.random.Generator, cfg: CropRowConfig,
              colours: tuple[FruitColour, ...]) -> tuple[PartialRipeness | None, ...]:
    """Which red/yellow fruit are partly ripe, with their ripe share and direction (drawn for every fruit,
    so each fruit's draw does not depend on the others' colours)."""
    n = len(colours)
    pick = rng.random(n) < cfg.partly_ripe_fraction
    level = rng.uniform(*cfg.partly_ripe_level_range, size=n)
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    return tuple(PartialRipeness(float(level[i]), direction[i].copy(), float(cfg.partly_ripe_band))
                 if pick[i] and colours[i] in (FruitColour.RED, FruitColour.YELLOW) else None for i in range(n))


#: Points of the unit disc on which the hidden share of a fruit (seen along +y) is measured.
_DISC = (lambda g: g[np.sum(g ** 2, axis=1) <= 1.0])(
    np.stack(np.meshgrid(np.linspace(-1, 1, 15), np.linspace(-1, 1, 15)), axis=-1).reshape(-1, 2))


def _occluding_leaves(rng: np.random.Generator, cfg: CropRowConfig, fruit: list[FruitPrimitive],
                      first_instance: int) -> tuple[LeafPrimitive, ...]:
    """Issue 14: leaves hung between fruit and aisle, hiding ``occluding_leaf_cover_range`` of the fruit.

    Per fruit ⌊λ⌋ leaves plus one with probability frac(λ) (λ = ``occluding_leaves_per_fruit``). A blade
    roughly faces the aisle (−y), its centre offset sideways/up from the fruit's, just in front of it;
    offsets are drawn until the hidden share of the fruit (orthographic along +y, on a grid of the fruit's
    outline) lies in the range and no blade point is inside a fruit (``_leaf_clear``; the cucumber's
    leaf-free band is not applied: these are the leaves of neighbouring nodes that still hang there).
    A fruit whose leaf cannot be placed in 30 attempts goes without. Attached to the fruit's stem."""
    centres = np.array([f.centre for f in fruit], float).reshape(-1, 3)
    scales = np.array([(f.radius, f.radius, 0.5 * f.height) for f in fruit], float).reshape(-1, 3) \
        + cfg.leaf_fruit_clearance_m
    clear_cfg = replace(cfg, leaf_free_band_m=0.0)
    whole, frac = divmod(cfg.occluding_leaves_per_fruit, 1.0)
    lo, hi = cfg.occluding_leaf_cover_range
    leaves: list[LeafPrimitive] = []
    for f in fruit:
        disc = f.centre[[0, 2]] + _DISC * np.array([f.radius, 0.5 * f.height])
        for _ in range(int(whole) + int(rng.random() < frac)):
            for _attempt in range(30):
                length = float(rng.uniform(*cfg.leaf_length_range_m))
                width = length * float(rng.uniform(*cfg.leaf_aspect_range))
                tilt = rng.normal(0.0, 0.3, 2)                     # blade normal within ~±17° of −y
                normal = np.array([tilt[0], -1.0, tilt[1]])
                normal /= np.linalg.norm(normal)
                phi = float(rng.uniform(0.0, 2 * np.pi))          # blade direction in the image plane
                major = np.array([np.cos(phi), 0.0, np.sin(phi)])
                major -= major.dot(normal) * normal
                major /= np.linalg.norm(major)
                side = np.cross(normal, major)
                reach = np.array([f.radius, 0.5 * f.height]) + 0.5 * length
                offset = rng.uniform(-1.0, 1.0, 2) * reach
                y_extent = np.hypot(0.5 * length * major[1], 0.5 * width * side[1])
                y = f.centre[1] - f.radius - cfg.leaf_fruit_clearance_m - y_extent - float(rng.uniform(0.005, 0.03))
                centre = np.array([f.centre[0] + offset[0], y, f.centre[2] + offset[1]])
                # Hidden share: fruit outline points whose +y line meets the blade.
                m = np.array([[major[0], side[0]], [major[2], side[2]]])
                if abs(np.linalg.det(m)) < 1e-6:
                    continue
                ab = np.linalg.solve(m, (disc - centre[[0, 2]]).T)
                cover = float(np.mean((ab[0] / (0.5 * length)) ** 2 + (ab[1] / (0.5 * width)) ** 2 <= 1.0))
                if not lo <= cover <= hi:
                    continue
                leaf = LeafPrimitive(first_instance + len(leaves), centre, normal, major, length, width,
                                     f.stem_instance)
                if _leaf_clear(leaf, centres, scales, clear_cfg):
                    leaves.append(leaf)
                    break
    return tuple(leaves)


def _background(rng: np.random.Generator, cfg: CropRowConfig, x_range: tuple[float, float]) -> RowBackground:
    """Issue 14: the second row (generated like this row, dense over the view), then floor, pipes, posts."""
    bg = cfg.background
    stems, fruit, colours, leaves = (), (), (), ()
    if bg.second_row:
        y = cfg.row_y_m + float(rng.uniform(*bg.second_row_offset_range_m))
        x0 = x_range[0] - bg.view_margin_m
        span = x_range[1] - x_range[0] + 2 * bg.view_margin_m
        pitch = cfg.plant_spacing_m * cfg.spacing_scale
        n_plants = int(np.ceil(span / pitch)) + 1
        n_fruit = max(1, int(n_plants * max(1, int(cfg.stems_per_plant)) * cfg.fruit_per_stem))
        second = generate_crop_row(replace(
            cfg, row_y_m=y, row_start_x_m=x0 + float(rng.uniform(0.0, pitch)), n_fruit=n_fruit,
            fruit_colour_weights=bg.second_row_colour_weights, clutter=None, partly_ripe_fraction=0.0,
            occluding_leaves_per_fruit=0.0, background=None), rng)
        stems, fruit, colours, leaves = second.stems, second.fruit, second.fruit_colours, second.leaves
    floor, pipes, posts = generate_structures(bg, rng, cfg.row_y_m, x_range)
    return RowBackground(stems, fruit, colours, leaves, floor, pipes, posts)


def _leaves(rng: np.random.Generator, cfg: CropRowConfig, stems: list[CylinderChain],
            fruit: list[FruitPrimitive]) -> tuple[LeafPrimitive, ...]:
    """Leaves on petioles round each stem, blades tilted, kept out of the fruit (they drape, not pierce)."""
    leaves: list[LeafPrimitive] = []
    centres = np.array([f.centre for f in fruit], float).reshape(-1, 3)
    # Each fruit's ellipsoid semi-axes grown by the clearance.
    scales = np.array([(f.radius, f.radius, 0.5 * f.height) for f in fruit], float).reshape(-1, 3) \
        + cfg.leaf_fruit_clearance_m
    for stem in stems:
        for _ in range(cfg.leaves_per_stem):
            for _attempt in range(10):
                z = float(rng.uniform(*cfg.leaf_z_range_m))
                axis_xy = np.array([np.interp(z, stem.points[:, 2], stem.points[:, k]) for k in (0, 1)])
                azimuth = float(rng.uniform(0.0, 2 * np.pi))
                out = azimuth_direction(azimuth)
                length = float(rng.uniform(*cfg.leaf_length_range_m))
                width = length * float(rng.uniform(*cfg.leaf_aspect_range))
                petiole = float(rng.uniform(*cfg.leaf_petiole_range_m))
                droop = float(rng.uniform(-0.6, 0.2))        # blade pitch below/above horizontal (rad)
                major = np.array([out[0] * np.cos(droop), out[1] * np.cos(droop), np.sin(droop)])
                roll = float(rng.uniform(-0.8, 0.8))           # twist of the blade about its length
                side = np.cross([0.0, 0.0, 1.0], major)
                side /= np.linalg.norm(side)
                up = np.cross(major, side)
                normal = np.cos(roll) * up + np.sin(roll) * side
                centre = np.array([*axis_xy, z]) + major * (stem.radius + petiole + 0.5 * length)
                leaf = LeafPrimitive(len(leaves), centre, normal / np.linalg.norm(normal), major, length, width,
                                     stem.instance)
                if _leaf_clear(leaf, centres, scales, cfg):
                    leaves.append(leaf)
                    break
    return tuple(leaves)


class _PlacedFruit:
    """Centres, radii and heights of the fruit placed so far, as arrays for the overlap prefilter."""

    def __init__(self, capacity: int):
        self.centre = np.empty((capacity, 3))
        self.radius = np.empty(capacity)
        self.height = np.empty(capacity)
        self.n = 0

    def add(self, f: FruitPrimitive) -> None:
        self.centre[self.n], self.radius[self.n], self.height[self.n] = f.centre, f.radius, f.height
        self.n += 1


def _fruit_clear(f: FruitPrimitive, placed: _PlacedFruit, stems: list[CylinderChain],
                 stem_x: np.ndarray, cfg: CropRowConfig) -> bool:
    """No overlap with placed fruit (vertical cylinders) nor with other stems.

    A vectorised prefilter drops what is farther than the clearance along z or x (then surely clear, so
    the decisions, and with them the random stream, are those of testing everything); the survivors get
    the exact test.
    """
    sep = cfg.fruit_min_separation_m
    c = placed.centre[:placed.n]
    near = np.abs(f.centre[2] - c[:, 2]) < 0.5 * (f.height + placed.height[:placed.n]) + sep
    near &= np.abs(f.centre[0] - c[:, 0]) < f.radius + placed.radius[:placed.n] + sep
    for g in np.flatnonzero(near):
        if np.linalg.norm(f.centre[:2] - c[g, :2]) < f.radius + placed.radius[g] + sep:
            return False
    # A stem's axis lies within its points' x range [lo, hi]: farther than the clearance (plus a margin for
    # rounding) from that range, the fruit is surely clear of it.
    slack = f.radius + stem_x[:, 2] + 2 * cfg.wire_radius_m + 0.005 + 1e-6
    for k in np.flatnonzero((f.centre[0] > stem_x[:, 0] - slack) & (f.centre[0] < stem_x[:, 1] + slack)):
        s = stems[k]
        if s.instance == f.stem_instance:
            continue
        reach = f.radius + s.radius + 2 * cfg.wire_radius_m + 0.005
        axis_xy = np.array([np.interp(f.centre[2], s.points[:, 2], s.points[:, k]) for k in (0, 1)])
        if np.linalg.norm(f.centre[:2] - axis_xy) < reach:
            return False
    return True


def leaf_outline(leaf: LeafPrimitive, n: int = 24) -> np.ndarray:
    """(n, 3) points on the blade's elliptic outline, world frame."""
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    side = np.cross(leaf.normal, leaf.major)
    return (leaf.centre[None] + 0.5 * leaf.length * np.cos(t)[:, None] * leaf.major[None]
            + 0.5 * leaf.width * np.sin(t)[:, None] * side[None])


def _leaf_clear(leaf: LeafPrimitive, centres: np.ndarray, scales: np.ndarray, cfg: CropRowConfig) -> bool:
    """No blade point (outline, half-outline and centre) inside a fruit's ellipsoid (``centres``, semi-axes
    ``scales``, both (F, 3)), and, with a free band, no fruit centre within the band's height of the leaf."""
    if not len(centres):
        return True
    if cfg.leaf_free_band_m > 0 and np.any(np.abs(leaf.centre[2] - centres[:, 2]) < cfg.leaf_free_band_m):
        return False
    outline = leaf_outline(leaf, 16)
    pts = np.concatenate([outline, 0.5 * (outline + leaf.centre[None]), leaf.centre[None]])
    inside = np.sum(((pts[None] - centres[:, None]) / scales[:, None]) ** 2, axis=2) < 1.0
    return not bool(inside.any())
