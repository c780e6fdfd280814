"""Issue 14, item 1: the randomised sensor domain, as configs for the row and both cameras.

A segmenter trained on these renders sees what a greenhouse camera sees over a season rather than the
clean default look: exposure and white balance off, more sensor noise, highlights and shadows, turning
fruit, leaves in front of fruit and a background with depth returns that must be rejected (truth:
``RgbdRender.true_background`` / ``StereoRender.true_background``). Every knob is a config field, off by
default, and every draw is seeded by the row's or the frame's generator.
"""
from __future__ import annotations

from dataclasses import replace

from harvest.sim.background import BackgroundConfig
from harvest.sim.crop_row import PRESETS, CropRowConfig
from harvest.sim.rgbd_camera import RgbdCameraConfig
from harvest.sim.stereo_camera import StereoCameraConfig

#: The ranges of issue 14 and where each is set (the defaults of every field are "off").
RANDOMISED_RANGES = {
    "exposure": "per-frame gain U(0.3, 1.7): light_gain_range",
    "white_balance": "per-frame per-channel gain 1 + N(0, 0.15): light_balance_sigma",
    "sensor_noise": "per-frame σ U(2, 12) of Gaussian colour noise: colour_noise_sigma, colour_noise_sigma_max",
    "light_direction": "σ 0.8 round the camera's back axis, kept above the horizon: light_direction_sigma, "
                       "light_above_horizon",
    "specular": "Blinn-Phong highlights, per-frame strength U(0, 0.8) × class glossiness, shininess 40: "
                "specular_strength_max, specular_shininess (rgbd_camera.GLOSSINESS)",
    "shadows": "cast and attached shadows from one ray per pixel: cast_shadows",
    "partly_ripe": "30 % of red/yellow fruit green on part of their surface: CropRowConfig.partly_ripe_fraction",
    "leaf_occlusion": "0.5 leaves per fruit in front of it, hiding 10–70 %: CropRowConfig.occluding_leaves_per_fruit",
    "background": "second row 1.2–2.0 m, pipes and posts 1.0–2.0 m behind the row, and the floor "
                  "(issue 14: 1–3 m; capped by the 3 m depth range): CropRowConfig.background",
}

#: The row knobs ``randomised_row`` sets.
RANDOMISED_ROW = {"partly_ripe_fraction": 0.3, "occluding_leaves_per_fruit": 0.5}


def randomised_row(config: CropRowConfig, **overrides) -> CropRowConfig:
    """Any preset (sweet_pepper, tomato, cucumber ...) turned into its randomised-domain version."""
    return replace(config, **{**RANDOMISED_ROW, "background": BackgroundConfig(), **overrides})


def randomised_domain(preset: str, **row_overrides) -> tuple[CropRowConfig, RgbdCameraConfig, StereoCameraConfig]:
    """(row, RGB-D camera, stereo camera) configs of the randomised domain for a named row preset
    (``crop_row.PRESETS``); ``row_overrides`` go to the row (e.g. ``n_fruit=8``)."""
    if preset not in PRESETS:
        raise ValueError(f"randomised_domain: unknown preset {preset!r}; choose from {sorted(PRESETS)}")
    return randomised_row(PRESETS[preset](), **row_overrides), RgbdCameraConfig.randomised(), \
        StereoCameraConfig.randomised()
