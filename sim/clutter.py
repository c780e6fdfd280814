"""Clutter the map builder's fitting rejects, with its truth: short stem stubs, a stray tie wire, a box.

Issue 11 ("mapping the planner can trust"): primitive fitting drops stems under 0.15 m, wire points more
than 3 cm from a fitted stem and every point labelled OTHER, yet each is as hard as a stem to the arm. A
row generated with a ``ClutterConfig`` holds such obstacles (``CropRow.clutter``), so a bench can measure
whether the collision world still blocks them. They are hard truth (``CropRow.hard_distance``) but never
part of the primitives map (``CropRow.as_obstacle_map``), which is what a perfect fitter would return.

Placement draws from the row's generator after everything else in the row, so turning clutter on never
moves a stem, wire, fruit or leaf. Every object keeps clear of every fruit (so fruit stay reachable),
stem and other clutter object; clearances are measured from points sampled on its surface.

Also here: the vectorised signed distances of the row's primitives (finite cylinders of a chain, the
vertical fruit cylinder, oriented boxes), shared by placement and ``CropRow.hard_distance``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harvest.core.header import check_array
from harvest.mapping.fruit_geometry import azimuth_direction
from harvest.mapping.types import CylinderChain, FruitPrimitive
from harvest.perception.types import Label

#: Points × primitives per block of the distance computations (bounds the scratch memory, ~16 MB per array).
_BLOCK = 1 << 21


class ClutterError(ValueError):
    """The clutter asked for cannot be placed with its clearances (the row is too crowded for it)."""


@dataclass(frozen=True, slots=True)
class ClutterConfig:
    """What clutter a row holds and where; counts 0 switch a kind off. Lengths in m, angles in degrees.

    Positions are drawn round an anchor stem (chosen at random): at a horizontal distance from its axis,
    at an azimuth φ within ``front_azimuth_max_deg`` of the aisle (φ = 0, the fruit convention), at a
    height in ``z_range_m``. The draws come from the row's generator, so the row's seed seeds them too.
    """

    n_stubs: int = 2
    n_wires: int = 1
    n_boxes: int = 1
    # ASSUMPTION: the fruit height band (Bac 2015 §2.2.2 ~1 m working height), where clutter matters to the arm.
    z_range_m: tuple[float, float] = (0.5, 1.3)
    # ASSUMPTION: clutter hangs on the aisle side of the stems, where the arm approaches and the camera sees.
    front_azimuth_max_deg: float = 75.0
    # ASSUMPTION: stubs of pruned side shoots or broken stems, shorter than the fitter's 0.15 m minimum.
    stub_height_range_m: tuple[float, float] = (0.05, 0.12)
    stub_tilt_max_deg: float = 20.0               # ASSUMPTION: off vertical, about a random horizontal axis
    stub_distance_range_m: tuple[float, float] = (0.04, 0.10)   # anchor stem axis → stub base (ASSUMPTION)
    stub_stem_clearance_m: float = 0.02           # stub surface → any stem or wire (a separate obstacle)
    # ASSUMPTION: a loose tie wire end, bent; at least wire_stem_clearance_m from every stem surface, so
    # it is farther than the segmenter's 3 cm wire-to-stem reach from any stem axis.
    wire_length_range_m: tuple[float, float] = (0.10, 0.20)
    wire_segments: int = 4
    wire_bend_max_deg: float = 35.0               # turn between consecutive segments
    wire_elevation_max_deg: float = 60.0          # first segment's angle above/below horizontal
    wire_distance_range_m: tuple[float, float] = (0.08, 0.16)   # anchor stem axis → wire start
    wire_stem_clearance_m: float = 0.05
    # ASSUMPTION: a clip, pipe bracket or label holder: a box of 3–6 cm edges, upright, turned about z.
    box_edge_range_m: tuple[float, float] = (0.03, 0.06)
    box_distance_range_m: tuple[float, float] = (0.06, 0.14)    # anchor stem axis → box centre
    box_stem_clearance_m: float = 0.01
    # ASSUMPTION: blue plastic (a label holder): a hue no colour class of the segmenter claims, so it is OTHER
    # wherever it hangs (a grey bracket would be a wire by colour, OTHER only 3 cm from every stem axis).
    box_rgb: tuple[int, int, int] = (40, 80, 170)
    fruit_clearance_m: float = 0.01               # every clutter surface → every fruit cylinder
    clutter_clearance_m: float = 0.01             # between clutter objects
    sample_spacing_m: float = 0.003               # surface sampling of the clearance tests
    max_attempts: int = 500                       # per object, then ClutterError

    def __post_init__(self):
        for name in ("n_stubs", "n_wires", "n_boxes"):
            if getattr(self, name) < 0:
                raise ValueError(f"ClutterConfig.{name}: must be >= 0, got {getattr(self, name)}")
        if self.wire_segments < 1 or self.max_attempts < 1:
            raise ValueError("ClutterConfig.wire_segments and max_attempts: must be >= 1")
        for name in ("z_range_m", "stub_height_range_m", "stub_distance_range_m", "wire_length_range_m",
                     "wire_distance_range_m", "box_edge_range_m", "box_distance_range_m"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"ClutterConfig.{name}: need 0 <= low <= high, got ({lo}, {hi})")
        for name in ("stub_stem_clearance_m", "wire_stem_clearance_m", "box_stem_clearance_m", "fruit_clearance_m",
                     "clutter_clearance_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"ClutterConfig.{name}: must be >= 0, got {getattr(self, name)}")
        if not self.sample_spacing_m > 0:
            raise ValueError(f"ClutterConfig.sample_spacing_m: must be > 0, got {self.sample_spacing_m}")


@dataclass(frozen=True, slots=True)
class BoxObstacle:
    """A hard box no fitted primitive explains (a clip, bracket, label holder); labelled OTHER."""

    instance: int
    centre: np.ndarray          # (3,) float64 m, world
    half_extents: np.ndarray    # (3,) float64 m, along the box axes
    rotation: np.ndarray        # (3, 3) float64 world_R_box: columns are the box axes in the world
    rgb: tuple[int, int, int] = (40, 80, 170)
    label: Label = Label.OTHER

    def __post_init__(self):
        check_array(self, "centre", np.float64, (3,))
        check_array(self, "half_extents", np.float64, (3,))
        check_array(self, "rotation", np.float64, (3, 3))
        if not np.all(self.half_extents > 0):
            raise ValueError(f"BoxObstacle.half_extents: must be > 0, got {self.half_extents}")
        if not np.allclose(self.rotation.T @ self.rotation, np.eye(3), atol=1e-9):
            raise ValueError("BoxObstacle.rotation: must be a rotation matrix")


@dataclass(frozen=True, slots=True)
class RowClutter:
    """The clutter of one row: stubs (STEM chains), stray wires (WIRE chains) and boxes (OTHER)."""

    stubs: tuple[CylinderChain, ...] = ()
    wires: tuple[CylinderChain, ...] = ()
    boxes: tuple[BoxObstacle, ...] = ()

    def named(self) -> tuple[tuple[str, CylinderChain | BoxObstacle], ...]:
        """Each object with a name: ``stub_0``, ``stub_1``, ``wire_0``, ``box_0`` ..."""
        return (*((f"stub_{i}", s) for i, s in enumerate(self.stubs)),
                *((f"wire_{i}", w) for i, w in enumerate(self.wires)),
                *((f"box_{i}", b) for i, b in enumerate(self.boxes)))

    def __len__(self) -> int:
        return len(self.stubs) + len(self.wires) + len(self.boxes)


# ---------------------------------------------------------------- signed distances (vectorised)

def _blocks(n: int, per_point: int):
    step = max(1, _BLOCK // max(per_point, 1))
    for lo in range(0, n, step):
        yield slice(lo, min(n, lo + step))


def chain_distance(points: np.ndarray, chains) -> np.ndarray:
    """(N,) signed distance from points (N, 3) to the union of the chains' finite cylinders (flat ends),
    exactly the segments the renderer and the collision scene build; +inf without chains."""
    chains = tuple(chains)
    if not chains:
        return _cylinders_distance(points, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    return _cylinders_distance(points, np.concatenate([c.points[:-1] for c in chains]),
                               np.concatenate([c.points[1:] for c in chains]),
                               np.concatenate([np.full(len(c.points) - 1, c.radius) for c in chains]))


def fruit_distance(points: np.ndarray, fruit) -> np.ndarray:
    """(N,) signed distance to the fruit's vertical collision cylinders (the hull of the rendered
    ellipsoid, Bac 2015 §2.3.1); +inf without fruit."""
    fruit = tuple(fruit)
    c = np.array([f.centre for f in fruit], float).reshape(-1, 3)
    up = np.array([[0.0, 0.0, 0.5 * f.height] for f in fruit], float).reshape(-1, 3)
    return _cylinders_distance(points, c - up, c + up, np.array([f.radius for f in fruit], float))


def _cylinders_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(N,) signed distance to the union of flat-ended cylinders with axes a[k]→b[k] and radii r[k]."""
    points = np.asarray(points, float).reshape(-1, 3)
    out = np.full(len(points), np.inf)
    length = np.linalg.norm(b - a, axis=1)
    keep = length > 1e-12
    if not keep.any() or not len(points):
        return out
    a, r, length = a[keep], r[keep], length[keep]
    u = (b[keep] - a) / length[:, None]
    for s in _blocks(len(points), len(a)):
        v = points[s, None, :] - a[None]                              # (n, S, 3)
        t = np.einsum("nsk,sk->ns", v, u)
        radial = np.linalg.norm(v - t[..., None] * u[None], axis=2)
        dx = radial - r[None]
        dy = np.abs(t - 0.5 * length[None]) - 0.5 * length[None]
        d = np.minimum(np.maximum(dx, dy), 0.0) + np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
        out[s] = d.min(axis=1)
    return out


def box_distance(points: np.ndarray, boxes) -> np.ndarray:
    """(N,) signed distance to the union of oriented boxes; +inf without boxes."""
    points = np.asarray(points, float).reshape(-1, 3)
    boxes = tuple(boxes)
    out = np.full(len(points), np.inf)
    if not boxes or not len(points):
        return out
    c = np.array([b.centre for b in boxes], float)
    half = np.array([b.half_extents for b in boxes], float)
    rot = np.array([b.rotation for b in boxes], float)                 # (B, 3, 3) world_R_box
    for s in _blocks(len(points), len(c)):
        q = np.abs(np.einsum("bji,nbj->nbi", rot, points[s, None, :] - c[None])) - half[None]   # box frame
        d = np.linalg.norm(np.maximum(q, 0.0), axis=2) + np.minimum(q.max(axis=2), 0.0)
        out[s] = d.min(axis=1)
    return out


def clutter_distance(points: np.ndarray, clutter: RowClutter) -> np.ndarray:
    """(N,) signed distance to the nearest clutter surface; +inf without clutter."""
    return np.minimum(chain_distance(points, (*clutter.stubs, *clutter.wires)), box_distance(points, clutter.boxes))


# ---------------------------------------------------------------- surface samples

def chain_surface_points(chain: CylinderChain, spacing_m: float = 0.005) -> np.ndarray:
    """(K, 3) points on the chain's cylinder walls (rings every ``spacing_m``) and on its two end discs."""
    n_around = max(6, int(np.ceil(2 * np.pi * chain.radius / spacing_m)))
    ang = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    out = []
    for a, b in zip(*chain.segments):
        axis = b - a
        length = float(np.linalg.norm(axis))
        if length < 1e-12:
            continue
        u = axis / length
        e1 = np.cross(u, [0.0, 0.0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(u, e1)
        t = np.linspace(0.0, length, max(2, int(np.ceil(length / spacing_m)) + 1))
        ring = chain.radius * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)     # (A, 3)
        out.append((a[None, None] + t[:, None, None] * u[None, None] + ring[None]).reshape(-1, 3))
    for end, nxt in ((chain.points[0], chain.points[1]), (chain.points[-1], chain.points[-2])):
        u = (end - nxt) / max(np.linalg.norm(end - nxt), 1e-12)
        e1 = np.cross(u, [0.0, 0.0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(u, e1)
        rad = np.linspace(0.0, chain.radius, max(2, int(np.ceil(chain.radius / spacing_m)) + 1))[1:-1]
        disc = (rad[:, None, None] * (np.cos(ang)[None, :, None] * e1 + np.sin(ang)[None, :, None] * e2)).reshape(-1, 3)
        out.append(end[None] + np.concatenate([np.zeros((1, 3)), disc]))
    return np.concatenate(out)


def box_surface_points(box: BoxObstacle, spacing_m: float = 0.005) -> np.ndarray:
    """(K, 3) points on a grid over the box's six faces, world frame."""
    out = []
    for k in range(3):
        i, j = [m for m in range(3) if m != k]
        gi, gj = (np.linspace(-box.half_extents[m], box.half_extents[m],
                              max(2, int(np.ceil(2 * box.half_extents[m] / spacing_m)) + 1)) for m in (i, j))
        mi, mj = np.meshgrid(gi, gj, indexing="ij")
        for sign in (-1.0, 1.0):
            q = np.zeros((mi.size, 3))
            q[:, i], q[:, j], q[:, k] = mi.ravel(), mj.ravel(), sign * box.half_extents[k]
            out.append(q)
    local = np.concatenate(out)
    return box.centre[None] + local @ box.rotation.T


def surface_points(obstacle: CylinderChain | BoxObstacle, spacing_m: float = 0.005) -> np.ndarray:
    """(K, 3) surface samples of a clutter object (see ``chain_surface_points``, ``box_surface_points``)."""
    if isinstance(obstacle, BoxObstacle):
        return box_surface_points(obstacle, spacing_m)
    return chain_surface_points(obstacle, spacing_m)


# ---------------------------------------------------------------- placement

@dataclass(slots=True)
class _Placed:
    """The hard things a new clutter object must keep clear of."""

    stems: tuple[CylinderChain, ...]          # stems and their support wires
    fruit: tuple[FruitPrimitive, ...]
    clutter: list = field(default_factory=list)

    def clear(self, pts: np.ndarray, stem_clearance: float, cfg: ClutterConfig) -> bool:
        if chain_distance(pts, self.stems).min(initial=np.inf) < stem_clearance:
            return False
        if fruit_distance(pts, self.fruit).min(initial=np.inf) < cfg.fruit_clearance_m:
            return False
        chains = tuple(o for o in self.clutter if isinstance(o, CylinderChain))
        boxes = tuple(o for o in self.clutter if isinstance(o, BoxObstacle))
        near = np.minimum(chain_distance(pts, chains), box_distance(pts, boxes))
        return bool(near.min(initial=np.inf) >= cfg.clutter_clearance_m)


def _anchor(rng: np.random.Generator, cfg: ClutterConfig, stems, distance_range, z: float) -> np.ndarray:
    """A point at height ``z``, at a horizontal distance from a random stem's axis, on the aisle side."""
    stem = stems[int(rng.integers(len(stems)))]
    axis_xy = np.array([np.interp(z, stem.points[:, 2], stem.points[:, k]) for k in (0, 1)])
    azimuth = np.radians(rng.uniform(-cfg.front_azimuth_max_deg, cfg.front_azimuth_max_deg))
    return np.array([*axis_xy, z]) + float(rng.uniform(*distance_range)) * azimuth_direction(azimuth)


def _unit(elevation: float, heading: float) -> np.ndarray:
    return np.array([np.cos(elevation) * np.cos(heading), np.cos(elevation) * np.sin(heading), np.sin(elevation)])


def _draw_stub(rng, cfg: ClutterConfig, stems, radius: float, instance: int) -> CylinderChain:
    height = float(rng.uniform(*cfg.stub_height_range_m))
    z0 = float(rng.uniform(cfg.z_range_m[0], max(cfg.z_range_m[0], cfg.z_range_m[1] - height)))
    base = _anchor(rng, cfg, stems, cfg.stub_distance_range_m, z0)
    tilt = np.radians(rng.uniform(0.0, cfg.stub_tilt_max_deg))
    direction = _unit(0.5 * np.pi - tilt, float(rng.uniform(0.0, 2 * np.pi)))
    return CylinderChain(Label.STEM, instance, np.stack([base, base + height * direction]), radius)


def _draw_wire(rng, cfg: ClutterConfig, stems, radius: float, instance: int) -> CylinderChain:
    length = float(rng.uniform(*cfg.wire_length_range_m))
    start = _anchor(rng, cfg, stems, cfg.wire_distance_range_m, float(rng.uniform(*cfg.z_range_m)))
    elevation = np.radians(rng.uniform(-cfg.wire_elevation_max_deg, cfg.wire_elevation_max_deg))
    heading = float(rng.uniform(0.0, 2 * np.pi))
    pts = [start]
    step = length / cfg.wire_segments
    for _ in range(cfg.wire_segments):
        pts.append(pts[-1] + step * _unit(elevation, heading))
        bend = np.radians(cfg.wire_bend_max_deg)
        elevation = float(np.clip(elevation + rng.uniform(-bend, bend), -0.5 * np.pi, 0.5 * np.pi))
        heading += float(rng.uniform(-bend, bend))
    return CylinderChain(Label.WIRE, instance, np.stack(pts), radius)


def _draw_box(rng, cfg: ClutterConfig, stems, instance: int) -> BoxObstacle:
    half = 0.5 * rng.uniform(*cfg.box_edge_range_m, size=3)
    zc = float(rng.uniform(cfg.z_range_m[0] + half[2], max(cfg.z_range_m[0] + half[2], cfg.z_range_m[1] - half[2])))
    centre = _anchor(rng, cfg, stems, cfg.box_distance_range_m, zc)
    yaw = float(rng.uniform(0.0, 0.5 * np.pi))
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    return BoxObstacle(instance, centre, half, rot, tuple(int(v) for v in cfg.box_rgb))


def generate_clutter(cfg: ClutterConfig, rng: np.random.Generator, stems: tuple[CylinderChain, ...],
                     wires: tuple[CylinderChain, ...], fruit: tuple[FruitPrimitive, ...], stem_radius_m: float,
                     wire_radius_m: float, first_instance: int) -> RowClutter:
    """Place stubs, then wires, then boxes by rejection sampling; instances count up from ``first_instance``
    (after the row's stems, so no STEM or WIRE instance is shared). Raises ClutterError when crowded."""
    if cfg.n_stubs + cfg.n_wires + cfg.n_boxes == 0:
        return RowClutter()
    if not stems:
        raise ClutterError("clutter is placed round the row's stems, and the row has none")
    placed = _Placed((*stems, *wires), tuple(fruit))
    made: dict[str, list] = {"stub": [], "wire": [], "box": []}
    instance = first_instance
    kinds = (("stub", cfg.n_stubs, cfg.stub_stem_clearance_m, lambda i: _draw_stub(rng, cfg, stems, stem_radius_m, i)),
             ("wire", cfg.n_wires, cfg.wire_stem_clearance_m, lambda i: _draw_wire(rng, cfg, stems, wire_radius_m, i)),
             ("box", cfg.n_boxes, cfg.box_stem_clearance_m, lambda i: _draw_box(rng, cfg, stems, i)))
    for kind, count, stem_clearance, draw in kinds:
        for _ in range(count):
            for _attempt in range(cfg.max_attempts):
                obj = draw(instance)
                if placed.clear(surface_points(obj, cfg.sample_spacing_m), stem_clearance, cfg):
                    break
            else:
                raise ClutterError(f"could not place {kind} {len(made[kind])} "
                                   f"in {cfg.max_attempts} attempts with its clearances (stems "
                                   f"{stem_clearance} m, fruit {cfg.fruit_clearance_m} m): the row is too crowded")
            made[kind].append(obj)
            placed.clutter.append(obj)
            instance += 1
    return RowClutter(tuple(made["stub"]), tuple(made["wire"]), tuple(made["box"]))
