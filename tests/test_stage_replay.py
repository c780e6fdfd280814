"""`harvest replay --stage`: each stage re-run on the recorded inputs of a session and diffed with its recorded
outputs. The committed reference reproduces exactly (tests/test_reference_sessions.py); here a session with
one stage output doctored shows as a difference in that stage, named by field, and only there."""
import dataclasses
import json

import numpy as np
import pytest

from harvest.app.cli import main
from harvest.bridge import keys
from harvest.recordings.reader import read_messages, session_metadata
from harvest.recordings.recorder import McapRecorder

from reference_sessions import DEMO_REFERENCE


def _rewrite(src, dst, change) -> int:
    """Copy the stage messages of ``src`` to ``dst`` (same keys, times, seed), passing each through
    ``change(key, index_on_key, msg)``; returns how many messages ``change`` altered."""
    meta = session_metadata(src)
    counts: dict[str, int] = {}
    altered = 0
    with McapRecorder(dst, robot=meta["robot"], seed=int(meta["seed"]), command_line=["test"]) as rec:
        for key, log_time, msg in read_messages(src):
            i = counts[key] = counts.get(key, -1) + 1
            new = change(key, i, msg)
            altered += new is not msg
            rec.write(key, new, log_time_ns=log_time)
    return altered


def _replay(path, stage, capsys) -> tuple[int, dict]:
    code = main(["replay", str(path), "--stage", stage, "--json"])
    return code, json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def doctored(tmp_path_factory):
    """The reference with the first plan's middle waypoint moved by 0.01 rad (a planner that changed)."""
    path = tmp_path_factory.mktemp("doctored") / "plan-changed.mcap"

    def change(key, i, msg):
        if key == keys.plan() and i == 0:
            path_q = msg.path.copy()
            path_q[len(path_q) // 2, 2] += 0.01
            return dataclasses.replace(msg, path=path_q)
        return msg
    assert _rewrite(DEMO_REFERENCE, path, change) == 1
    return path


def test_a_changed_plan_shows_in_the_plan_stage_named_by_field(doctored, capsys):
    code, report = _replay(doctored, "plan", capsys)
    assert code == 1 and report["stages"] == ["plan"]
    plan = report["plan"]
    assert plan["different"] == 1 and plan["identical"] == plan["messages"] - 1 >= 1
    assert plan["first_difference"].startswith("plan[0]") and "path" in plan["first_difference"]


def test_the_other_stages_of_the_doctored_session_still_reproduce(doctored, capsys):
    for stage in ("perception", "mapping", "goal"):
        code, report = _replay(doctored, stage, capsys)
        assert code == 0 and report[stage]["different"] == 0 and report[stage]["identical"] >= 1, stage


def test_control_re_times_the_recorded_plan_so_the_changed_plan_shows_there_too(doctored, capsys):
    """Control's input is the recorded plan: timed again, it no longer gives the trajectory that was sent."""
    code, report = _replay(doctored, "control", capsys)
    control = report["control"]
    assert code == 1 and control["different"] >= 1
    assert control["first_difference"].startswith("arm trajectory[0] (the plan timed)")
    assert control["identical"] >= 1      # the rail moves and the second fruit's trajectories are unchanged


def test_a_session_without_its_seed_skips_the_random_stages_and_says_why(tmp_path, capsys):
    path = tmp_path / "no-seed.mcap"
    with McapRecorder(path, robot="r1", seed=None, command_line=["test"]) as rec:
        for key, log_time, msg in read_messages(DEMO_REFERENCE, topics=[keys.target(), keys.goal()]):
            rec.write(key, msg, log_time_ns=log_time)
    code, report = _replay(path, "goal", capsys)
    assert code == 0 and report["goal"]["identical"] == 0 and report["goal"]["skipped"] == 2
    assert report["goal"]["skip_reasons"] == ["the session names no seed"]


def test_bad_stage_and_missing_file_are_one_line_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["replay", str(DEMO_REFERENCE), "--stage", "dreaming"])
    assert info.value.code == 2 and "invalid choice: 'dreaming'" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "nothing.mcap")]) == 1
    err = capsys.readouterr().err
    assert "no such session file" in err and "Traceback" not in err


def test_the_text_report_lists_every_stage(capsys):
    assert main(["replay", str(DEMO_REFERENCE), "--stage", "perception"]) == 0
    out = capsys.readouterr().out
    assert "perception" in out and "identical" in out and "real time" in out
    assert np.isfinite(float(out.split("re-ran at ")[1].split("x")[0]))


def test_a_truncated_session_replays_up_to_its_last_complete_chunk_and_says_where_it_ends(tmp_path, capsys):
    from mcap.reader import make_reader

    with open(DEMO_REFERENCE, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    last = chunks[-2]       # cut inside the second-to-last chunk: everything before it replays
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(DEMO_REFERENCE.read_bytes()[:last.chunk_start_offset + last.chunk_length // 2])
    code, report = _replay(cut, "all", capsys)
    assert code == 0 and report["different"] == 0
    assert report["end"] and str(last.chunk_start_offset) in report["end"]
    assert report["perception"]["identical"] >= 1
    assert main(["replay", str(cut), "--stage", "perception"]) == 0
    assert "note: " in capsys.readouterr().out


def test_playback_loops_and_refuses_a_bad_rate(capsys):
    from harvest.bridge.bus import Bus
    from harvest.bridge.zenoh_config import free_loopback_endpoint, zenoh_config
    from harvest.recordings.replay import parse_rate, play_session

    assert parse_rate("max") is None and parse_rate("2.5") == 2.5
    for bad in ("0", "-1", "fast", "inf"):
        with pytest.raises(ValueError, match="rate must be a positive number"):
            parse_rate(bad)
    assert main(["replay", str(DEMO_REFERENCE), "--publish", "--rate", "fast"]) == 2
    assert "--rate" in capsys.readouterr().err
    with Bus.open(zenoh_config(listen=[free_loopback_endpoint()])) as bus:
        once = play_session(str(DEMO_REFERENCE), bus, None, wait_for_subscriber_s=0)
        twice = play_session(str(DEMO_REFERENCE), bus, None, wait_for_subscriber_s=0, loops=2)
    assert once > 0 and twice == 2 * once
