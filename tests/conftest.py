"""Root test configuration: every test gets seeded generators; nothing reseeds global state.

``demo_session`` is the suite's one full demo run, on the seed of the committed reference session, as
`harvest demo` runs it: the controllers in a child process on the wall clock. (It used to run them in this
process on a clock 4× the wall; a loaded CI machine then starved their servo thread for ~0.16 s, which that
clock made 0.65 s, and the rail aborted on its tracking error before the scan began.) Tests that need a
recorded session read it or the reference files.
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


@pytest.fixture(scope="session")
def demo_session(tmp_path_factory):
    """(summary JSON, session path) of the demo of the reference session's seed, run once: the JSON is
    what `harvest demo --json` prints (DemoReport.summary)."""
    from harvest.app.demo import DemoConfig, run_demo

    path = tmp_path_factory.mktemp("demo") / "demo.mcap"
    report = run_demo(DemoConfig(seed=DEMO_SEED, fruit=DEMO_FRUIT, record=str(path), controllers="process"))
    return report.summary, path
