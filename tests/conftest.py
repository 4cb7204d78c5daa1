"""Shared fixtures: the read-only shared data beside the checkout, temporary folders.

The unit tests of the runtime's packages mirror them: tests/master/ and tests/workers/.
Those folders have no ``__init__.py`` on purpose: with one, pytest's default import mode
would put tests/ first on ``sys.path`` and ``import master`` would find tests/master instead
of the package. So every test module's file name is unique across tests/ (pytest refuses
two of the same name), and helpers such as ``runtime_support`` import from anywhere below
tests/ because this file's folder is on ``sys.path``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` beside the checkout; the test is skipped when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data not found at {SHARED_DATA} (lay ../shared beside the checkout)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def balancing_capture(shared_data: Path) -> Path:
    """The real four-camera Pose2Sim balancing capture (read-only)."""
    path = shared_data / "pose2sim_balancing"
    if not path.is_dir():
        pytest.skip(f"real capture not found at {path}")
    return path


@pytest.fixture(scope="session")
def cmu_mocap(shared_data: Path) -> Path:
    """The CMU motion-capture clips (read-only)."""
    path = shared_data / "cmu_mocap"
    if not path.is_dir():
        pytest.skip(f"CMU clips not found at {path}")
    return path
