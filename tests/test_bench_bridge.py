"""`harvest bench bridge` smoke test: a few of each measurement, the public JSON keys, sane values."""
import json

from harvest.app.cli import main


def test_bench_bridge_prints_the_public_keys_beside_raw_zenoh(capsys):
    assert main(["bench", "bridge", "--json", "--pings", "20", "--clouds", "3", "--goals", "5",
                 "--codec-runs", "2"]) == 0
    out = json.loads(capsys.readouterr().out)
    for part in (out, out["raw_zenoh"]):
        assert set(part["small_one_way_us"]) == {"p50", "p99"} and part["small_one_way_us"]["p50"] > 0
        assert part["cloud_300k_per_s"] > 0 and set(part["goal_roundtrip_ms"]) == {"p50", "p99"}
        assert set(part["tls"]["small_one_way_us"]) == {"p50", "p99"}
    assert set(out["cloud_300k_codec_ms"]) >= {"encode", "decode"}
    assert out["sizes_bytes"]["small"] >= 1024 and out["sizes_bytes"]["cloud_300k"] > 300_000 * 19
    assert set(out["stream_small_one_way_us"]) == {"p50", "p99"}
    assert set(out["ratio"]) == {"small_one_way_p50_ours_over_raw", "stream_small_one_way_p50_ours_over_raw",
                                 "cloud_per_s_ours_over_raw", "tls_over_plain_small_p50"}


def test_bench_bridge_refuses_too_few_runs(capsys):
    assert main(["bench", "bridge", "--pings", "1"]) == 2
    assert "--pings must be at least 2" in capsys.readouterr().err
