"""Publish a session recorder's status on ``harvest/<robot>/recordings/status``: when it changes, and once a
second while degraded, so an operator (and every other recorder) sees a session that is not reaching disk."""
from __future__ import annotations

import logging
import threading
import time
from typing import Any, Protocol

from harvest.bridge import keys
from harvest.core.header import Header
from harvest.core.types import RecorderStatus

__all__ = ["RecorderStatusPublisher", "status_message", "DEGRADED_PERIOD_S"]

log = logging.getLogger(__name__)

#: While degraded the status repeats at this period (a viewer that joins late still sees it).
DEGRADED_PERIOD_S = 1.0
#: How often the status is looked at for changes (state, reason, drops) besides the recorder's own reports.
CHECK_PERIOD_S = DEGRADED_PERIOD_S


class _Recorder(Protocol):
    def status(self) -> Any: ...
    def add_status_listener(self, callback: Any) -> None: ...


def status_message(status: Any, frame_id: str = "recorder") -> RecorderStatus:
    """The bus message of a recorder's ``status()`` (``recordings.recorder.RecordingStatus``)."""
    return RecorderStatus(Header(time.time_ns(), frame_id), status.state, status.reason, status.path,
                          status.written, status.dropped, status.queued)


class RecorderStatusPublisher:
    """``RecorderStatusPublisher(bus, robot, recorder)``: a thread publishing ``recorder``'s status on ``bus``.

    Publishes at start, on every change of state, reason or drop count (looked at each second, and at once
    when the recorder reports a state change), and each second while degraded. ``close()`` publishes the
    final status and stops; a publish that fails (the bus closing) is logged, never raised.
    """

    def __init__(self, bus: Any, robot: str, recorder: _Recorder):
        self._bus = bus
        self._key = keys.recorder_status(robot)
        self._recorder = recorder
        self._changed = threading.Event()
        self._stop = threading.Event()
        self._last: tuple | None = None
        recorder.add_status_listener(lambda _status: self._changed.set())
        self._thread = threading.Thread(target=self._run, name="recorder-status", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.publish_if_due()
            self._changed.wait(CHECK_PERIOD_S)
            self._changed.clear()

    def publish_if_due(self, force: bool = False) -> bool:
        """Publish if the status changed, or is degraded and a period old (or ``force``); whether it did."""
        status = self._recorder.status()
        signature = (status.state, status.reason, status.dropped)
        # the loop looks every CHECK_PERIOD_S (= DEGRADED_PERIOD_S), so "degraded" alone means "a period on"
        if not (force or signature != self._last or status.state == "degraded"):
            return False
        try:
            self._bus.publish(self._key, status_message(status))
        except Exception as exc:   # the bus is closing, or the session is gone: the status is best effort
            log.debug("recorder status not published: %s", exc)
            return False
        self._last = signature
        return True

    def close(self) -> None:
        """Publish the final status (if the bus is still open) and stop the thread. Idempotent."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._changed.set()
        self._thread.join(timeout=5.0)
        self.publish_if_due(force=True)

    def __enter__(self) -> "RecorderStatusPublisher":
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()
