"""The embedded default world: a seeded crop row and the platform camera that sees it."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harvest.perception.types import RgbdFrame
from harvest.sim.crop_row import CropRow, CropRowConfig, generate_crop_row
from harvest.sim.rgbd_camera import RgbdCameraConfig, RgbdRender, RgbdScene, SimRgbdCamera, platform_camera_pose


@dataclass(frozen=True, slots=True)
class SimWorldConfig:
    row: CropRowConfig = field(default_factory=CropRowConfig)
    camera: RgbdCameraConfig = field(default_factory=RgbdCameraConfig)
    camera_y_m: float = -0.25   # camera on the platform, behind the rail axis
    camera_z_m: float = 0.9


class SimWorld:
    """Ground truth plus a camera; ``capture`` renders a frame (its noise drawn from the world's rng)."""

    def __init__(self, config: SimWorldConfig, rng: np.random.Generator):
        self.config = config
        self.row: CropRow = generate_crop_row(config.row, rng)
        self.scene = RgbdScene(self.row)
        self.camera = SimRgbdCamera(config.camera)
        self._rng = rng
        self.renders: list[RgbdRender] = []

    def capture(self, camera_x: float, stamp_ns: int) -> RgbdFrame:
        pose = platform_camera_pose(camera_x, self.config.camera_y_m, self.config.camera_z_m)
        render = self.camera.render(self.scene, pose, stamp_ns, self._rng)
        self.renders.append(render)
        return render.frame
