"""The one config loader: files into frozen config dataclasses, unknown keys refused by name."""
import pytest

from harvest.app.demo import DemoConfig
from harvest.core.config_file import ConfigError, build_config, load_config_file


def test_yaml_overrides_nested_fields_and_keeps_defaults(tmp_path):
    path = tmp_path / "demo.yaml"
    path.write_text("seed: 7\nfruit: 2\npipeline:\n  scan_step_m: 0.3\n  rrt_connect:\n    timeout_s: 1.5\n")
    cfg = load_config_file(DemoConfig, path)
    assert (cfg.seed, cfg.fruit) == (7, 2)
    assert cfg.pipeline.scan_step_m == 0.3 and cfg.pipeline.rrt_connect.timeout_s == 1.5
    assert cfg.pipeline.rrt_connect.motion_resolution == DemoConfig().pipeline.rrt_connect.motion_resolution


def test_toml_with_tuples(tmp_path):
    path = tmp_path / "demo.toml"
    path.write_text("[robot.controller]\npath_tolerance = 0.05\n[pipeline.mapping.fit]\nfruit_radius_range_m = [0.02, 0.08]\n")
    cfg = load_config_file(DemoConfig, path)
    assert cfg.robot.controller.path_tolerance == 0.05
    assert cfg.pipeline.mapping.fit.fruit_radius_range_m == (0.02, 0.08)


def test_unknown_key_is_named_with_its_path(tmp_path):
    path = tmp_path / "typo.yaml"
    path.write_text("pipeline:\n  rrt_connect:\n    timeout: 3\n")
    with pytest.raises(ConfigError, match=r"unknown key 'pipeline\.rrt_connect\.timeout'"):
        load_config_file(DemoConfig, path)


@pytest.mark.parametrize("data,problem", [
    ({"seed": "seven"}, "seed: expected an integer"),
    ({"pipeline": {"scan_step_m": True}}, "pipeline.scan_step_m: expected a number"),
    ({"pipeline": {"rrt_connect": {"timeout_s": -1.0}}}, "timeout_s: must be > 0"),
    ({"pipeline": 3}, "pipeline: expected a table"),
])
def test_bad_values_are_refused_clearly(data, problem):
    with pytest.raises(ConfigError, match=problem):
        build_config(DemoConfig, data)


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="no such config file"):
        load_config_file(DemoConfig, tmp_path / "missing.yaml")
    bad = tmp_path / "bad.toml"
    bad.write_text("seed = = 1\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config_file(DemoConfig, bad)
    ini = tmp_path / "x.ini"
    ini.write_text("")
    with pytest.raises(ConfigError, match="unknown config format"):
        load_config_file(DemoConfig, ini)


def test_platform_axes_from_a_file(tmp_path):
    """Chen 2023's rail-lifting chassis as a config file: a tuple of axis tables."""
    path = tmp_path / "rail_lift.yaml"
    path.write_text("robot:\n  platform:\n    axes:\n"
                    "      - {name: rail, lower_m: -1.0, upper_m: 8.0, velocity_m_s: 0.3, acceleration_m_s2: 0.5}\n"
                    "      - {name: lift, lower_m: 0.0, upper_m: 0.8, velocity_m_s: 0.1, acceleration_m_s2: 0.2}\n")
    cfg = load_config_file(DemoConfig, path)
    assert cfg.robot.platform.joint_names == ("rail", "lift") and cfg.robot.platform.axes[1].upper_m == 0.8
    bad = tmp_path / "lift_only.yaml"
    bad.write_text("robot:\n  platform:\n    axes:\n"
                   "      - {name: lift, lower_m: 0.0, upper_m: 0.8, velocity_m_s: 0.1, acceleration_m_s2: 0.2}\n")
    with pytest.raises(ConfigError, match="axes"):
        load_config_file(DemoConfig, bad)
