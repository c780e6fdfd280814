"""Simulated RGB-D camera: Open3D ray casting of the crop row, with colour, noisy depth and truth labels.

Depth noise follows the axial model of Nguyen, Izadi & Lovell (2012, "Modeling Kinect sensor noise for
improved 3D reconstruction and tracking"): σ_z = 1.2 mm + 1.9 mm·(z − 0.4 m)², and returns are dropped
at grazing incidence as structured-light and time-of-flight sensors do.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapping.collision_scene import cylinder_pose_along
from mapping.types import CylinderChain, FruitPrimitive
from perception.header import Header
from perception.open3d_loader import o3d
from perception.types import CameraModel, Label, RgbdFrame
from sim.crop_row import CropRow

# Base colours (RGB) per class; per-instance and per-pixel variation is added on top.
CLASS_COLOUR = {
    Label.FRUIT: (205, 35, 30),
    Label.STEM: (70, 135, 45),
    Label.WIRE: (150, 150, 155),
    Label.LEAF: (45, 110, 35),
}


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
    colour_noise_sigma: float = 3.0
    depth_noise: bool = True


def platform_camera_pose(rail_position: float, y: float = -0.25, z: float = 0.9) -> np.ndarray:
    """world_T_camera of the platform camera looking into the row (+y), optical axes x right, y down."""
    pose = np.eye(4)
    pose[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    pose[:3, 3] = (rail_position, y, z)
    return pose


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


class RgbdScene:
    """A crop row prepared for ray casting; geometry id → (label, instance) for the truth images."""

    def __init__(self, row: CropRow):
        self.scene = o3d.t.geometry.RaycastingScene()
        labels, instances = [], []
        for chain in (*row.stems, *row.wires):
            self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(_chain_mesh(chain)))
            labels.append(int(chain.label))
            instances.append(chain.instance)
        for f in row.fruit:
            self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(_fruit_mesh(f)))
            labels.append(int(Label.FRUIT))
            instances.append(f.instance)
        self.geometry_label = np.array(labels + [int(Label.OTHER)], np.uint8)   # last entry: no hit
        self.geometry_instance = np.array(instances + [-1], np.int32)
        rng = np.random.default_rng(len(labels))
        # A fixed per-instance colour tint, deterministic for the row.
        self.geometry_tint = rng.normal(0.0, 12.0, size=(len(labels) + 1, 3))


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
        camera_T_world = np.linalg.inv(cam.world_T_camera)
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(cam.intrinsic_matrix), o3d.core.Tensor(camera_T_world), c.width, c.height)
        hit = scene.scene.cast_rays(rays)
        t_hit = hit["t_hit"].numpy()
        ids = hit["geometry_ids"].numpy().astype(np.int64)
        normals = hit["primitive_normals"].numpy()
        dirs = rays.numpy()[..., 3:]
        valid = np.isfinite(t_hit)
        ids = np.where(valid, ids, len(scene.geometry_label) - 1)
        # Rays of create_rays_pinhole have unit z in the camera frame, so t_hit is the depth along z.
        cam_dir_z = (dirs @ camera_T_world[:3, :3].T)[..., 2]
        depth_true = np.where(valid, t_hit * cam_dir_z, 0.0)
        unit = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
        cos_inc = np.abs(np.sum(unit * normals, axis=-1))
        labels = scene.geometry_label[ids]
        instances = scene.geometry_instance[ids]

        depth = depth_true.copy()
        keep = valid & (depth_true >= c.depth_min_m) & (depth_true <= c.depth_max_m) & (cos_inc >= c.grazing_cos_min)
        if c.depth_noise:
            sigma = c.noise_a_m + c.noise_b_per_m * (depth_true - c.noise_c_m) ** 2
            depth = depth + rng.normal(0.0, 1.0, depth.shape) * sigma
        depth = np.where(keep, depth, 0.0).astype(np.float32)

        base = np.zeros((len(scene.geometry_label), 3))
        for label, rgb in CLASS_COLOUR.items():
            base[scene.geometry_label == int(label)] = rgb
        base += scene.geometry_tint
        base[-1] = (20, 20, 25)  # background: dark greenhouse
        shade = np.where(valid, 0.55 + 0.45 * cos_inc, 1.0)[..., None]
        colour = base[ids] * shade + rng.normal(0.0, c.colour_noise_sigma, (c.height, c.width, 3))
        colour = np.clip(colour, 0, 255).astype(np.uint8)
        frame = RgbdFrame(Header(stamp_ns, self.frame_id), cam, colour, depth)
        return RgbdRender(frame, labels.astype(np.uint8), instances.astype(np.int32),
                          depth_true.astype(np.float32))
