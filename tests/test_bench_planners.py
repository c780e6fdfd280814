"""`harvest bench planners` (the full comparison is a CLI command, not a test): its JSON keys and their sanity,
the perturbed instances, the Chen Fig. 6-style scene, the paired statistics and the CLI's refusals."""
import json

import numpy as np
import pytest

from harvest.app.cli import main
from harvest.experiments.bench_planners import PLANNERS
from harvest.experiments.chen_scene import ChenSceneConfig, chen_problem
from harvest.experiments.paired_stats import cluster_bootstrap_ci, mcnemar_exact, paired_ratio, paired_test
from harvest.experiments.problems import PerturbationConfig, make_problem, perturbed, problems
from harvest.mapping.types import ObstacleMap


def _bench(capsys, *args) -> dict:
    assert main(["bench", "planners", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def _check_planner_block(block: dict, names) -> None:
    assert set(block["planners"]) == set(names)
    plans = block["plans"]
    assert plans == block["runs"] * block["repeats"]
    common = block["common_successes"]
    for name, r in block["planners"].items():
        assert r["plans"] == plans and 0 <= r["successes"] <= plans
        assert r["success_rate"] == pytest.approx(r["successes"] / plans, abs=1e-3)
        assert common <= r["successes"]
        assert r["time_s"]["median"] > 0 and r["time_s"]["p95"] >= r["time_s"]["median"]
        for key in ("jaic_raw", "jaic_smoothed", "checks", "tcp_path_m", "jaic"):
            assert set(r[key]) == {"median", "p95"}
        assert r["jaic"] == r["jaic_smoothed"]               # today's key: the smoothed JAIC
        if common:
            assert 0 < r["jaic_raw"]["median"] <= 1.0 and 0 < r["jaic_smoothed"]["median"] <= 1.0
            assert r["tcp_path_m"]["median"] > 0 and r["checks"]["median"] >= 1
        if r["successes"]:
            assert r["fcl_check_s"]["median"] > 0 and r["smoothing_time_s"]["median"] >= 0
        assert 0 <= r["wall_clock_cap_hits"] <= r["plans"] - r["successes"]
    for name, pair in block["paired"].items():
        ratio = pair.get("tcp_path_ratio_vs_rrt_connect")
        if ratio is None:
            continue
        assert ratio["n"] == common
        if common:
            lo, hi = ratio["ci95"]
            assert ratio["median"] > 0 and 0 < lo <= ratio["median"] <= hi
        wider = pair["tcp_path_ratio_vs_rrt_connect_both_solved"]
        assert common <= wider["n"] <= min(block["planners"][name]["successes"],
                                           block["planners"]["rrt_connect"]["successes"])


def test_bench_planners_json_smoke(capsys):
    res = _bench(capsys, "--runs", "1", "--repeats", "2", "--timeout", "0.5", "--seed", "3", "--scene", "row")
    assert res["runs"] == 1 and res["repeats"] == 2 and res["timeout_s"] == 0.5 and res["map"] == "truth"
    assert res["describes"] == "row" and set(res["scenes"]) == {"row"}
    _check_planner_block(res, PLANNERS)
    assert set(res["paired"]) == set(PLANNERS) - {"rrt_connect"}
    assert "time_ratio_vs_tsrrt" in res["paired"]["region_guided"]
    pert = res["perturbation"]
    assert pert["radius_m"] > 0 and pert["redrawn"] >= 0 and pert["nominal_instances"] <= res["plans"]
    ab = res["ablation"]
    assert ab["success"]["n"] == res["plans"] and 0 <= ab["success"]["p_value"] <= 1
    assert ab["time_s"]["n"] == res["plans"] and isinstance(ab["significant_at_0.05"], bool)
    assert ab["tcp_path_m"]["n"] == ab["both_solved"] <= min(res["planners"]["region_guided"]["successes"],
                                                             round(ab["ablation_success_rate"] * res["plans"]))
    assert set(res["targets"]) >= {"region_guided_success", "region_guided_time", "jaic_smoothed"}
    assert all(t["holds"] in (True, False, None) for t in res["targets"].values())


def test_bench_planners_chen_scene_pairs(capsys):
    names = ("rrt_connect", "bi_rrt")
    res = _bench(capsys, "--scene", "chen", "--chen-repeats", "3", "--timeout", "1", "--planners", ",".join(names),
                 "--no-ablation")
    assert res["describes"] == "chen" and res["runs"] == 1 and res["repeats"] == 3
    _check_planner_block(res, names)
    assert res["common_successes"] >= 1             # both solve this scene: the ratios are checked on real pairs
    assert res["paired"]["bi_rrt"]["tcp_path_ratio_vs_rrt_connect"]["n"] == res["common_successes"]
    assert res["perturbation"]["radius_m"] == pytest.approx(0.1)
    assert "ablation" not in res


def test_a_planning_cut_by_the_wall_clock_is_counted_and_one_that_spent_its_budget_is_not():
    from harvest.experiments.bench_planners import _planner_call, plan_once
    from harvest.planning.region_guided import RegionGuidedConfig, plan_region_guided

    problem = next(iter(problems(3, 1)))
    assert not problem.checker.segment_free(problem.start, problem.goal, 0.01)     # needs a search
    rrt, _ = _planner_call("rrt", 0.001, None)
    cut = plan_once(rrt, problem, 5, timeout_s=0.001)
    assert not cut["ok"] and cut["status"] == "timeout" and cut["capped"]
    one_sample = RegionGuidedConfig(max_iterations=1, timeout_s=5.0)
    spent = plan_once(lambda arm, ch, s, g, seed: plan_region_guided(arm, ch, s, g, np.random.default_rng(seed),
                                                                     one_sample), problem, 5, timeout_s=5.0)
    assert not spent["ok"] and spent["status"] == "timeout" and not spent["capped"]


@pytest.mark.parametrize("args", [["--runs", "0"], ["--repeats", "0"], ["--planners", "rrt_connect,nope"],
                                  ["--timeout", "-1"], ["--chen-repeats", "x"]])
def test_bench_planners_refuses_bad_input(args, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "planners", *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "error" in err and "Traceback" not in err


def test_perturbation_keeps_problems_feasible_and_differs_between_repeats():
    p = next(iter(problems(3, 1)))
    assert p.perturb is not None and p.fcl is not None
    a = perturbed(p, np.random.default_rng([3, 0, 0]))
    b = perturbed(p, np.random.default_rng([3, 0, 1]))
    again = perturbed(p, np.random.default_rng([3, 0, 0]))
    for inst in (a, b):
        assert not inst.nominal
        q = inst.problem
        assert all(c.is_free(x) for c in (q.checker, q.fcl) for x in (q.start, q.goal))
        np.testing.assert_array_equal(q.goal, p.goal)
    stems = lambda inst: np.concatenate([s.points for s in inst.problem.obstacle_map.stems])  # noqa: E731
    assert not np.allclose(stems(a), stems(b))                       # repeats differ
    np.testing.assert_array_equal(stems(a), stems(again))           # same seed, same scene
    # the target and its stem stay put; every other stem moves within the row shift
    target = p.obstacle_map.fruit_by_instance(p.target)
    np.testing.assert_array_equal(a.problem.obstacle_map.fruit_by_instance(p.target).centre, target.centre)
    for s0, s1 in zip(p.obstacle_map.stems, a.problem.obstacle_map.stems):
        shift = s1.points - s0.points
        assert np.allclose(shift, shift[0]) and shift[0, 2] == 0.0
        assert np.linalg.norm(shift[0]) <= p.perturb.radius_m + 1e-12
        if s0.instance == target.stem_instance:
            assert not shift.any()
    # no perturbation asked for: the nominal problem
    assert perturbed(p, np.random.default_rng(0), PerturbationConfig(enabled=False)).problem is p
    # the feasibility oracle found a path for each kept instance; starved to one iteration it only solves an
    # instance whose straight line the perturbation left free, and every other draw it rejects is counted
    assert a.infeasible_redraws == 0
    starved = PerturbationConfig(max_draws=3, feasibility_iterations=1)
    insts = [perturbed(p, np.random.default_rng([3, 1, k]), starved) for k in range(6)]
    assert all(i.straight_line_free or (i.nominal and i.problem is p) for i in insts)
    assert sum(i.infeasible_redraws for i in insts) >= 1


def test_chen_scene_builds_and_needs_planning():
    cfg = ChenSceneConfig()
    p = chen_problem(cfg)
    cells = p.obstacle_map.cells
    cubes = sum(int(np.prod(np.round(np.asarray(size) / cfg.cube_m))) for _, size in cfg.blocks)
    assert len(cells) == cubes and np.all(cells.sizes == cfg.cube_m)
    assert all(c.is_free(q) for c in (p.checker, p.fcl) for q in (p.start, p.goal))
    assert not p.checker.segment_free(p.start, p.goal, 0.01) and not p.fcl.segment_free(p.start, p.goal, 0.01)
    # without the blocks the straight line is free: the blocks are what make it a planning problem
    bare_map = ObstacleMap(p.obstacle_map.header, b"", cfg.resolution_m, (), (), p.obstacle_map.fruit)
    bare = make_problem(p.arm, bare_map, p.scene_config, cfg.rail_position_m, p.target, p.start, p.goal)
    assert bare.fcl.segment_free(p.start, p.goal, 0.01)
    # perturbation: every block moves, within the 0.1 m ball (plus the 1 cm snap), and start and goal stay free
    inst = perturbed(p, np.random.default_rng(5))
    assert not inst.nominal
    moved = inst.problem.obstacle_map.cells.centres - cells.centres
    per_cube = np.linalg.norm(moved, axis=1)
    assert per_cube.max() <= cfg.neighbourhood_m + np.sqrt(3) * cfg.resolution_m and per_cube.min() > 0
    with pytest.raises(ValueError, match="cube_m"):
        ChenSceneConfig(cube_m=0.035)


def test_paired_statistics():
    rng = np.random.default_rng(0)
    clusters = np.repeat(np.arange(10), 3)
    base = rng.uniform(1.0, 2.0, 30)
    r = paired_ratio(0.5 * base, base, clusters)
    assert r["median"] == pytest.approx(0.5) and r["ci95"] == [pytest.approx(0.5), pytest.approx(0.5)] and r["n"] == 30
    noisy = paired_ratio(base * rng.uniform(0.4, 0.8, 30), base, clusters)
    lo, hi = noisy["ci95"]
    assert 0.4 <= lo < noisy["median"] < hi <= 0.8
    assert cluster_bootstrap_ci(np.ones(4), np.arange(4)) == (1.0, 1.0)
    assert paired_ratio([], [], [])["median"] is None
    with pytest.raises(ValueError, match="denominator"):
        paired_ratio([1.0], [0.0], [0])
    t = paired_test(base + 1.0, base)
    assert t["median_difference"] == pytest.approx(1.0) and t["p_value"] < 0.001
    assert paired_test(base, base)["p_value"] == 1.0
    m = mcnemar_exact(np.ones(10, bool), np.r_[np.zeros(8, bool), np.ones(2, bool)])
    assert m["a_only"] == 8 and m["b_only"] == 0 and m["p_value"] < 0.01


def test_study_granularity_json_smoke(capsys):
    assert main(["study", "granularity", "--json", "--runs", "1", "--min", "3", "--max", "4", "--timeout", "1.0"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res["granularity"]) == {"3", "4"} and res["runs"] == 1
    for r in res["granularity"].values():
        assert 0.0 <= r["success_rate"] <= 1.0 and r["time_s"]["median"] > 0
