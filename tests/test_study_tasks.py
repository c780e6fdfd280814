"""The studies' task runner (serial, local processes, a real Dask cluster), recorded rows for ``--from``,
progress and plots."""
from __future__ import annotations

import json

import pytest

from harvest.app.cli import main
from harvest.experiments.recorded_rows import RecordedRowError, load_recorded_rows
from harvest.experiments.study_granularity import GranularityTask, plan_granularity
from harvest.experiments.tasks import Runner, TaskRunnerError

REFERENCE = "recordings/reference/demo-seed2-fruit2.mcap"
# A generous wall-clock cap: the planners' sample budget decides, so outcomes are reproducible.
TASKS = [GranularityTask(seed=3, runs=1, granularity=g, timeout_s=60.0) for g in (2, 5, 1)]
DETERMINISTIC = ("succeeded", "path_length", "collision_checks", "wall_cap_hits")


def _kept(results):
    return [{k: r[k] for k in ("granularity",) + DETERMINISTIC} for r in results]


@pytest.fixture(scope="module")
def serial():
    seen = []
    out = Runner().map(plan_granularity, TASKS, lambda done, total: seen.append((done, total)))
    assert seen == [(1, 3), (2, 3), (3, 3)]
    return out


def test_processes_give_the_serial_results_in_task_order(serial):
    seen = []
    parallel = Runner(workers=2).map(plan_granularity, TASKS, lambda done, total: seen.append(done))
    assert [r["granularity"] for r in parallel] == [2, 5, 1]
    assert _kept(parallel) == _kept(serial)
    assert sorted(seen) == [1, 2, 3]
    assert all(r["wall_cap_hits"] == 0 for r in serial)        # the budget decided, not the clock


def test_a_local_dask_cluster_gives_the_serial_results(serial):
    import distributed
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        seen = []
        on_dask = Runner(dask=cluster.scheduler_address).map(plan_granularity, TASKS,
                                                             lambda done, total: seen.append(done))
    assert _kept(on_dask) == _kept(serial)
    assert sorted(seen) == [1, 2, 3]


def test_runner_errors_are_typed():
    with pytest.raises(TaskRunnerError, match="--workers"):
        Runner(workers=0)
    with pytest.raises(TaskRunnerError, match="no Dask scheduler"):
        Runner(dask="tcp://127.0.0.1:1", connect_timeout_s=1.0).map(plan_granularity, TASKS[:1])


def test_study_cli_workers_and_plot(tmp_path, capsys):
    args = ["study", "granularity", "--json", "--runs", "1", "--min", "2", "--max", "3", "--timeout", "60", "--seed", "3"]
    assert main(args) == 0
    one = json.loads(capsys.readouterr().out)
    assert main(args + ["--workers", "2", "--plot", str(tmp_path)]) == 0
    two = json.loads(capsys.readouterr().out)
    for g in ("2", "3"):
        assert {k: one["granularity"][g][k] for k in DETERMINISTIC} == {k: two["granularity"][g][k] for k in DETERMINISTIC}
    assert (tmp_path / "granularity_time.png").stat().st_size > 1000
    assert (tmp_path / "granularity_time.svg").read_text().lstrip().startswith("<?xml")
    with pytest.raises(SystemExit):
        main(["study", "granularity", "--workers", "-1"])
    assert "--workers" in capsys.readouterr().err
    assert main(["study", "granularity", "--runs", "0"]) == 2


def test_recorded_rows_refit_every_scanned_fruit():
    from harvest.mapping.types import ObstacleMap
    from harvest.recordings.reader import read_messages

    row, = load_recorded_rows([REFERENCE])
    maps = [m for _, _, m in read_messages(REFERENCE) if isinstance(m, ObstacleMap)]
    # The session's first map holds every fruit the scan saw; its last one has the picked fruit removed.
    assert len(maps[-1].fruit) < len(maps[0].fruit) == len(row.fruit) >= 1
    assert row.clouds > 0 and not row.segmented and row.source == REFERENCE
    for a, b in zip(sorted(row.fruit, key=lambda f: f.centre[0]), sorted(maps[0].fruit, key=lambda f: f.centre[0])):
        assert a.side == b.side and abs(a.centre - b.centre).max() < 1e-9


def test_recorded_rows_refuse_what_they_cannot_use(tmp_path):
    with pytest.raises(RecordedRowError, match="no such file"):
        load_recorded_rows([tmp_path / "missing.mcap"])
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordedRowError, match="bad.mcap"):
        load_recorded_rows([bad])
    with pytest.raises(RecordedRowError, match="no recording"):
        load_recorded_rows([])


def test_progress_is_silent_off_a_terminal(capsys):
    from harvest.experiments.progress import eta_progress

    bar = eta_progress("things", quiet=False)      # pytest's stderr is not a terminal
    for i in range(1, 4):
        bar(i, 3)
    assert capsys.readouterr().err == ""
