"""Smoke test of `harvest bench planners` (the full comparison is a CLI command, not a test)."""
import json

from harvest.app.cli import main
from harvest.experiments.bench_planners import PLANNERS


def test_bench_planners_json_smoke(capsys):
    assert main(["bench", "planners", "--json", "--runs", "1", "--timeout", "0.5", "--seed", "3"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["runs"] == 1 and res["timeout_s"] == 0.5
    assert set(res["planners"]) == set(PLANNERS)
    for name, r in res["planners"].items():
        assert 0.0 <= r["success_rate"] <= 1.0
        assert r["time_s"]["median"] > 0
        if r["success_rate"] > 0:
            assert r["tcp_path_m"]["median"] > 0 and 0 < r["jaic"]["median"] <= 1.0
    assert res["planners"]["rrt_connect"]["success_rate"] + res["planners"]["region_guided"]["success_rate"] >= 1


def test_study_granularity_json_smoke(capsys):
    assert main(["study", "granularity", "--json", "--runs", "1", "--min", "3", "--max", "4", "--timeout", "1.0"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res["granularity"]) == {"3", "4"} and res["runs"] == 1
    for r in res["granularity"].values():
        assert 0.0 <= r["success_rate"] <= 1.0 and r["time_s"]["median"] > 0
