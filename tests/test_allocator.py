"""The allocator tuning for large messages: freed megabytes are reused, not faulted in again per message."""
import os
import platform
import subprocess
import sys

GLIBC = platform.libc_ver()[0] == "glibc"      # the only allocator tuned

# Allocate and free 6 MB blocks on a thread (as a Zenoh callback does), counting the minor page faults.
CHILD = """
import resource, threading
from harvest.bridge.allocator import tune_for_large_messages
tuned = tune_for_large_messages()
def work():
    for k in range(20):
        a = bytes(6 * 1024 * 1024 + k * 4096); b = bytearray(a); del a, b
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
t = threading.Thread(target=work); t.start(); t.join()
print(tuned, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(tuning: str) -> tuple[str, int]:
    env = {**os.environ, "HARVEST_MALLOC_TUNING": tuning}
    out = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, check=True)
    tuned, faults = out.stdout.split()
    return tuned, int(faults)


def test_large_blocks_are_reused_once_tuned():
    tuned, with_tuning = _faults("1")
    off, without = _faults("0")
    assert (tuned, off) == (str(GLIBC), "False")
    if not GLIBC:
        return
    pages = 6 * 1024 * 1024 // 4096
    assert without > 10 * pages            # untuned: every block faulted in again (20 blocks × 2 copies)
    assert with_tuning < 4 * pages         # tuned: the first blocks' pages, then reuse
    assert with_tuning * 5 < without


def test_tuning_happens_once_and_repeats_its_answer():
    from harvest.bridge import allocator

    first = allocator.tune_for_large_messages()
    assert first is GLIBC
    assert allocator.tune_for_large_messages() is first and allocator._result is first
