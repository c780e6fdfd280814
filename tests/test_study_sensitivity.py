"""`harvest study sensitivity` on a handful of fruit, and its statistics on data with known effects."""
import json

import numpy as np
import pytest

from harvest.app.cli import main


@pytest.fixture(scope="module")
def small_study():
    from harvest.experiments.study_sensitivity import run_sensitivity

    return run_sensitivity(seed=3, n_fruit=10, plan=True)


def test_json_keys_and_fractions(capsys, tmp_path):
    assert main(["study", "sensitivity", "--json", "--fruit", "6", "--seed", "3", "--plot", str(tmp_path)]) == 0
    r = json.loads(capsys.readouterr().out)
    combos = {"narrow/big", "narrow/small", "wide/big", "wide/small"}
    assert set(r["suc_goal"]) == combos and set(r["by_position"]) == combos
    for v in r["suc_goal"].values():
        assert set(v) == {"all", "front", "left_right", "back"} and all(0 <= x <= 1 for x in v.values())
    for key, v in r["by_position"].items():
        assert set(v) == {f"{0.1 * k:.1f}" for k in range(8)}
        assert max(v.values()) <= r["suc_goal"][key]["all"] + 1e-12   # any position ≥ each position
    g = r["gee"]
    assert set(g["terms"]) == {"side_right_vs_front", "side_left_vs_front", "side_back_vs_front",
                               "stem_narrow_vs_wide", "ee_big_vs_small"}
    for t in g["terms"].values():
        assert {"beta", "se", "odds_ratio", "ci95", "p"} <= set(t)
    assert set(g["qic"]) >= {"full", "side_only"} and "detected" in g["separation"]
    assert "terms" in g["without_front"] or "error" in g["without_front"]
    names = {p.rsplit("/", 1)[-1] for p in r["plots"]}
    for stem in ("fig10_suc_goal_by_side", "fig11_suc_goal_by_position", "fig12_phi_dev_by_position",
                 "fig12_phi_dev_histograms"):
        assert {f"{stem}.png", f"{stem}.svg"} <= names
        assert (tmp_path / f"{stem}.png").stat().st_size > 0


def test_same_fruit_in_every_combination():
    """Repeated measures: the wide row is the narrow row's stems moved apart, each fruit with its stem."""
    from harvest.experiments.study_azimuth_config import AzimuthStudyConfig
    from harvest.experiments.study_sensitivity import build_rows

    cfg = AzimuthStudyConfig()
    rows, geometry = build_rows(4, 1, 40, cfg)
    narrow, wide = rows[0]["narrow"], rows[0]["wide"]
    assert len(narrow.fruit) == len(wide.fruit) == 40
    stem_x = {s.instance: s.points[0, 0] for s in narrow.search_map.stems}
    wide_x = {s.instance: s.points[0, 0] for s in wide.search_map.stems}
    for a, b in zip(narrow.fruit, wide.fruit):
        assert (a.side, a.stem_instance, a.azimuth, a.instance) == (b.side, b.stem_instance, b.azimuth, b.instance)
        assert np.allclose(a.centre[1:], b.centre[1:])
        # the fruit keeps its place relative to its stem
        assert np.isclose(b.centre[0] - wide_x[b.stem_instance], a.centre[0] - stem_x[a.stem_instance])
    n, w = geometry["narrow"][0]["mean_stem_spacing_m"], geometry["wide"][0]["mean_stem_spacing_m"]
    assert abs(w / n - 1.5) < 0.05
    assert geometry["wide"][0]["fruit_overlaps"] == 0


def test_narrow_big_is_the_azimuth_study(small_study):
    """narrow/big is study azimuth's constrained method on the same seed: same goals, same paths."""
    from harvest.experiments.study_azimuth import run_study

    az = run_study(3, 10, "narrow", "big", plan=True)["constrained"]
    s = small_study
    assert s["suc_goal"]["narrow/big"]["all"] == az["suc_goal"]
    assert {k: s["suc_goal"]["narrow/big"][k] for k in az["by_side"]} == az["by_side"]
    assert s["by_position"]["narrow/big"] == az["by_position"]
    assert s["plan"]["narrow/big"]["suc_path"] == az["suc_path"]
    assert s["plan"]["narrow/big"]["planning"]["by_epsilon"] == az["planning"]["by_epsilon"]


def test_plan_table5_consistent(small_study):
    for key, m in small_study["plan"].items():
        p = m["planning"]
        assert p["fruit_evaluated"] == round(small_study["suc_goal"][key]["all"] * small_study["fruit"])
        assert p["paths"] + sum(p["failures"].values()) == p["fruit_evaluated"]
        if p["paths"]:
            assert abs(sum(p["by_epsilon"].values()) - 1) < 1e-9
            assert 0 < p["jaic_raw"]["mean"] <= p["jaic_smoothed"]["mean"] + 1e-9


def test_workers_give_the_serial_result():
    """Goal-search tasks in two processes give the serial study (the plans' tasks: test_study_azimuth)."""
    from harvest.experiments.study_sensitivity import run_sensitivity
    from harvest.experiments.tasks import Runner

    serial = run_sensitivity(seed=5, n_fruit=8)
    par = run_sensitivity(seed=5, n_fruit=8, runner=Runner(workers=2))
    for key in ("suc_goal", "by_position", "phi_dev", "gee"):     # as JSON: NaN (an SE at separation) == NaN
        assert json.dumps(par[key]) == json.dumps(serial[key]), key


def _simulated(n: int, seed: int, front_always: bool = False):
    """Bac-like data: logit = 3.9 + side + stem + ee + a fruit effect (Table 4's values)."""
    from harvest.experiments.sensitivity_stats import Observation

    rng = np.random.default_rng(seed)
    effect = {"front": 0.0, "right": -2.3, "left": -2.2, "back": -3.1}
    sides = rng.choice(list(effect), size=n)
    u = rng.normal(0, 1, n)
    obs = []
    for i, s in enumerate(sides):
        for stem in ("narrow", "wide"):
            for ee in ("big", "small"):
                eta = 3.9 + effect[s] - 0.65 * (stem == "narrow") - 0.65 * (ee == "big") + u[i]
                ok = (s == "front" and front_always) or rng.random() < 1 / (1 + np.exp(-eta))
                obs.append(Observation(i, s, stem, ee, bool(ok)))
    return obs


def test_gee_recovers_known_effects():
    from harvest.experiments.sensitivity_stats import analyse

    g = analyse(_simulated(600, 1))
    t = g["terms"]
    assert not g["separation"]["detected"]
    for key in ("side_right_vs_front", "side_left_vs_front", "side_back_vs_front"):
        assert t[key]["odds_ratio"] < 1 and t[key]["p"] < 0.01
        assert t[key]["p_bonferroni"] == pytest.approx(min(1.0, 3 * t[key]["p"]))
        lo, hi = t[key]["ci95"]
        assert lo < t[key]["odds_ratio"] < hi
    assert t["side_back_vs_front"]["beta"] < t["side_left_vs_front"]["beta"]
    for key in ("stem_narrow_vs_wide", "ee_big_vs_small"):
        assert -1.0 < t[key]["beta"] < -0.35
    assert g["qic"]["full"] < g["qic"]["side_only"]


def test_separation_is_detected_and_other_terms_still_estimated():
    from harvest.experiments.sensitivity_stats import analyse

    g = analyse(_simulated(300, 2, front_always=True))
    s = g["separation"]
    assert s["detected"] and set(s["by_level"]) == {"front"}
    assert s["by_level"]["front"]["successes"] == s["by_level"]["front"]["observations"]
    for key in ("side_right_vs_front", "side_left_vs_front", "side_back_vs_front"):
        assert g["terms"][key]["beta"] is None and g["terms"][key]["diverges_to"] == "-inf"
    assert g["terms"]["ee_big_vs_small"]["beta"] < 0 and g["terms"]["ee_big_vs_small"]["p"] < 0.05
    # the score test needs no estimate of the diverging β: every side is below front, significantly
    for key in ("side_right_vs_front", "side_left_vs_front", "side_back_vs_front"):
        score = g["terms"][key]["score_test"]
        assert score["p_bonferroni"] < 0.01 and score["p_bonferroni"] == pytest.approx(min(1.0, 3 * score["p"]))


def test_back_against_the_sides_when_front_separates():
    """With front always reached, back vs left+right (the simulated back is 0.85 lower in logit than the
    sides' mean) is still estimated, adjusted for the other factors; front fruit never enter it."""
    from harvest.experiments.sensitivity_stats import analyse_without_front

    w = analyse_without_front(_simulated(600, 5, front_always=True))
    t = w["terms"]["side_back_vs_left_right"]
    assert not w["separation"]["detected"]
    assert t["odds_ratio"] < 1 and t["p"] < 0.05 and t["ci95"][1] < 1.5
    assert w["terms"]["ee_big_vs_small"]["beta"] < 0
    n_front = sum(o.side == "front" for o in _simulated(600, 5, front_always=True))
    assert w["n_observations"] == 2400 - n_front


def test_a_constant_factor_is_dropped():
    from harvest.experiments.sensitivity_stats import Observation, analyse

    obs = [Observation(o.cluster, o.side, "recorded", o.ee, o.success) for o in _simulated(200, 3)
           if o.stem == "narrow"]
    g = analyse(obs)
    assert "stem_narrow_vs_wide" not in g["terms"] and g["dropped"] == ["stem"]


def test_from_recording(capsys):
    """--from: the recorded session's map is studied with S_Stem as recorded; no fruit is a clear error."""
    from harvest.experiments.recorded_rows import load_recorded_rows

    path = "recordings/reference/demo-seed2-fruit2.mcap"
    rows = load_recorded_rows([path])
    code = main(["study", "sensitivity", "--json", "--from", path])
    out = capsys.readouterr()
    if any(r.fruit for r in rows):
        assert code == 0
        r = json.loads(out.out)
        assert set(r["suc_goal"]) == {"recorded/big", "recorded/small"}
        assert r["fruit"] == sum(len(x.fruit) for x in rows)
    else:
        assert code == 1 and "no fruit" in out.err


def test_bad_input_is_a_usage_error(capsys):
    assert main(["study", "sensitivity", "--fruit", "0"]) == 2
    assert "--fruit" in capsys.readouterr().err
    assert main(["study", "sensitivity", "--from", "/nonexistent/x.mcap"]) == 1
    assert "x.mcap" in capsys.readouterr().err
