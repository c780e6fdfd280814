"""The committed reference sessions: small and documented, replayable, and reproduced stage by stage by a
fresh run of the command that made them (recordings/reference/README.md says how to refresh them)."""
import json

from harvest.app.cli import main
from harvest.recordings.reader import session_metadata

from reference_sessions import DEMO_FRUIT, DEMO_REFERENCE, DEMO_SEED, REFERENCE_DIR, first_difference

MAX_BYTES = 5 * 1024 * 1024


def test_reference_sessions_are_small_and_documented():
    readme = (REFERENCE_DIR / "README.md").read_text()
    files = sorted(REFERENCE_DIR.glob("*.mcap"))
    assert DEMO_REFERENCE in files
    for f in files:
        assert f.stat().st_size <= MAX_BYTES, f"{f.name}: {f.stat().st_size} bytes"
        assert f.name in readme, f"{f.name} is not in the README"
    meta = session_metadata(DEMO_REFERENCE)
    assert meta["seed"] == str(DEMO_SEED) and f"--fruit {DEMO_FRUIT}" in meta["command_line"]
    assert meta["harvest_version"]


def test_a_fresh_demo_reproduces_the_reference_stage_by_stage(demo_session):
    """Same seed, same map, goals, plans and trajectories as the committed session, field by field."""
    _, path = demo_session
    diff = first_difference(DEMO_REFERENCE, path)
    assert diff is None, (f"{diff}\nIf this change of a stage's output is intended, refresh the reference "
                          f"(recordings/reference/README.md).")


def test_replay_re_runs_every_stage_of_the_reference_identically(capsys):
    """The regression harness: every stage re-run on the reference's recorded inputs gives its recorded
    outputs exactly (stamps and planning times aside); a change to any stage shows here as a difference."""
    assert main(["replay", "--json", "--stage", "all", str(DEMO_REFERENCE)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["seed"] == DEMO_SEED and report["config"] == "the session's harvest.config record"
    expected = {"perception": 4, "mapping": 3, "goal": DEMO_FRUIT, "plan": DEMO_FRUIT}   # 2 stops × 2 cameras
    for stage, n in expected.items():
        assert report[stage]["messages"] == report[stage]["identical"] == n, (stage, report[stage])
    assert report["control"]["identical"] == report["control"]["messages"] >= 2 * DEMO_FRUIT
    assert report["different"] == 0
    assert report["messages"] == sum(c["count"] for c in report["channels"].values()) + \
        sum(c["count"] for c in report["view_channels"].values())
    assert report["view_channels"] and all(t.endswith("/foxglove") for t in report["view_channels"])
