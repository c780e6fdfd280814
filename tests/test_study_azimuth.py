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


def _plan_study(capsys, *extra):
    assert main(["study", "azimuth", "--json", "--fruit", "5", "--seed", "3", *extra]) == 0
    return json.loads(capsys.readouterr().out)


def test_plan_json_keys_and_measures(capsys):
    """--plan adds Suc_Path, Suc_Mot and Table 5's columns per method, consistent with Eqs 3–4; goals unchanged."""
    r = _plan_study(capsys, "--plan")
    base = _plan_study(capsys)
    assert "suc_path" not in base["constrained"] and "full_only" not in base
    for method in ("constrained", "full"):
        m, b = r[method], base[method]
        for key in ("suc_goal", "by_side", "phi_dev_mean_deg", "by_position", "failures"):
            assert m[key] == b[key], key                 # planning draws nothing from the goal streams
        p = m["planning"]
        assert 0.0 <= m["suc_path"] <= 1.0 and m["suc_mot"] <= m["suc_goal"]
        assert abs(m["suc_mot"] - m["suc_goal"] * m["suc_path"]) < 1e-9
        assert p["fruit_evaluated"] == round(m["suc_goal"] * r["fruit"])
        assert p["paths"] == round(m["suc_path"] * p["fruit_evaluated"])
        assert p["paths"] + sum(p["failures"].values()) == p["fruit_evaluated"]
        assert set(p["by_epsilon"]) == {"0.07", "0.05", "0.03"}
        if p["paths"]:
            assert abs(sum(p["by_epsilon"].values()) - 1.0) < 1e-9
            assert 0.0 < p["jaic_raw"]["mean"] <= p["jaic_smoothed"]["mean"] + 1e-9 <= 1.0 + 1e-9
            assert p["time_s"]["mean"] > 0.0 and p["time_s"]["sd"] >= 0.0
            assert p["collision_checks_mean"] > 0
        assert 0 <= p["target_kept"] <= p["fruit_evaluated"]
    assert r["constrained"]["planning"]["paths"] + r["full"]["planning"]["paths"] > 0
    assert 0 <= r["full_only"]["paths"] <= r["full_only"]["goals"]


def test_plan_same_seed_same_result():
    from harvest.experiments.study_azimuth import run_study

    def measures(r):
        return [(r[m]["suc_path"], r[m]["planning"]["by_epsilon"], r[m]["planning"]["jaic_smoothed"],
                 r[m]["planning"]["collision_checks_mean"]) for m in ("constrained", "full")]

    first = run_study(4, 3, "narrow", "big", plan=True)
    assert measures(first) == measures(run_study(4, 3, "narrow", "big", plan=True))


def test_plan_seeds_are_distinct_and_valid():
    from harvest.experiments.study_azimuth import plan_seed

    seeds = {plan_seed(s, m, i) for s in (0, 1) for m in (0, 1) for i in range(50)}
    assert len(seeds) == 200 and min(seeds) >= 1 and max(seeds) < 2**31
    assert plan_seed(7, 1, 3) == plan_seed(7, 1, 3)


def test_plan_counts_a_path_only_if_fcl_passes(monkeypatch):
    """FCL on the true row is every smoothed path's dense check: when it finds everything in collision, each
    attempt runs the whole ε cascade and fails, and Suc_Path is 0."""
    from harvest.experiments.study_azimuth import run_study
    from harvest.planning.collision import FclChecker

    monkeypatch.setattr(FclChecker, "is_free", lambda self, q: False)
    r = run_study(3, 3, "narrow", "big", plan=True)
    for method in ("constrained", "full"):
        p = r[method]["planning"]
        assert r[method]["suc_path"] == 0.0 and r[method]["suc_mot"] == 0.0
        assert p["paths"] == 0 and sum(p["by_epsilon"].values()) == 0.0
        assert p["failures"] == {"invalid_path": p["fruit_evaluated"]} and p["target_kept"] == 0


def test_plan_text_prints_table3_with_the_paper(capsys):
    assert main(["study", "azimuth", "--plan", "--fruit", "3", "--seed", "2"]) == 0
    out = capsys.readouterr()
    rows: dict[str, list[str]] = {}
    for line in out.out.splitlines():
        if line.startswith("  Suc_"):
            rows.setdefault(line.split()[0], line.split())     # Table 3's, printed before Table 5's Suc_Path
    # ours, then the paper's value, for each method (Table 3: 63/66, 100/96, 63/64 %)
    assert rows["Suc_Goal"][3:5] == ["63", "%"] and rows["Suc_Goal"][7:9] == ["66", "%"]
    assert rows["Suc_Path"][3:5] == ["100", "%"] and rows["Suc_Path"][7:9] == ["96", "%"]
    assert rows["Suc_Mot"][3:5] == ["63", "%"] and rows["Suc_Mot"][7:9] == ["64", "%"]
    assert "Table 5" in out.out and "mean JAIC after smoothing" in out.out and "0.91" in out.out


def test_plan_config_file_reaches_the_planner(tmp_path, capsys):
    """A what-if 'plan' table sets the cascade (one ε here); a bad value is refused naming its field."""
    path = tmp_path / "one_eps.yaml"
    path.write_text("plan: {resolutions: [0.07]}\n")
    r = _plan_study(capsys, "--plan", "--config", str(path))
    assert set(r["constrained"]["planning"]["by_epsilon"]) == {"0.07"}
    bad = tmp_path / "bad.yaml"
    bad.write_text("plan: {resolutions: [0.0]}\n")
    assert main(["study", "azimuth", "--plan", "--fruit", "2", "--config", str(bad)]) == 1
    assert "resolutions" in capsys.readouterr().err


def test_plan_flag_is_explained(capsys):
    import pytest

    with pytest.raises(SystemExit):
        main(["study", "azimuth", "--help"])
    assert "--plan" in capsys.readouterr().out


def test_workers_give_the_serial_result():
    """Goal searches and plans as tasks: two processes give exactly the serial study (timings aside)."""
    from harvest.experiments.study_azimuth import run_study
    from harvest.experiments.tasks import Runner

    def measures(r):
        drop = {"search_ms_median", "planning"}
        return {m: ({k: v for k, v in r[m].items() if k not in drop},
                    r[m]["planning"]["by_epsilon"], r[m]["planning"]["jaic_smoothed"], r[m]["planning"]["failures"])
                for m in ("constrained", "full")} | {"full_only": r["full_only"]}

    serial = run_study(6, 9, "narrow", "big", plan=True)
    assert measures(run_study(6, 9, "narrow", "big", plan=True, runner=Runner(workers=2))) == measures(serial)


def test_progress_is_reported_per_task():
    from harvest.experiments.study_azimuth import run_study

    calls = []
    run_study(3, 3, "narrow", "big", progress=lambda d, t: calls.append((d, t)))
    assert calls and calls[-1][0] == calls[-1][1] and [d for d, _ in calls] == sorted(d for d, _ in calls)


def test_plot_writes_the_figures(tmp_path, capsys):
    assert main(["study", "azimuth", "--json", "--fruit", "4", "--seed", "3", "--plot", str(tmp_path)]) == 0
    r = json.loads(capsys.readouterr().out)
    for stem in ("fig10_suc_goal_by_side_and_method", "fig11_suc_goal_by_position", "fig12_phi_dev_histograms"):
        for ext in ("png", "svg"):
            assert (tmp_path / f"{stem}.{ext}").stat().st_size > 0 and str(tmp_path / f"{stem}.{ext}") in r["plots"]


def test_from_recording(capsys):
    from harvest.experiments.recorded_rows import load_recorded_rows

    path = "recordings/reference/demo-seed2-fruit2.mcap"
    code = main(["study", "azimuth", "--json", "--from", path])
    out = capsys.readouterr()
    if any(r.fruit for r in load_recorded_rows([path])):
        assert code == 0 and json.loads(out.out)["spacing"] == "as recorded"
    else:
        assert code == 1 and "no fruit" in out.err
    assert main(["study", "azimuth", "--from", path, "--map", "perceived"]) == 2
    assert "--from" in capsys.readouterr().err
