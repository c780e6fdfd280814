"""The greenhouse behind the crop row, with depth returns: a second crop row, the floor, heating pipes, posts.

Issue 14 (randomised sensor domain): a segmenter trained on renders must learn to reject what lies beyond
the row it works on, so the background has to be there, at its real depth. Without it (the default) the
renderer shows a dark void with no returns beyond the row (``rgbd_camera.BACKGROUND_RGB``).

Layout (world frame of ``crop_row``: x along the rail, y from the aisle into the crop, z up): the camera
looks along +y from the aisle (y ≈ −0.3…−0.15 m) at the row (``row_y_m``, 0.65 m). Behind it, every object
lies 1–2 m beyond the row by default (issue 14 asks for 1–3 m; with the cameras' 3.0 m ``depth_max_m`` and
the platform camera 0.9 m in front of the row, anything more than ~2.05 m behind the row gives no return,
so the defaults stop at 2.0 m; a larger range is accepted and simply renders without depth there):

- a second crop row (stems, leaves and fruit generated like the row itself, without support wires: a
  1.5 mm wire at ≥ 2 m is under a pixel), ``second_row_offset_range_m`` behind the row;
- the floor, a plane at ``floor_z_m`` under everything, white ground foil or concrete;
- 2–4 heating pipes (the pipe rail of the next aisle), horizontal along x at 0.1–0.35 m;
- square posts of the greenhouse frame every 2–4 m along x.

All of it is background in the truth (``RgbdRender.true_background``), labelled OTHER with no instance,
and none of it is an obstacle of the row (``CropRow.as_obstacle_map`` and ``CropRow.hard_distance`` leave
it out: it is beyond the arm's reach). Its geometry is drawn from a generator of its own (see
``crop_row.generate_crop_row``), so turning the background on never moves anything of the row.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from harvest.core.header import check_array

if TYPE_CHECKING:   # only for annotations: crop_row imports this module
    from harvest.mapping.types import CylinderChain, FruitPrimitive
    from harvest.sim.crop_row import FruitColour, LeafPrimitive


@dataclass(frozen=True, slots=True)
class BackgroundConfig:
    """What lies behind the row and where. Lengths in m, colours RGB 0–255; offsets are measured from the
    row's stem line (``CropRowConfig.row_y_m``) into the crop (+y)."""

    second_row: bool = True
    # Issue 14: 1–3 m behind the row; capped at 2.0 m by the cameras' 3.0 m depth range (module docstring).
    second_row_offset_range_m: tuple[float, float] = (1.2, 2.0)
    # ASSUMPTION: the sweet-pepper mix (red, yellow, green) for every preset, so that far red fruit, the
    # negative a colour segmenter most needs, are always there (set the row's own weights to mimic it).
    second_row_colour_weights: tuple[float, float, float] = (0.5, 0.3, 0.2)
    floor: bool = True
    floor_z_m: float = 0.0
    # ASSUMPTION: white-grey ground foil (the usual greenhouse floor cover) or bare concrete; one per row.
    floor_rgbs: tuple[tuple[int, int, int], ...] = ((190, 190, 185), (130, 128, 124))
    # ASSUMPTION: a pipe-rail heating system (Ø51 mm steel tubes) at the foot of the next row.
    n_pipes_range: tuple[int, int] = (2, 4)
    pipe_radius_m: float = 0.025
    pipe_z_range_m: tuple[float, float] = (0.1, 0.35)
    pipe_offset_range_m: tuple[float, float] = (1.0, 2.0)
    pipe_rgb: tuple[int, int, int] = (165, 168, 172)       # metallic grey
    # ASSUMPTION: the greenhouse frame's steel columns, galvanised, in one line across the view.
    post_spacing_range_m: tuple[float, float] = (2.0, 4.0)
    post_width_range_m: tuple[float, float] = (0.06, 0.12)
    post_offset_range_m: tuple[float, float] = (1.0, 2.0)
    post_height_m: float = 4.0
    post_rgb: tuple[int, int, int] = (150, 153, 150)
    # The background spans the row's x range widened by this on both sides: at 3 m depth the 70° camera
    # sees ±2.1 m round its axis.
    view_margin_m: float = 2.5

    def __post_init__(self):
        for name in ("second_row_offset_range_m", "pipe_z_range_m", "pipe_offset_range_m", "post_spacing_range_m",
                     "post_width_range_m", "post_offset_range_m"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"BackgroundConfig.{name}: need 0 <= low <= high, got ({lo}, {hi})")
        for name in ("second_row_offset_range_m", "pipe_offset_range_m", "post_offset_range_m",
                     "post_spacing_range_m", "post_width_range_m"):
            if not getattr(self, name)[0] > 0:
                raise ValueError(f"BackgroundConfig.{name}: low must be > 0, got {getattr(self, name)[0]}")
        lo, hi = self.n_pipes_range
        if not 0 <= lo <= hi:
            raise ValueError(f"BackgroundConfig.n_pipes_range: need 0 <= low <= high, got ({lo}, {hi})")
        for name in ("pipe_radius_m", "post_height_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"BackgroundConfig.{name}: must be > 0, got {getattr(self, name)}")
        if not self.view_margin_m >= 0:
            raise ValueError(f"BackgroundConfig.view_margin_m: must be >= 0, got {self.view_margin_m}")
        w = self.second_row_colour_weights
        if len(w) != 3 or min(w) < 0 or not sum(w) > 0:
            raise ValueError(f"BackgroundConfig.second_row_colour_weights: need 3 weights >= 0 with a positive "
                             f"sum, got {w}")
        if not self.floor_rgbs:
            raise ValueError("BackgroundConfig.floor_rgbs: need at least one colour")
        for name, colours in (("floor_rgbs", self.floor_rgbs), ("pipe_rgb", (self.pipe_rgb,)),
                              ("post_rgb", (self.post_rgb,))):
            for rgb in colours:
                if len(rgb) != 3 or not all(0 <= v <= 255 for v in rgb):
                    raise ValueError(f"BackgroundConfig.{name}: need RGB values in 0..255, got {rgb}")


@dataclass(frozen=True, slots=True)
class FloorPlane:
    """A horizontal rectangle at height ``z`` over ``x_range`` × ``y_range`` (m)."""

    z: float
    x_range: tuple[float, float]
    y_range: tuple[float, float]
    rgb: tuple[int, int, int]


@dataclass(frozen=True, slots=True)
class Pipe:
    """A straight cylinder from ``start`` to ``end`` (heating pipe)."""

    start: np.ndarray    # (3,) float64 m
    end: np.ndarray      # (3,) float64 m
    radius: float
    rgb: tuple[int, int, int]

    def __post_init__(self):
        check_array(self, "start", np.float64, (3,))
        check_array(self, "end", np.float64, (3,))


@dataclass(frozen=True, slots=True)
class Post:
    """A vertical square column standing on the floor: centre (x, y), edge ``width``, ``height`` (m)."""

    centre_xy: np.ndarray   # (2,) float64 m
    width: float
    height: float
    z0: float
    rgb: tuple[int, int, int]

    def __post_init__(self):
        check_array(self, "centre_xy", np.float64, (2,))


@dataclass(frozen=True, slots=True)
class RowBackground:
    """The background of one row (empty: no background). The second row's primitives keep the instance
    numbers of their own generated row; in the truth they are all background (OTHER, no instance)."""

    stems: tuple[CylinderChain, ...] = ()
    fruit: tuple[FruitPrimitive, ...] = ()
    fruit_colours: tuple[FruitColour, ...] = ()
    leaves: tuple[LeafPrimitive, ...] = ()
    floor: FloorPlane | None = None
    pipes: tuple[Pipe, ...] = ()
    posts: tuple[Post, ...] = ()

    def __len__(self) -> int:
        return (len(self.stems) + len(self.fruit) + len(self.leaves) + (self.floor is not None) + len(self.pipes)
                + len(self.posts))


def generate_structures(cfg: BackgroundConfig, rng: np.random.Generator, row_y_m: float,
                        x_range: tuple[float, float]) -> tuple[FloorPlane | None, tuple[Pipe, ...], tuple[Post, ...]]:
    """The floor, pipes and posts behind a row at ``row_y_m`` spanning ``x_range`` (widened by the margin).

    Draws in a fixed order (floor colour, pipes, posts), each only when its part is on."""
    x0, x1 = x_range[0] - cfg.view_margin_m, x_range[1] + cfg.view_margin_m
    far = row_y_m + max(cfg.second_row_offset_range_m[1], cfg.pipe_offset_range_m[1], cfg.post_offset_range_m[1])
    floor = None
    if cfg.floor:
        rgb = cfg.floor_rgbs[int(rng.integers(len(cfg.floor_rgbs)))]
        # From well behind the camera (the aisle) to beyond the farthest object and the depth range.
        floor = FloorPlane(float(cfg.floor_z_m), (x0, x1), (row_y_m - 3.0, far + 2.0), tuple(int(v) for v in rgb))
    pipes = []
    n_pipes = int(rng.integers(cfg.n_pipes_range[0], cfg.n_pipes_range[1] + 1))
    for _ in range(n_pipes):
        y = row_y_m + float(rng.uniform(*cfg.pipe_offset_range_m))
        z = cfg.floor_z_m + float(rng.uniform(*cfg.pipe_z_range_m))
        pipes.append(Pipe(np.array([x0, y, z]), np.array([x1, y, z]), float(cfg.pipe_radius_m),
                          tuple(int(v) for v in cfg.pipe_rgb)))
    posts = []
    y_posts = row_y_m + float(rng.uniform(*cfg.post_offset_range_m))
    x = x0 + float(rng.uniform(0.0, cfg.post_spacing_range_m[1]))
    while x < x1:
        width = float(rng.uniform(*cfg.post_width_range_m))
        posts.append(Post(np.array([x, y_posts]), width, float(cfg.post_height_m), float(cfg.floor_z_m),
                          tuple(int(v) for v in cfg.post_rgb)))
        x += float(rng.uniform(*cfg.post_spacing_range_m))
    return floor, tuple(pipes), tuple(posts)
