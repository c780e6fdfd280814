"""The `harvest` console script, run as a user would run it."""
import json
import subprocess
import sys


def _harvest(*args, check=True):
    return subprocess.run([sys.executable, "-m", "harvest.app.cli", *args], capture_output=True, text=True,
                          timeout=300, check=check, stdin=subprocess.DEVNULL)


def test_demo_json_then_replay(tmp_path):
    record = tmp_path / "s.mcap"
    out = _harvest("demo", "--json", "--seed", "0", "--fruit", "2", "--record", str(record))
    summary = json.loads(out.stdout)
    for key in ("fruit_total", "goal_found", "path_found", "executed", "record"):
        assert key in summary
    assert summary["fruit_total"] == 2 and summary["record"] == str(record) and record.is_file()
    assert summary["executed"] <= summary["path_found"] <= summary["goal_found"] <= summary["fruit_total"]
    assert summary["executed"] >= 1

    replay = json.loads(_harvest("replay", "--json", str(record)).stdout)
    assert replay["perception"]["frames"] >= 1 and replay["perception"]["different"] == 0
    assert replay["messages"] == sum(c["count"] for c in replay["channels"].values())
    assert all(t.endswith("/foxglove") for t in replay["view_channels"]) and replay["view_channels"]


def test_demo_text_prints_a_line_per_fruit(tmp_path):
    """Text output, with the simulated controllers in a child process reached over Zenoh."""
    out = _harvest("demo", "--fruit", "1", "--seed", "3", "--controllers", "process",
                   "--record", str(tmp_path / "t.mcap"))
    lines = out.stdout.splitlines()
    assert sum(line.startswith("fruit 1/1") for line in lines) == 1
    assert any(line.startswith("recorded: ") for line in lines)
    assert "controllers in a process" in lines[0] and lines[-2].startswith("1/1 fruit executed")


def test_bad_arguments_are_refused_clearly(tmp_path):
    out = _harvest("demo", "--fruit", "0", check=False)
    assert out.returncode == 2 and "--fruit" in out.stderr
    out = _harvest("replay", str(tmp_path / "missing.mcap"), check=False)
    assert out.returncode != 0 and "missing.mcap" in out.stderr
    bad = tmp_path / "typo.yaml"
    bad.write_text("pipeline:\n  planer: {}\n")
    out = _harvest("demo", "--config", str(bad), check=False)
    assert out.returncode == 1 and "unknown key 'pipeline.planer'" in out.stderr
    assert "demo" in _harvest("--help").stdout


def test_replay_publishes_the_session_onto_zenoh(tmp_path):
    """`harvest replay --publish` in a child process; this process subscribes to every key and counts."""
    import collections
    import threading

    from harvest.bridge import keys
    from harvest.app.demo import DemoConfig, run_demo
    from harvest.recordings.reader import VIEW_SUFFIX, summarise
    from harvest.bridge.bus import Bus
    from harvest.bridge.zenoh_config import free_loopback_endpoint, zenoh_config

    record = tmp_path / "p.mcap"
    run_demo(DemoConfig(seed=1, fruit=1, record=str(record)))
    expected = {t: c["count"] for t, c in summarise(record).items() if not t.endswith(VIEW_SUFFIX)}
    total = sum(expected.values())
    endpoint = free_loopback_endpoint()
    got, done = [], threading.Event()
    with Bus.open(zenoh_config(listen=[endpoint])) as bus:
        def on_message(key, msg):
            got.append(key)
            if len(got) >= total:
                done.set()
        bus.subscribe(keys.robot_wildcard(), on_message, with_key=True)
        out = _harvest("replay", "--publish", "--speed", "max", "--json", "--connect", endpoint, str(record))
        assert json.loads(out.stdout)["published"] == total
        assert done.wait(20.0), f"received {len(got)} of {total}"
    assert dict(collections.Counter(got)) == expected
