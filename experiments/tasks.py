"""A study's independent tasks run serially, in local processes (``--workers N``) or on a Dask cluster
(``--dask ADDRESS``), with the same results in the same order on each.

A task is ``fn(task)`` with ``fn`` a module-level function and ``task`` picklable; every random choice
inside it must come from a seed carried in ``task`` (never from shared state), which is what makes the
parallel result identical to the serial one. Progress is reported as tasks finish, in any order.
"""
from __future__ import annotations

import argparse
import os
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from harvest.experiments.progress import Progress


class TaskRunnerError(RuntimeError):
    """The runner cannot start: bad ``--workers``, Dask not installed, or no scheduler at the address."""


@dataclass(frozen=True)
class Runner:
    """Where tasks run: ``workers`` local processes (1: in this process) or the Dask scheduler at ``dask``."""

    workers: int = 1
    dask: str | None = None
    connect_timeout_s: float = 10.0      # how long to wait for the Dask scheduler to answer

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise TaskRunnerError(f"--workers must be >= 1, got {self.workers}")

    def describe(self) -> str:
        if self.dask:
            return f"dask {self.dask}"
        return "serial" if self.workers == 1 else f"{self.workers} processes"

    def map(self, fn: Callable[[Any], Any], tasks: Sequence, progress: Progress | None = None) -> list:
        """``[fn(t) for t in tasks]``, run where this runner says; ``progress(done, total)`` after each."""
        tasks = list(tasks)
        report = progress or (lambda done, total: None)
        if self.dask:
            return _map_dask(self.dask, fn, tasks, report, self.connect_timeout_s)
        if self.workers == 1 or len(tasks) <= 1:
            out = []
            for t in tasks:
                out.append(fn(t))
                report(len(out), len(tasks))
            return out
        return _map_processes(min(self.workers, len(tasks)), fn, tasks, report)


def _map_processes(workers: int, fn, tasks: list, report: Progress) -> list:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn, not fork: the parent may hold threads (onnxruntime, Open3D, Zenoh) that fork would copy mid-state.
    ctx = multiprocessing.get_context("spawn")
    out: list = [None] * len(tasks)
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
        for done, fut in enumerate(as_completed(futures), start=1):
            out[futures[fut]] = fut.result()
            report(done, len(tasks))
    return out


def _map_dask(address: str, fn, tasks: list, report: Progress, timeout_s: float) -> list:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise TaskRunnerError("--dask needs dask.distributed: pip install 'harvest-stack[dask]'") from None
    try:
        client = Client(address, timeout=timeout_s)
    except (OSError, TimeoutError) as exc:
        raise TaskRunnerError(f"--dask {address}: no Dask scheduler answered ({exc})") from None
    try:
        futures = client.map(fn, tasks, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        out: list = [None] * len(tasks)
        for done, fut in enumerate(as_completed(futures), start=1):
            try:
                out[index[fut.key]] = fut.result()
            except ImportError as exc:   # a worker without harvest-stack (or another version of it)
                raise TaskRunnerError(f"--dask {address}: a worker cannot run the study's tasks ({exc}); install "
                                      f"the same harvest-stack on every worker") from None
            report(done, len(tasks))
        return out
    finally:
        client.close()


def add_runner_arguments(parser: argparse.ArgumentParser) -> None:
    """``--workers N`` and ``--dask ADDRESS`` on a study or bench."""
    parser.add_argument("--workers", type=_workers, default=1, metavar="N",
                        help="run the independent tasks in N local processes (default 1: serially; 0: one per "
                             "core); results are identical to serial, each task seeded on its own")
    parser.add_argument("--dask", metavar="ADDRESS", default=None,
                        help="run the tasks on the Dask cluster whose scheduler is at ADDRESS (tcp://host:8786; "
                             "needs the 'dask' extra; every worker needs harvest-stack installed)")


def runner_from_args(args: argparse.Namespace) -> Runner:
    """The runner ``--workers``/``--dask`` ask for."""
    return Runner(workers=getattr(args, "workers", 1) or 1, dask=getattr(args, "dask", None))


def _workers(text: str) -> int:
    """A worker count >= 0; 0 means one per core."""
    from harvest.experiments.arguments import non_negative_int

    return non_negative_int(text) or (os.cpu_count() or 1)
