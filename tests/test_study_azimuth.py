"""`harvest study azimuth` on a handful of fruit: JSON keys and fractions."""
import json

from bridge.cli import main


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
