"""Root test configuration: every test gets seeded generators; nothing reseeds global state.

``demo_session`` is the suite's one full demo run (in-process, on the seed of the committed reference
session, its controllers' servo loops on a clock 8× faster than the wall: the in-process-test mode);
tests that need a recorded session read it or the reference files.
"""
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))

from reference_sessions import DEMO_FRUIT, DEMO_SEED  # noqa: E402


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261214)


DEMO_CLOCK_SPEED = 4.0


@pytest.fixture(scope="session")
def demo_session(tmp_path_factory):
    """(summary JSON, session path) of the demo of the reference session's seed, run once: the JSON is
    what `harvest demo --json` prints (DemoReport.summary)."""
    from harvest.app.demo import DemoConfig, run_demo
    from harvest.control.clock import ScaledClock

    path = tmp_path_factory.mktemp("demo") / "demo.mcap"
    report = run_demo(DemoConfig(seed=DEMO_SEED, fruit=DEMO_FRUIT, record=str(path), controllers="thread"),
                      clock=ScaledClock(DEMO_CLOCK_SPEED))
    return report.summary, path
