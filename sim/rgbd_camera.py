"""Simulated RGB-D camera: Open3D ray casting of the crop row, with colour, noisy depth and truth labels.

Depth noise follows the axial model of Nguyen, Izadi & Lovell (2012, "Modeling Kinect sensor noise for
improved 3D reconstruction and tracking"): σ_z = 1.2 mm + 1.9 mm·(z − 0.4 m)². Returns are dropped at
grazing incidence (the same paper: noise explodes towards 90°) and on the far side of depth edges
(occlusion shadow / mixed pixels of structured-light and time-of-flight sensors).

Surfaces carry a procedural 3-D texture (value noise fixed to the surface, so both cameras of a stereo
pair see the same pattern) and per-frame lighting variation (gain, colour balance, light direction).

Issue 14's randomised sensor domain adds, each off by default (``RgbdCameraConfig.randomised()`` turns them
on): a per-frame sensor-noise level, Blinn-Phong specular highlights scaled per class (``GLOSSINESS``),
cast shadows (one ray per pixel towards the light), partly ripe fruit colours and a background with depth
returns (``sim/background.py``; truth in ``RgbdRender.true_background``). With the defaults a render is the
render of before, bit for bit: a new random draw happens only when its knob is on.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from harvest.core.header import Header
from harvest.mapping.collision_scene import cylinder_pose_along
from harvest.mapping.types import CylinderChain, FruitPrimitive
from harvest.perception.open3d_loader import o3d
from harvest.perception.types import CameraModel, Label, RgbdFrame
from harvest.sim.background import FloorPlane, Pipe, Post
from harvest.sim.clutter import BoxObstacle
from harvest.sim.crop_row import CropRow, FruitColour, LeafPrimitive

# Base colours (RGB) per class; per-instance tint, texture and lighting are added on top. Stems are a
# lighter yellow-green than leaves; green fruit have nearly the leaves' colour (geometry must separate them).
CLASS_COLOUR = {
    Label.FRUIT: (200, 30, 25),
    Label.STEM: (90, 150, 45),
    Label.WIRE: (150, 150, 155),
    Label.LEAF: (35, 95, 65),
}
FRUIT_COLOUR = {FruitColour.RED: (200, 30, 25), FruitColour.YELLOW: (230, 180, 20),
                FruitColour.GREEN: (40, 105, 55)}
BACKGROUND_RGB = (20, 20, 25)   # dark greenhouse beyond the row: no depth return

#: Shading = AMBIENT + DIFFUSE · |cos(light, normal)|; a point in a cast shadow keeps only AMBIENT (sky light).
AMBIENT = 0.45
DIFFUSE = 0.55
#: ASSUMPTION: relative specular reflectance per class, for the Blinn-Phong highlights of issue 14. Sweet
#: peppers and tomatoes have waxy, very glossy skins; the support wire is metal; leaves have a thin waxy
#: cuticle; stems are matt and hairy; everything else (boxes, background structures) is mostly matt.
GLOSSINESS = {Label.FRUIT: 1.0, Label.WIRE: 0.8, Label.LEAF: 0.25, Label.STEM: 0.15, Label.OTHER: 0.1}
#: Background structures: metal pipes shine like the wire, galvanised posts a little, foil or concrete barely.
GLOSSINESS_PIPE = 0.8
GLOSSINESS_POST = 0.3
GLOSSINESS_FLOOR = 0.1
#: Colour of a highlight before gain and balance: near-white (the light source's colour, not the surface's).
SPECULAR_RGB = (255.0, 252.0, 245.0)
#: ASSUMPTION: a mirror reflection of the sun or a lamp is far brighter than any diffuse surface, so at full
#: strength a highlight is twice full scale and clips white in every channel, as on real images of peppers.
SPECULAR_PEAK = 2.0
#: Shadow rays start this far off the surface along its normal, so they do not hit their own triangle.
SHADOW_RAY_OFFSET_M = 0.001


@dataclass(frozen=True, slots=True)
class RgbdCameraConfig:
    width: int = 640
    height: int = 480
    fx: float = 460.0        # px: about 70° horizontal field of view at 640 px
    fy: float = 460.0
    depth_min_m: float = 0.2
    depth_max_m: float = 3.0
    noise_a_m: float = 0.0012     # Nguyen 2012: σ_z = a + b (z − c)²
    noise_b_per_m: float = 0.0019
    noise_c_m: float = 0.4
    grazing_cos_min: float = 0.12  # returns with |cos(incidence)| below this are dropped
    edge_jump_m: float = 0.02      # a pixel this much farther than a 3×3 neighbour is on a depth edge ...
    edge_dropout_p: float = 0.8    # ... and gives no return with this probability
    colour_noise_sigma: float = 3.0
    light_gain_range: tuple[float, float] = (0.75, 1.2)   # per-frame exposure / daylight variation
    light_balance_sigma: float = 0.04                     # per-frame per-channel gain spread
    texture_amplitude: float = 0.35                       # ± relative brightness of the surface texture
    depth_noise: bool = True
    # ---- issue 14, randomised sensor domain; the defaults keep the frames of before bit for bit ----
    colour_noise_sigma_max: float = 0.0    # > colour_noise_sigma: per-frame σ ~ U(colour_noise_sigma, this)
    light_direction_sigma: float = 0.35    # spread of the light direction round the camera's back axis
    light_above_horizon: bool = False      # the drawn light direction's z made >= 0 (sun, lamps: from above)
    specular_strength_max: float = 0.0     # > 0: per-frame highlight strength ~ U(0, this)
    specular_shininess: float = 40.0       # Blinn-Phong exponent (ASSUMPTION: a waxy fruit skin)
    cast_shadows: bool = False             # points the light cannot reach keep only the ambient term

    def __post_init__(self):
        _check_domain_fields(self)

    @classmethod
    def randomised(cls, **overrides) -> "RgbdCameraConfig":
        """Issue 14's randomised sensor domain: exposure 0.3–1.7×, white balance σ 0.15 per channel, sensor
        noise σ 2–12 per frame, light from anywhere in front of the row above the horizon (direction σ 0.8),
        specular highlights up to 0.8 and cast shadows. Geometry and intrinsics stay the defaults."""
        return cls(**{**RANDOMISED_CAMERA, **overrides})


#: The camera fields ``randomised()`` sets, shared by the RGB-D and the stereo config (issue 14 ranges).
RANDOMISED_CAMERA = {"light_gain_range": (0.3, 1.7), "light_balance_sigma": 0.15, "colour_noise_sigma": 2.0,
                     "colour_noise_sigma_max": 12.0, "light_direction_sigma": 0.8, "light_above_horizon": True,
                     "specular_strength_max": 0.8, "cast_shadows": True}


def _check_domain_fields(config) -> None:
    """ValueError naming the field for bad lighting/noise settings (RgbdCameraConfig, StereoCameraConfig)."""
    name = type(config).__name__
    lo, hi = config.light_gain_range
    if not 0 < lo <= hi:
        raise ValueError(f"{name}.light_gain_range: need 0 < low <= high, got ({lo}, {hi})")
    for f in ("light_balance_sigma", "colour_noise_sigma", "colour_noise_sigma_max", "light_direction_sigma",
              "specular_strength_max", "texture_amplitude"):
        if not getattr(config, f) >= 0:
            raise ValueError(f"{name}.{f}: must be >= 0, got {getattr(config, f)}")
    if not config.specular_shininess > 0:
        raise ValueError(f"{name}.specular_shininess: must be > 0, got {config.specular_shininess}")


def platform_camera_pose(rail_position: float, y: float = -0.25, z: float = 0.9) -> np.ndarray:
    """world_T_camera of the platform camera looking into the row (+y), optical axes x right, y down."""
    pose = np.eye(4)
    pose[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    pose[:3, 3] = (rail_position, y, z)
    return pose


def look_at_pose(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """world_T_camera of a camera at ``eye`` whose optical axis (z) points at ``target``; image y down."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, y, z], axis=1)
    pose[:3, 3] = eye
    return pose


#: Eye-in-hand mount: camera 50 mm above the tool axis, looking along the approach (tool z) axis (assumed).
EE_T_CAMERA_DEFAULT = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, -0.05], [0.0, 0.0, 1.0, 0.0],
                                [0.0, 0.0, 0.0, 1.0]])


def end_effector_camera_pose(world_T_ee: np.ndarray, ee_T_camera: np.ndarray = EE_T_CAMERA_DEFAULT) -> np.ndarray:
    """world_T_camera of the eye-in-hand camera: ``world_T_ee @ ee_T_camera`` (tool z = approach axis)."""
    return np.asarray(world_T_ee, float) @ ee_T_camera


def _cylinder_between(p0: np.ndarray, p1: np.ndarray, radius: float, resolution: int = 16):
    pose, length = cylinder_pose_along(p0, p1)   # the same placement as the collision scene's cylinders
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius=radius, height=length, resolution=resolution, split=1)
    return mesh.transform(pose)


def _chain_mesh(chain: CylinderChain):
    mesh = o3d.geometry.TriangleMesh()
    for p0, p1 in zip(*chain.segments):
        mesh += _cylinder_between(p0, p1, chain.radius, 16 if chain.label == Label.STEM else 8)
    return mesh


def _fruit_mesh(fruit: FruitPrimitive):
    """An ellipsoid inscribed in the fruit's collision cylinder (the cylinder is the conservative hull)."""
    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=24)
    v = np.asarray(mesh.vertices) * np.array([fruit.radius, fruit.radius, 0.5 * fruit.height])
    mesh.vertices = o3d.utility.Vector3dVector(v + fruit.centre)
    return mesh


def _leaf_mesh(leaf: LeafPrimitive, n: int = 20):
    """A flat elliptic fan of ``n`` triangles (ray casting hits it from both sides)."""
    from harvest.sim.crop_row import leaf_outline

    verts = np.concatenate([leaf.centre[None], leaf_outline(leaf, n)])
    tris = np.array([[0, 1 + i, 1 + (i + 1) % n] for i in range(n)], np.int32)
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(tris))


def _box_mesh(box: BoxObstacle):
    """The box's 12 triangles, placed by its rotation and centre."""
    mesh = o3d.geometry.TriangleMesh.create_box(*(2.0 * box.half_extents))
    v = np.asarray(mesh.vertices) - box.half_extents
    mesh.vertices = o3d.utility.Vector3dVector(v @ box.rotation.T + box.centre)
    mesh.compute_triangle_normals()
    return mesh


def surface_texture(points: np.ndarray, cell_m: float = 0.004) -> np.ndarray:
    """Value noise in [0, 1] fixed to world points (N, 3): two octaves (cell and cell/2), trilinear."""
    out = np.zeros(len(points))
    for scale, weight in ((cell_m, 0.6), (0.5 * cell_m, 0.4)):
        q = points / scale
        base = np.floor(q).astype(np.int64)
        f = q - base
        f = f * f * (3 - 2 * f)   # smoothstep
        acc = np.zeros(len(points))
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    c = base + np.array([dx, dy, dz])
                    h = (c[:, 0] * 73856093) ^ (c[:, 1] * 19349663) ^ (c[:, 2] * 83492791)
                    h = (h * 2654435761) & 0xFFFF
                    w = (f[:, 0] if dx else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1]) * \
                        (f[:, 2] if dz else 1 - f[:, 2])
                    acc += w * (h / 65535.0)
        out += weight * acc
    return out


def _pipe_mesh(pipe: Pipe):
    return _cylinder_between(pipe.start, pipe.end, pipe.radius, 16)


def _post_mesh(post: Post):
    mesh = o3d.geometry.TriangleMesh.create_box(post.width, post.width, post.height)
    return mesh.translate((post.centre_xy[0] - 0.5 * post.width, post.centre_xy[1] - 0.5 * post.width, post.z0))


def _floor_mesh(floor: FloorPlane):
    """The floor rectangle as a grid of 16 × 16 cells (two triangles each)."""
    xs = np.linspace(*floor.x_range, 17)
    ys = np.linspace(*floor.y_range, 17)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    verts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, floor.z)], axis=1)
    i, j = np.meshgrid(np.arange(16), np.arange(16), indexing="ij")
    a = (i * 17 + j).ravel()
    tris = np.concatenate([np.stack([a, a + 17, a + 18], 1), np.stack([a, a + 18, a + 1], 1)]).astype(np.int32)
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(tris))


class RgbdScene:
    """A crop row prepared for ray casting; geometry id → (label, instance, colour) for rendering and truth.

    Also per geometry: ``geometry_gloss`` (specular reflectance, ``GLOSSINESS``), ``geometry_background``
    (True for the background of ``row.background``: truth label OTHER, instance −1) and, for partly ripe
    fruit, what ``shade`` needs to colour them per surface point (``partial_*``)."""

    def __init__(self, row: CropRow):
        self.scene = o3d.t.geometry.RaycastingScene()
        labels, instances, colours, gloss = [], [], [], []
        for chain in (*row.stems, *row.wires):
            self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(_chain_mesh(chain)))
            labels.append(int(chain.label))
            instances.append(chain.instance)
            colours.append(CLASS_COLOUR[chain.label])
        for i, f in enumerate(row.fruit):
            self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(_fruit_mesh(f)))
            labels.append(int(Label.FRUIT))
            instances.append(f.instance)
            colours.append(FRUIT_COLOUR[row.fruit_colours[i]] if i < len(row.fruit_colours)
                           else CLASS_COLOUR[Label.FRUIT])
        for leaf in row.leaves:
            self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(_leaf_mesh(leaf)))
            labels.append(int(Label.LEAF))
            instances.append(leaf.instance)
            colours.append(CLASS_COLOUR[Label.LEAF])
        # Issue 14's occluding leaves (the last of row.leaves) are tinted from a stream of their own, like
        # clutter, so that the rest of the row keeps its tints.
        n_occluding = int(row.n_occluding_leaves)
        n_row = len(labels) - n_occluding
        # Clutter (issue 11) with its true labels: stubs look like stems, a stray wire like a wire.
        for chain in (*row.clutter.stubs, *row.clutter.wires):
            self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(_chain_mesh(chain)))
            labels.append(int(chain.label))
            instances.append(chain.instance)
            colours.append(CLASS_COLOUR[chain.label])
        for box in row.clutter.boxes:
            self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(_box_mesh(box)))
            labels.append(int(box.label))
            instances.append(box.instance)
            colours.append(box.rgb)
        gloss = [GLOSSINESS[Label(v)] for v in labels]
        n_fg = len(labels)
        # Issue 14: the background, after everything else (so no id above moves), all OTHER without instance.
        bg = row.background
        meshes = [(_chain_mesh(c), CLASS_COLOUR[Label.STEM], GLOSSINESS[Label.STEM]) for c in bg.stems]
        meshes += [(_fruit_mesh(f), FRUIT_COLOUR[c], GLOSSINESS[Label.FRUIT]) for f, c in zip(bg.fruit, bg.fruit_colours)]
        meshes += [(_leaf_mesh(leaf), CLASS_COLOUR[Label.LEAF], GLOSSINESS[Label.LEAF]) for leaf in bg.leaves]
        if bg.floor is not None:
            meshes.append((_floor_mesh(bg.floor), bg.floor.rgb, GLOSSINESS_FLOOR))
        meshes += [(_pipe_mesh(p), p.rgb, GLOSSINESS_PIPE) for p in bg.pipes]
        meshes += [(_post_mesh(p), p.rgb, GLOSSINESS_POST) for p in bg.posts]
        for mesh, rgb, g in meshes:
            self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
            labels.append(int(Label.OTHER))
            instances.append(-1)
            colours.append(rgb)
            gloss.append(g)
        n_bg = len(labels) - n_fg
        self.geometry_label = np.array(labels + [int(Label.OTHER)], np.uint8)   # last entry: no hit
        self.geometry_instance = np.array(instances + [-1], np.int32)
        rng = np.random.default_rng(n_row)
        # A fixed per-instance tint, deterministic for the row: mostly brightness, a little hue. The row's
        # tints are drawn as without clutter (same seed, same count); clutter tints from a stream of their own.
        n = n_row + 1
        tint = rng.normal(0.0, 10.0, size=(n, 1)) + rng.normal(0.0, 4.0, size=(n, 3))
        n_clutter = n_fg - n_row - n_occluding
        extra = np.random.default_rng((n_row, n_clutter))
        clutter_tint = extra.normal(0.0, 10.0, size=(n_clutter, 1)) + extra.normal(0.0, 4.0, size=(n_clutter, 3))
        parts = [tint[:-1]]
        if n_occluding:
            occ = np.random.default_rng((n_row, n_clutter, n_occluding, 1))
            parts.append(occ.normal(0.0, 10.0, size=(n_occluding, 1)) + occ.normal(0.0, 4.0, size=(n_occluding, 3)))
        parts.append(clutter_tint)
        if n_bg:   # a stream of its own again, so the row's and the clutter's tints stay as without background
            more = np.random.default_rng((n_row, n_clutter, n_bg))
            parts.append(more.normal(0.0, 10.0, size=(n_bg, 1)) + more.normal(0.0, 4.0, size=(n_bg, 3)))
        self.geometry_tint = np.concatenate([*parts, tint[-1:]])
        self.geometry_colour = np.array(colours + [BACKGROUND_RGB], float) + self.geometry_tint
        self.geometry_colour[-1] = BACKGROUND_RGB
        self.geometry_gloss = np.array(gloss + [0.0])
        self.geometry_background = np.zeros(len(labels) + 1, bool)
        self.geometry_background[n_fg:len(labels)] = True
        self._partly_ripe(row, n_stems_wires=len(row.stems) + len(row.wires))

    def _partly_ripe(self, row: CropRow, n_stems_wires: int) -> None:
        """Per-geometry tables of the partly ripe fruit (issue 14): ``partial_index`` maps a geometry id to a
        row of the ``partial_*`` arrays (−1: a plain colour). Green and ripe colours carry the fruit's tint."""
        self.partial_index = np.full(len(self.geometry_label), -1, np.int64)
        rows = [(i, r) for i, r in enumerate(row.fruit_ripeness) if r is not None and i < len(row.fruit)]
        geom = np.array([n_stems_wires + i for i, _ in rows], np.int64)
        self.partial_index[geom] = np.arange(len(rows))
        f = [row.fruit[i] for i, _ in rows]
        self.partial_centre = np.array([x.centre for x in f], float).reshape(-1, 3)
        self.partial_scale = np.array([(x.radius, x.radius, 0.5 * x.height) for x in f], float).reshape(-1, 3)
        self.partial_direction = np.array([r.direction for _, r in rows], float).reshape(-1, 3)
        self.partial_level = np.array([r.level for _, r in rows], float)
        self.partial_band = np.array([r.band for _, r in rows], float)
        tint = self.geometry_tint[geom].reshape(-1, 3)
        self.partial_green = np.array(FRUIT_COLOUR[FruitColour.GREEN], float) + tint
        self.partial_ripe = self.geometry_colour[geom].reshape(-1, 3)


@dataclass(frozen=True, slots=True)
class Lighting:
    """Per-frame illumination: overall gain, per-channel balance, and a light direction (world)."""

    gain: float
    balance: np.ndarray     # (3,) RGB multipliers
    direction: np.ndarray   # (3,) unit vector towards the light
    specular: float = 0.0              # issue 14: highlight strength this frame (0: none)
    noise_sigma: float | None = None   # issue 14: sensor noise σ this frame (None: the config's)

    @staticmethod
    def draw(config: RgbdCameraConfig, world_T_camera: np.ndarray, rng: np.random.Generator) -> "Lighting":
        """Draws gain, balance and direction as always, then (only when their knobs are on) the highlight
        strength and the noise σ; works with an RgbdCameraConfig or a StereoCameraConfig."""
        gain = float(rng.uniform(*config.light_gain_range))
        balance = 1.0 + rng.normal(0.0, config.light_balance_sigma, 3)
        # Mostly from behind the camera, up to ~35° off its axis (the default σ 0.35).
        back = -world_T_camera[:3, 2] + rng.normal(0.0, config.light_direction_sigma, 3)
        direction = back / np.linalg.norm(back)
        if config.light_above_horizon and direction[2] < 0:
            direction = direction * np.array([1.0, 1.0, -1.0])
        specular = float(rng.uniform(0.0, config.specular_strength_max)) if config.specular_strength_max > 0 else 0.0
        noise = None
        if config.colour_noise_sigma_max > config.colour_noise_sigma:
            noise = float(rng.uniform(config.colour_noise_sigma, config.colour_noise_sigma_max))
        return Lighting(gain, balance, direction, specular, noise)


@dataclass(frozen=True, slots=True)
class ViewHits:
    """Ray-cast result of one pinhole view (H, W arrays)."""

    ids: np.ndarray          # geometry index, last index = no hit
    valid: np.ndarray        # bool
    depth: np.ndarray        # noise-free z depth (m), 0 = no hit
    cos_inc: np.ndarray      # |cos| of the incidence angle
    normals: np.ndarray      # (H, W, 3) world
    points: np.ndarray       # (H, W, 3) world hit points (undefined where not valid)
    origin: np.ndarray | None = None   # (3,) world camera centre (for view-dependent shading)


def cast_view(scene: RgbdScene, intrinsic: np.ndarray, world_T_camera: np.ndarray, width: int,
              height: int) -> ViewHits:
    camera_T_world = np.linalg.inv(world_T_camera)
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        o3d.core.Tensor(intrinsic), o3d.core.Tensor(camera_T_world), width, height)
    hit = scene.scene.cast_rays(rays)
    t_hit = hit["t_hit"].numpy()
    ids = hit["geometry_ids"].numpy().astype(np.int64)
    normals = hit["primitive_normals"].numpy()
    r = rays.numpy()
    origin, dirs = r[..., :3], r[..., 3:]
    valid = np.isfinite(t_hit)
    ids = np.where(valid, ids, len(scene.geometry_label) - 1)
    # Rays of create_rays_pinhole have unit z in the camera frame, so t_hit is the depth along z.
    cam_dir_z = (dirs @ camera_T_world[:3, :3].T)[..., 2]
    depth = np.where(valid, t_hit * cam_dir_z, 0.0)
    unit = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
    cos_inc = np.abs(np.sum(unit * normals, axis=-1))
    points = origin + dirs * np.where(valid, t_hit, 0.0)[..., None]
    return ViewHits(ids, valid, depth, cos_inc, normals, points, np.asarray(world_T_camera, float)[:3, 3].copy())


def partly_ripe_colours(scene: RgbdScene, ids: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mask over ``ids``, colours (K, 3) of the masked points): partly ripe fruit coloured per surface point,
    from the green colour to the ripe one along the fruit's direction (``crop_row.PartialRipeness``)."""
    k = scene.partial_index[ids]
    mask = k >= 0
    if not mask.any():
        return mask, np.zeros((0, 3))
    k = k[mask]
    s = np.sum((points[mask] - scene.partial_centre[k]) / scene.partial_scale[k] * scene.partial_direction[k], axis=-1)
    t = 0.5 * (np.clip(s, -1.0, 1.0) + 1.0)
    band = scene.partial_band[k]
    u = np.clip((t - (1.0 - scene.partial_level[k]) + 0.5 * band) / band, 0.0, 1.0)
    ripe = (u * u * (3.0 - 2.0 * u))[:, None]
    return mask, scene.partial_green[k] + ripe * (scene.partial_ripe[k] - scene.partial_green[k])


def _toward_viewer(hits: ViewHits) -> tuple[np.ndarray, np.ndarray]:
    """(unit directions to the camera, normals flipped to the camera's side), (N, 3) over valid pixels."""
    pts = hits.points[hits.valid]
    n = hits.normals[hits.valid]
    view = hits.origin - pts if hits.origin is not None else -n
    view = view / np.maximum(np.linalg.norm(view, axis=-1, keepdims=True), 1e-12)
    n = n * np.where(np.sum(n * view, axis=-1) < 0, -1.0, 1.0)[:, None]
    return view, n


def lit_mask(scene: RgbdScene, points: np.ndarray, normals: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """(N,) bool: True where a ray from the point (lifted off its surface along ``normals``, which face
    the viewer) towards the light ``direction`` escapes the scene; False in a cast or attached shadow."""
    origin = points + SHADOW_RAY_OFFSET_M * normals
    rays = np.concatenate([origin, np.broadcast_to(direction, origin.shape)], axis=1).astype(np.float32)
    t = scene.scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    return ~np.isfinite(t)


def shade(scene: RgbdScene, hits: ViewHits, light: Lighting, config: RgbdCameraConfig,
          rng: np.random.Generator) -> np.ndarray:
    """Colour image (H, W, 3) uint8: base colour × texture × Lambert + ambient, per-frame lighting, noise;
    with issue 14's knobs also partly ripe fruit colours, cast shadows and specular highlights."""
    h, w = hits.valid.shape
    base = scene.geometry_colour[hits.ids]
    if scene.partial_centre.size and hits.valid.any():
        mask, col = partly_ripe_colours(scene, hits.ids[hits.valid], hits.points[hits.valid])
        sub = base[hits.valid]
        sub[mask] = col
        base[hits.valid] = sub
    tex = np.ones((h, w))
    if config.texture_amplitude > 0 and hits.valid.any():
        tex[hits.valid] = 1.0 + config.texture_amplitude * (2.0 * surface_texture(hits.points[hits.valid]) - 1.0)
    lambert = np.abs(np.sum(hits.normals * light.direction[None, None], axis=-1))
    extra = config.cast_shadows or light.specular > 0
    if extra and hits.valid.any():
        view, normal = _toward_viewer(hits)
        lit = np.ones(len(view), bool)
        if config.cast_shadows:
            lit = lit_mask(scene, hits.points[hits.valid], normal, light.direction)
            lambert[hits.valid] = np.where(lit, lambert[hits.valid], 0.0)
    shading = np.where(hits.valid, (AMBIENT + DIFFUSE * lambert) * tex * light.gain, 1.0)[..., None]
    colour = base * shading * np.where(hits.valid[..., None], light.balance[None, None], 1.0)
    if light.specular > 0 and hits.valid.any():
        half = view + light.direction[None]
        half /= np.maximum(np.linalg.norm(half, axis=-1, keepdims=True), 1e-12)
        facing = np.sum(normal * light.direction[None], axis=-1) > 0      # no highlight on the far side
        spec = np.maximum(np.sum(normal * half, axis=-1), 0.0) ** config.specular_shininess
        spec = light.specular * scene.geometry_gloss[hits.ids[hits.valid]] * spec * (facing & lit)
        colour[hits.valid] += spec[:, None] * (SPECULAR_PEAK * np.array(SPECULAR_RGB) * light.gain * light.balance)[None]
    sigma = config.colour_noise_sigma if light.noise_sigma is None else light.noise_sigma
    colour = colour + rng.normal(0.0, sigma, (h, w, 3))
    return np.clip(colour, 0, 255).astype(np.uint8)


@dataclass(frozen=True, slots=True)
class RgbdRender:
    """A rendered frame and the per-pixel ground truth that perception must not read."""

    frame: RgbdFrame
    true_labels: np.ndarray      # (H, W) uint8 Label
    true_instances: np.ndarray   # (H, W) int32, -1 = none
    true_depth: np.ndarray       # (H, W) float32 noise-free depth, 0 = no hit
    true_background: np.ndarray  # (H, W) bool: the pixel's surface is background (issue 14), else False


class SimRgbdCamera:
    """Renders RgbdFrames of a crop row from a given pose."""

    def __init__(self, config: RgbdCameraConfig = RgbdCameraConfig(), frame_id: str = "platform_camera"):
        self.config = config
        self.frame_id = frame_id

    def camera_model(self, world_T_camera: np.ndarray, stamp_ns: int) -> CameraModel:
        c = self.config
        return CameraModel(Header(stamp_ns, self.frame_id), c.width, c.height, c.fx, c.fy,
                           (c.width - 1) / 2.0, (c.height - 1) / 2.0, np.asarray(world_T_camera, np.float64))

    def render(self, scene: RgbdScene, world_T_camera: np.ndarray, stamp_ns: int,
               rng: np.random.Generator) -> RgbdRender:
        c = self.config
        cam = self.camera_model(world_T_camera, stamp_ns)
        hits = cast_view(scene, cam.intrinsic_matrix, cam.world_T_camera, c.width, c.height)
        depth_true = hits.depth
        keep = hits.valid & (depth_true >= c.depth_min_m) & (depth_true <= c.depth_max_m) \
            & (hits.cos_inc >= c.grazing_cos_min)
        if c.edge_dropout_p > 0:
            far = np.where(hits.valid, depth_true, 100.0).astype(np.float32)
            nearest = cv2.erode(far, np.ones((3, 3), np.uint8))
            edge = (far - nearest > c.edge_jump_m) & hits.valid
            keep &= ~(edge & (rng.random(edge.shape) < c.edge_dropout_p))
        depth = depth_true.copy()
        if c.depth_noise:
            sigma = c.noise_a_m + c.noise_b_per_m * (depth_true - c.noise_c_m) ** 2
            depth = depth + rng.normal(0.0, 1.0, depth.shape) * sigma
        depth = np.where(keep, depth, 0.0).astype(np.float32)
        light = Lighting.draw(c, cam.world_T_camera, rng)
        colour = shade(scene, hits, light, c, rng)
        frame = RgbdFrame(Header(stamp_ns, self.frame_id), cam, colour, depth)
        return RgbdRender(frame, scene.geometry_label[hits.ids].astype(np.uint8),
                          scene.geometry_instance[hits.ids].astype(np.int32), depth_true.astype(np.float32),
                          scene.geometry_background[hits.ids])
