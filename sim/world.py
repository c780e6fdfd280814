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
    camera_z_m: float = 0.9     # the streaming camera's height (``capture``)
    # The scan's heights (``capture_all``: a frame from each at every stop; a camera on a mast lift, or one
    # camera per height). Our assumption, no paper gives a rig: with one camera at 0.9 m the approach
    # corridors of fruit near the top and bottom of the plant pass through space it never sees, which the
    # unknown-is-obstacle policy then blocks (Suc_Goal 11 points below the true map; with these two, 4).
    scan_heights_m: tuple[float, ...] = (0.7, 1.1)


class SimWorld:
    """Ground truth plus a camera; ``capture`` renders a frame (its noise drawn from the world's rng)."""

    def __init__(self, config: SimWorldConfig, rng: np.random.Generator):
        self.config = config
        self.row: CropRow = generate_crop_row(config.row, rng)
        self.scene = RgbdScene(self.row)
        self.camera = SimRgbdCamera(config.camera)
        self._rng = rng
        self.renders: list[RgbdRender] = []

    def capture(self, camera_x: float, stamp_ns: int, camera_z: float | None = None) -> RgbdFrame:
        """One frame from the camera at ``camera_x`` (world x, m) and ``camera_z`` (default ``camera_z_m``)."""
        z = self.config.camera_z_m if camera_z is None else float(camera_z)
        pose = platform_camera_pose(camera_x, self.config.camera_y_m, z)
        render = self.camera.render(self.scene, pose, stamp_ns, self._rng)
        self.renders.append(render)
        return render.frame

    def capture_all(self, camera_x: float, stamp_ns: int) -> tuple[RgbdFrame, ...]:
        """The scan's frames at one stop: one per ``scan_heights_m`` (or ``camera_z_m`` alone), stamped
        ``stamp_ns``, ``stamp_ns + 1``, ... so that each frame and its cloud are told apart downstream."""
        heights = self.config.scan_heights_m or (self.config.camera_z_m,)
        return tuple(self.capture(camera_x, stamp_ns + i, z) for i, z in enumerate(heights))
