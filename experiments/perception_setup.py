"""The row and cameras a perception bench or training run renders: a crop preset, a sensor domain, and
what-if overrides from a YAML/TOML file (the same loader and unknown-key errors as the studies' --config).

A file names only what it changes, on top of the preset and domain, e.g.::

    row:           {leaves_per_stem: 8, background: {post_spacing_range_m: [2.0, 2.5]}}
    rgbd_camera:   {light_gain_range: [0.3, 0.5], colour_noise_sigma_max: 12.0}
    stereo_camera: {baseline_m: 0.1}

A nested table (``background:``, ``clutter:``) is built from that table's own defaults and replaces the
preset's whole nested config (the randomised domain's background is ``BackgroundConfig()`` anyway).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, replace
from pathlib import Path

from harvest.sim.crop_row import PRESETS, CropRowConfig
from harvest.sim.rgbd_camera import RgbdCameraConfig
from harvest.sim.stereo_camera import StereoCameraConfig

#: Sensor domains: the simulator's default light (the one the colour rules were tuned on), and the
#: randomised greenhouse of issue 14 (``sim.sensor_domain``).
DOMAINS = ("default", "randomised")


@dataclass(frozen=True, slots=True)
class PerceptionSetup:
    """What one frame of a perception bench renders: the row and both cameras' settings."""

    row: CropRowConfig = field(default_factory=CropRowConfig)
    rgbd_camera: RgbdCameraConfig = field(default_factory=RgbdCameraConfig)
    stereo_camera: StereoCameraConfig = field(default_factory=StereoCameraConfig)


def perception_setup(preset: str, domain: str = "default", config_file: str | Path | None = None,
                     n_fruit: int | None = None) -> PerceptionSetup:
    """The preset's row in ``domain``, then the file's overrides; ValueError/ConfigError name what is wrong."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(sorted(PRESETS))}")
    if domain not in DOMAINS:
        raise ValueError(f"unknown domain {domain!r}; choose from {', '.join(DOMAINS)}")
    fruit = {} if n_fruit is None else {"n_fruit": n_fruit}
    if domain == "randomised":
        from harvest.sim.sensor_domain import randomised_domain

        row, rgbd, stereo = randomised_domain(preset, **fruit)
        setup = PerceptionSetup(row, rgbd, stereo)
    else:
        setup = PerceptionSetup(PRESETS[preset](**fruit), RgbdCameraConfig(), StereoCameraConfig())
    if config_file is None:
        return setup
    return apply_overrides(setup, config_file)


def apply_overrides(setup: PerceptionSetup, config_file: str | Path) -> PerceptionSetup:
    """``setup`` with the fields the file sets (and only those) replaced."""
    from harvest.core.config_file import ConfigError, build_config, read_config_data

    data = read_config_data(config_file)
    try:
        built = build_config(PerceptionSetup, data)     # validates every key and type
    except ConfigError as exc:
        raise ConfigError(f"{config_file}: {exc}") from None
    changes = {}
    for section in (f.name for f in dataclasses.fields(PerceptionSetup)):
        given = data.get(section) or {}
        if given:
            changes[section] = replace(getattr(setup, section), **{k: getattr(getattr(built, section), k)
                                                                  for k in given})
    return replace(setup, **changes)
