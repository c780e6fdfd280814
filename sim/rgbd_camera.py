"""Simulated RGB-D camera: Open3D ray casting of the crop row, with colour, noisy depth and truth labels.

Depth noise follows the axial model of Nguyen, Izadi & Lovell (2012, "Modeling Kinect sensor noise for
improved 3D reconstruction and tracking"): σ_z = 1.2 mm + 1.9 mm·(z − 0.4 m)². Returns are dropped at
grazing incidence (the same paper: noise explodes towards 90°) and on the far side of depth edges
(occlusion shadow / mixed pixels of structured-light and time-of-flight sensors).

Surfaces carry a procedural 3-D texture (value noise fixed to the surface, so both cameras of a stereo
pair see the same pattern) and per-frame lighting variation (gain, colour balance, light direction).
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


class RgbdScene:
    """A crop row prepared for ray casting; geometry id → (label, instance, colour) for rendering and truth."""

    def __init__(self, row: CropRow):
        self.scene = o3d.t.geometry.RaycastingScene()
        labels, instances, colours = [], [], []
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
        n_row = len(labels)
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
        self.geometry_label = np.array(labels + [int(Label.OTHER)], np.uint8)   # last entry: no hit
        self.geometry_instance = np.array(instances + [-1], np.int32)
        rng = np.random.default_rng(n_row)
        # A fixed per-instance tint, deterministic for the row: mostly brightness, a little hue. The row's
        # tints are drawn as without clutter (same seed, same count); clutter tints from a stream of their own.
        n = n_row + 1
        tint = rng.normal(0.0, 10.0, size=(n, 1)) + rng.normal(0.0, 4.0, size=(n, 3))
        n_clutter = len(labels) - n_row
        extra = np.random.default_rng((n_row, n_clutter))
        clutter_tint = extra.normal(0.0, 10.0, size=(n_clutter, 1)) + extra.normal(0.0, 4.0, size=(n_clutter, 3))
        self.geometry_tint = np.concatenate([tint[:-1], clutter_tint, tint[-1:]])
        self.geometry_colour = np.array(colours + [BACKGROUND_RGB], float) + self.geometry_tint
        self.geometry_colour[-1] = BACKGROUND_RGB


@dataclass(frozen=True, slots=True)
class Lighting:
    """Per-frame illumination: overall gain, per-channel balance, and a light direction (world)."""

    gain: float
    balance: np.ndarray     # (3,) RGB multipliers
    direction: np.ndarray   # (3,) unit vector towards the light

    @staticmethod
    def draw(config: RgbdCameraConfig, world_T_camera: np.ndarray, rng: np.random.Generator) -> "Lighting":
        gain = float(rng.uniform(*config.light_gain_range))
        balance = 1.0 + rng.normal(0.0, config.light_balance_sigma, 3)
        # Mostly from behind the camera, up to ~35° off its axis.
        back = -world_T_camera[:3, 2] + rng.normal(0.0, 0.35, 3)
        return Lighting(gain, balance, back / np.linalg.norm(back))


@dataclass(frozen=True, slots=True)
class ViewHits:
    """Ray-cast result of one pinhole view (H, W arrays)."""

    ids: np.ndarray          # geometry index, last index = no hit
    valid: np.ndarray        # bool
    depth: np.ndarray        # noise-free z depth (m), 0 = no hit
    cos_inc: np.ndarray      # |cos| of the incidence angle
    normals: np.ndarray      # (H, W, 3) world
    points: np.ndarray       # (H, W, 3) world hit points (undefined where not valid)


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
    return ViewHits(ids, valid, depth, cos_inc, normals, points)


def shade(scene: RgbdScene, hits: ViewHits, light: Lighting, config: RgbdCameraConfig,
          rng: np.random.Generator) -> np.ndarray:
    """Colour image (H, W, 3) uint8: base colour × texture × Lambert + ambient, per-frame lighting, noise."""
    h, w = hits.valid.shape
    base = scene.geometry_colour[hits.ids]
    tex = np.ones((h, w))
    if config.texture_amplitude > 0 and hits.valid.any():
        tex[hits.valid] = 1.0 + config.texture_amplitude * (2.0 * surface_texture(hits.points[hits.valid]) - 1.0)
    lambert = np.abs(np.sum(hits.normals * light.direction[None, None], axis=-1))
    shading = np.where(hits.valid, (0.45 + 0.55 * lambert) * tex * light.gain, 1.0)[..., None]
    colour = base * shading * np.where(hits.valid[..., None], light.balance[None, None], 1.0)
    colour = colour + rng.normal(0.0, config.colour_noise_sigma, (h, w, 3))
    return np.clip(colour, 0, 255).astype(np.uint8)


@dataclass(frozen=True, slots=True)
class RgbdRender:
    """A rendered frame and the per-pixel ground truth that perception must not read."""

    frame: RgbdFrame
    true_labels: np.ndarray      # (H, W) uint8 Label
    true_instances: np.ndarray   # (H, W) int32, -1 = none
    true_depth: np.ndarray       # (H, W) float32 noise-free depth, 0 = no hit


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
                          scene.geometry_instance[hits.ids].astype(np.int32), depth_true.astype(np.float32))
