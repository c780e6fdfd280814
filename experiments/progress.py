"""Progress of a long bench or study on stderr, with an estimate of the time left; silent with --json or
when stderr is not a terminal (a log file, CI)."""
from __future__ import annotations

import sys
import time
from typing import Callable


def eta_progress(what: str, quiet: bool, then: str = "") -> Callable[[int, int], None]:
    """A ``progress(done, total)`` callback printing "``what`` done/total, N s left" on one line."""
    silent = quiet or not sys.stderr.isatty()
    start = time.perf_counter()

    def progress(done: int, total: int) -> None:
        if silent or done < 1:
            return
        left = (time.perf_counter() - start) / done * (total - done)
        print(f"\r{what} {done}/{total}, {left:.0f} s left{then}", end="" if done < total else "\n",
              file=sys.stderr, flush=True)
    return progress
