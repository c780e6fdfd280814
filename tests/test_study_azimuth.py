"""`harvest study azimuth` on a handful of fruit: JSON keys and fractions."""
import json

from harvest.app.cli import main


def test_study_json_keys(capsys):
    assert main(["study", "azimuth", "--json", "--fruit", "6", "--seed", "3"]) == 0
    r = json.loads(capsys.readouterr().out)
    for method in ("constrained", "full"):
        m = r[method]
        assert 0.0 <= m["suc_goal"] <= 1.0
        assert set(m["by_side"]) == {"front", "left_right", "back"}
        assert set(m["phi_dev_mean_deg"]) == {"front", "left_right", "back"}
        assert all(0.0 <= v <= 1.0 for v in m["by_side"].values())
        assert all(0.0 <= v <= 180.0 for v in m["phi_dev_mean_deg"].values())
        # a fruit with a free azimuth at some robot position has a goal, and no better than that
        assert set(m["by_position"]) == {f"{0.1 * k:.1f}" for k in range(8)}
        assert max(m["by_position"].values()) <= m["suc_goal"]


def test_study_config_file_changes_the_study(tmp_path, capsys):
    """A what-if file is loaded into the row and goal-search settings, and the study runs on them."""
    path = tmp_path / "whatif.yaml"
    path.write_text("row: {fruit_z_range_m: [0.90, 0.95]}\ngoal: {standoff: 0.0, n_seeds: 1}\n")
    assert main(["study", "azimuth", "--json", "--fruit", "4", "--seed", "3", "--config", str(path)]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["config"] == str(path)
    from harvest.core.config_file import load_config_file
    from harvest.experiments.study_azimuth import run_study
    from harvest.experiments.study_azimuth_config import AzimuthStudyConfig

    cfg = load_config_file(AzimuthStudyConfig, path)
    assert cfg.row.fruit_z_range_m == (0.90, 0.95) and cfg.goal.standoff == 0.0
    assert r["constrained"] == run_study(3, 4, "narrow", "big", config=cfg)["constrained"] | {
        "search_ms_median": r["constrained"]["search_ms_median"]}


def test_study_config_unknown_key_is_refused(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[row]\nfruit_z_rnage_m = [0.9, 1.0]\n")
    assert main(["study", "azimuth", "--fruit", "2", "--config", str(path)]) == 1
    err = capsys.readouterr().err
    assert "row.fruit_z_rnage_m" in err


def test_study_too_crowded_row_is_a_clear_error(tmp_path, capsys):
    path = tmp_path / "crowded.yaml"
    path.write_text("row: {fruit_z_range_m: [0.90, 0.91], fruit_per_stem: 12.0}\n")
    assert main(["study", "azimuth", "--fruit", "40", "--config", str(path)]) == 1
    assert "too crowded" in capsys.readouterr().err
