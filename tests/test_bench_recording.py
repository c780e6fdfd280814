"""`harvest bench recording` smoke test: its --help, and the SIGKILL measurement on a small synthetic child
that records 100 Hz joint states (structure only: the full bench runs real demos; no timing is asserted)."""
from __future__ import annotations

import math
import sys
import textwrap

import pytest

from harvest.app.cli import main
from harvest.experiments.bench_recording import ChildFailed, kill_when_ready, measure_killed_file

CHILD = textwrap.dedent("""
    import sys, time
    import numpy as np
    from harvest.bridge import keys
    from harvest.control.types import JointState
    from harvest.core.header import Header
    from harvest.recordings.recorder import McapRecorder

    rec = McapRecorder(sys.argv[1])
    names = ("j1", "j2", "j3")
    next_at = time.monotonic()
    n = 0
    while True:
        now = time.time_ns()
        rec.write(keys.arm().state, JointState(Header(now, "base"), names, np.zeros(3), np.zeros(3)), log_time_ns=now)
        n += 1
        if n == 100:
            print("ready", flush=True)
        next_at += 0.01
        time.sleep(max(0.0, next_at - time.monotonic()))
""")


def test_bench_recording_help_names_its_options(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["bench", "recording", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for option in ("--seed", "--fruit", "--kills", "--overhead-runs", "--json", "SIGKILL"):
        assert option in out


def test_bench_recording_refuses_no_fruit(capsys):
    assert main(["bench", "recording", "--fruit", "0"]) == 2
    assert "--fruit must be >= 1" in capsys.readouterr().err


def test_sigkill_measurement_reads_the_killed_file_of_a_synthetic_recorder(tmp_path):
    path = tmp_path / "killed.mcap"
    killed_ns = kill_when_ready([sys.executable, "-c", CHILD, str(path)], "ready", 0.7, tmp_path / "child.stderr",
                                timeout_s=60)
    out = measure_killed_file(path, killed_ns, tmp_path, replay=False)
    assert out["complete"] is False
    assert out["messages_read"] > 0 and out["messages_read"] == out["info_message_count"]
    assert math.isfinite(out["loss_s"]) and out["loss_s"] >= 0
    assert out["end"]                                     # a sentence on where the truncated file ends
    assert out["recovered"]["complete"] and out["recovered"]["messages_kept"] == out["messages_read"]


def test_a_child_that_exits_before_it_is_ready_is_reported_not_raised_as_a_traceback(tmp_path):
    with pytest.raises(ChildFailed, match="exited with status 3|no line"):
        kill_when_ready([sys.executable, "-c", "import sys; print('ready', flush=True); sys.exit(3)"], "ready",
                        1.0, tmp_path / "child.stderr", timeout_s=30)
