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

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip(f"../shared not found beside the project ({SHARED})")
    return SHARED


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
