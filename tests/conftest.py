"""Root test configuration: every test gets seeded generators; nothing reseeds global state.

``demo_session`` is the suite's one full `harvest demo` run (in-process, on the seed of the committed
reference session); tests that need a recorded session read it or the reference files.
"""
import contextlib
import io
import json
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
    """(summary JSON, session path) of `harvest demo --seed 2 --fruit 2 --json` run once, as the CLI runs it."""
    from harvest.app.cli import main

    path = tmp_path_factory.mktemp("demo") / "demo.mcap"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(["demo", "--json", "--seed", str(DEMO_SEED), "--fruit", str(DEMO_FRUIT), "--record", str(path)])
    assert code == 0
    return json.loads(out.getvalue()), path
