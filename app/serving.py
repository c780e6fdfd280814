"""How a long-running command waits: until SIGINT or SIGTERM, with the previous handlers put back after.

``until_signalled(args)`` also marks ``args.closed_for_exit`` when its block ends without an exception, that
is once everything the block served is closed, so ``cli.main`` may end the process at once (``cli.exit_now``).
"""
from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator

#: What stops a serving command: Ctrl-C, and a supervisor's stop (systemd, docker, a test's terminate).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def until_signalled(args=None) -> Iterator[threading.Event]:
    """An event set by the first stop signal, for the length of the block (main thread only)."""
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in STOP_SIGNALS}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if args is not None:
        args.closed_for_exit = True
