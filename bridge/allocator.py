"""The C allocator tuned for large messages: freed megabytes kept for reuse instead of given back at once.

A 300k-point cloud is about 6 MB, and receiving one allocates that several times over (the payload copy out
of Zenoh, protobuf's parse, the arrays' checks). glibc serves such blocks by mmap and returns them to the
kernel when they are freed, so every cloud pays its page faults again: measured here, in a Zenoh callback a
cloud's payload copy took 4.9 ms and its decode 11 ms (1.0 and 1.9 ms when the memory is warm), and a
subscriber received 54 clouds/s where raw zenoh-python managed 360. With the thresholds below, the same
run received 162/s (``harvest bench bridge`` reports ours beside raw).

The cost: a process may keep up to ``TRIM_THRESHOLD_BYTES`` of freed memory (plus ``TOP_PAD_BYTES``) instead
of returning it to the system. Only glibc (Linux) is tuned; elsewhere, or with ``HARVEST_MALLOC_TUNING=0``
in the environment, nothing changes.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import threading

log = logging.getLogger(__name__)

#: Blocks below this come from the heap, so they are reused after a free (glibc's default is dynamic, from
#: 128 KiB up to 32 MiB, and only rises after a block of that size was freed).
MMAP_THRESHOLD_BYTES = 128 * 1024 * 1024
#: Free memory at the top of the heap is given back only beyond this.
TRIM_THRESHOLD_BYTES = 256 * 1024 * 1024
#: Extra memory asked for each time the heap grows, so a burst of large messages grows it once.
TOP_PAD_BYTES = 64 * 1024 * 1024
#: mallopt parameter numbers (glibc's malloc.h).
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3

_result: bool | None = None      # what the first call did
_lock = threading.Lock()


def tune_for_large_messages() -> bool:
    """Set the allocator's thresholds once per process (later calls repeat the first one's answer); whether
    glibc took them."""
    global _result
    with _lock:
        if _result is None:
            _result = _tune()
            log.debug("malloc tuned for large messages: %s", _result)
        return _result


def _tune() -> bool:
    if os.environ.get("HARVEST_MALLOC_TUNING", "1") == "0":
        return False
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
    except OSError:
        return False
    if libc is None or not hasattr(libc, "mallopt") or not hasattr(libc, "gnu_get_libc_version"):
        return False                     # not glibc: its allocator has its own policy
    return all(libc.mallopt(param, value) == 1 for param, value in ((_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES),
                                                                    (_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES),
                                                                    (_M_TOP_PAD, TOP_PAD_BYTES)))
