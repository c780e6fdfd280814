"""`harvest bench perception` smoke test: one frame, the public JSON keys, values in range."""
import json

from harvest.app.cli import main
from harvest.experiments.bench_perception import run_bench

KEYS = {"iou", "fruit_recall", "fruit_precision", "fruit_centre_error_m", "stem_axis_error_m", "frame_ms"}


def test_bench_one_frame_has_the_public_keys_and_sane_values():
    out = run_bench(seed=12345, frames=1)
    for path in ("rgbd", "stereo"):
        r = out[path]
        assert KEYS <= set(r)
        assert set(r["iou"]) == {"fruit", "stem", "wire", "leaf"}
        assert all(v is None or 0.0 <= v <= 1.0 for v in r["iou"].values())
        for k in ("fruit_centre_error_m", "stem_axis_error_m", "frame_ms"):
            assert set(r[k]) == {"median", "p95"}
        assert r["frame_ms"]["median"] > 0
    # RGB-D on the default preset: the stems of one frame are found and placed within 1 cm.
    assert out["rgbd"]["iou"]["stem"] > 0.5 and out["rgbd"]["stem_axis_error_m"]["median"] < 0.01


def test_cli_prints_one_json_object(capsys):
    assert main(["bench", "perception", "--json", "--frames", "1", "--seed", "4", "--preset", "tomato"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert KEYS <= set(out["rgbd"]) and KEYS <= set(out["stereo"]) and out["config"]["preset"] == "tomato"
    assert main(["bench", "perception", "--preset", "kiwi"]) == 2
    assert "unknown preset" in capsys.readouterr().err
