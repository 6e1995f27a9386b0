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

import vcan_vm_background  # noqa: E402  (a sibling module: the line above puts it on the path)


@pytest.hookimpl(trylast=True)   # after -m and -k have deselected
def pytest_collection_modifyitems(config, items):
    # the vcan VM boots now, beside the rest of the suite (tests/vcan_vm_background.py)
    if not config.option.collectonly:
        vcan_vm_background.start_if_selected(items)


def pytest_unconfigure(config):
    vcan_vm_background.end_session()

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
