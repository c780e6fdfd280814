"""Simulated stereo pair: two ray-cast pinhole views of the crop row with surface texture for block matching.

The rig is ideal (parallel optical axes, identical intrinsics, baseline along the left camera's x), so the
rectification perception performs is the identity here; a real rig's calibration goes in the same types.
The texture is fixed to the surfaces (``surface_texture``), so the two views see the same pattern, as
SGBM needs; sensor noise is independent per camera.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest.core.header import Header
from harvest.perception.types import CameraModel, StereoFrame
from harvest.sim.rgbd_camera import RANDOMISED_CAMERA, Lighting, RgbdScene, _check_domain_fields, cast_view, shade


@dataclass(frozen=True, slots=True)
class StereoCameraConfig:
    width: int = 640
    height: int = 480
    fx: float = 460.0
    fy: float = 460.0
    baseline_m: float = 0.06              # issue 3 default (a compact rig for the platform or hand)
    colour_noise_sigma: float = 2.0       # per camera, independent
    light_gain_range: tuple[float, float] = (0.75, 1.2)
    light_balance_sigma: float = 0.04
    texture_amplitude: float = 0.35
    # ---- issue 14, randomised sensor domain (as RgbdCameraConfig); the defaults keep the frames of before ----
    colour_noise_sigma_max: float = 0.0    # > colour_noise_sigma: per-frame σ ~ U(colour_noise_sigma, this)
    light_direction_sigma: float = 0.35    # spread of the light direction round the camera's back axis
    light_above_horizon: bool = False      # the drawn light direction's z made >= 0
    specular_strength_max: float = 0.0     # > 0: per-frame highlight strength ~ U(0, this)
    specular_shininess: float = 40.0       # Blinn-Phong exponent
    cast_shadows: bool = False             # one shadow ray per pixel and view; both views share the light

    def __post_init__(self):
        _check_domain_fields(self)

    @classmethod
    def randomised(cls, **overrides) -> "StereoCameraConfig":
        """Issue 14's randomised sensor domain (the ranges of ``RgbdCameraConfig.randomised``: exposure
        0.3–1.7×, white balance σ 0.15, noise σ 2–12 per frame, light direction σ 0.8 from above, highlights
        up to 0.8, cast shadows); rig geometry and intrinsics stay the defaults. One σ, one highlight
        strength and one light per frame for both views; the noise itself is independent per camera."""
        return cls(**{**RANDOMISED_CAMERA, **overrides})


@dataclass(frozen=True, slots=True)
class StereoRender:
    """A rendered pair and the left view's per-pixel truth (perception must not read it)."""

    frame: StereoFrame
    true_labels: np.ndarray      # (H, W) uint8 Label, left image
    true_instances: np.ndarray   # (H, W) int32
    true_depth: np.ndarray       # (H, W) float32 m, 0 = no hit
    true_background: np.ndarray  # (H, W) bool, left image: the pixel's surface is background (issue 14)


class SimStereoCamera:
    def __init__(self, config: StereoCameraConfig = StereoCameraConfig(), frame_id: str = "stereo"):
        self.config = config
        self.frame_id = frame_id

    def camera_models(self, world_T_left: np.ndarray, stamp_ns: int) -> tuple[CameraModel, CameraModel]:
        c = self.config
        left_T_right = np.eye(4)
        left_T_right[0, 3] = c.baseline_m
        world_T_right = np.asarray(world_T_left, np.float64) @ left_T_right
        cx, cy = (c.width - 1) / 2.0, (c.height - 1) / 2.0
        return (CameraModel(Header(stamp_ns, self.frame_id + "_left"), c.width, c.height, c.fx, c.fy, cx, cy,
                            np.asarray(world_T_left, np.float64)),
                CameraModel(Header(stamp_ns, self.frame_id + "_right"), c.width, c.height, c.fx, c.fy, cx, cy,
                            world_T_right))

    def render(self, scene: RgbdScene, world_T_left: np.ndarray, stamp_ns: int,
               rng: np.random.Generator) -> StereoRender:
        c = self.config
        left_cam, right_cam = self.camera_models(world_T_left, stamp_ns)
        light = Lighting.draw(c, left_cam.world_T_camera, rng)   # one scene illumination for both views
        images, truth = [], None
        for cam in (left_cam, right_cam):
            hits = cast_view(scene, cam.intrinsic_matrix, cam.world_T_camera, c.width, c.height)
            images.append(shade(scene, hits, light, c, rng))
            if truth is None:
                truth = (scene.geometry_label[hits.ids].astype(np.uint8),
                         scene.geometry_instance[hits.ids].astype(np.int32), hits.depth.astype(np.float32),
                         scene.geometry_background[hits.ids])
        frame = StereoFrame(Header(stamp_ns, self.frame_id), left_cam, right_cam, images[0], images[1])
        return StereoRender(frame, *truth)
