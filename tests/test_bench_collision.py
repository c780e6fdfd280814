"""`harvest bench collision` smoke test on a few configurations."""
import json

from harvest.app.cli import main


def test_bench_json_keys(capsys):
    assert main(["bench", "collision", "--json", "--configs", "400", "--fcl-configs", "200", "--repeats", "1",
                 "--fruit", "12"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["configs"] == 400
    assert r["fast"]["checks_per_s"] > 0 and r["fcl"]["checks_per_s"] > 0
    assert r["fast_free_fcl_collides"] == 0
    assert 0 <= r["fast_collides_fcl_free"] <= 200


def test_bench_reports_goal_search_time(capsys):
    assert main(["bench", "collision", "--json", "--configs", "200", "--fcl-configs", "50", "--repeats", "1",
                 "--fruit", "12", "--goal-fruit", "3"]) == 0
    g = json.loads(capsys.readouterr().out)["goal_search_ms"]
    assert g["fruit"] == 3 and g["median"] > 0 and g["p90"] >= g["median"]
