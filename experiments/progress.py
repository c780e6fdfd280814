"""Progress of a long bench or study on stderr (tqdm), with an estimate of the time left; silent with --json
or when stderr is not a terminal (a log file, CI)."""
from __future__ import annotations

import sys
from typing import Callable

Progress = Callable[[int, int], None]


def eta_progress(what: str, quiet: bool, then: str = "") -> Progress:
    """A ``progress(done, total)`` callback drawing one tqdm bar "``what`` done/total [elapsed<left]".

    ``then`` is shown after the bar (what follows the counted work, e.g. " (then fitting)"). The bar opens
    at the first call (when the total is known) and closes when ``done`` reaches ``total``.
    """
    if quiet or not sys.stderr.isatty():
        return _silent
    from tqdm import tqdm

    state: dict = {}

    def progress(done: int, total: int) -> None:
        bar = state.get("bar")
        if bar is None or bar.total != total:
            if bar is not None:
                bar.close()
            bar = state["bar"] = tqdm(total=total, desc=what, unit="", file=sys.stderr, leave=True,
                                      dynamic_ncols=True, postfix=then.strip() or None)
        bar.update(max(0, done - bar.n))
        if done >= total:
            bar.close()
            state.pop("bar")
    return progress


def _silent(done: int, total: int) -> None:
    """The callback when nothing is drawn."""


def narrate(prefix: str, quiet: bool) -> Callable[[str], None]:
    """A ``say(line)`` callback for a bench's phase lines on stderr, printed above any open bar (tqdm.write);
    silent when ``quiet``."""
    if quiet:
        return lambda line: None
    from tqdm import tqdm

    return lambda line: tqdm.write(f"{prefix}{line}", file=sys.stderr)
