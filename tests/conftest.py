import os
import sys
from pathlib import Path

import pytest
from hypothesis import settings

# CI explores the same examples every run (a failure there reproduces); locally, new ones each time
settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

sys.path.insert(0, str(Path(__file__).parent))

@pytest.fixture(scope="session")
def real_data_dir() -> Path:
    """The real receiver logs licensed apart from the project (the Iridium log, GPL-3.0), not in the
    repository: $SSP_REAL_DATA_DIR (.ci/run points it at the team's copy)."""
    folder = os.environ.get("SSP_REAL_DATA_DIR")
    if not folder:
        pytest.skip("SSP_REAL_DATA_DIR is not set (the Iridium log is GPL-3.0 and not in the repository)")
    if not Path(folder).is_dir():
        pytest.fail(f"SSP_REAL_DATA_DIR={folder} is not a folder")
    return Path(folder)


@pytest.fixture(scope="module")
def session():
    """The CAN tests' pass: iov-outdoor, seed 3 (tests/vcan has its own)."""
    from host_tools.emulator import emulate
    from host_tools.scenarios import scenario

    return emulate(scenario("iov-outdoor"), 3)


@pytest.fixture(scope="module")
def offline(session):
    """The offline solve of ``session``: what the node must reproduce."""
    from firmware_ref.api import SspSolver

    s = SspSolver()
    s.load(session.meas)
    return s.solve()
