"""Messages every room may publish about itself: the session recorder's status (is the session on disk?)."""
from __future__ import annotations

from dataclasses import dataclass

from harvest.core.header import Header, InvalidMessage, check_type

__all__ = ["RecorderStatus", "RECORDER_STATES"]

#: "recording": messages reach the file; "degraded": the file cannot be written (full disk, I/O error,
#: unwritable path) and messages are dropped and counted; "closed": the file is finished.
RECORDER_STATES = ("recording", "degraded", "closed")


@dataclass(frozen=True, slots=True)
class RecorderStatus:
    """What a session recorder is doing: its state and why, its file, and how many messages it wrote,
    dropped (queue full or degraded) and holds queued for the disk."""

    header: Header
    state: str
    reason: str          # "" while recording; else what went wrong (e.g. "[Errno 28] No space left on device")
    path: str
    written: int
    dropped: int
    queued: int

    def __post_init__(self):
        check_type(self, "header", Header)
        for f in ("state", "reason", "path"):
            check_type(self, f, str)
        if self.state not in RECORDER_STATES:
            raise InvalidMessage("RecorderStatus", "state", f"must be one of {RECORDER_STATES}, got {self.state!r}")
        for f in ("written", "dropped", "queued"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise InvalidMessage("RecorderStatus", f, f"must be an integer >= 0, got {v!r}")
