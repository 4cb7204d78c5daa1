"""Helpers shared by tests/test_batch.py and tests/test_deploy.py (no tests here)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def clean_env(**extra) -> dict:
    """This environment without any HMCPSO_* or scheduler index variable, plus ``extra``."""
    dropped = ("HMCPSO_", "SLURM_", "JOB_COMPLETION_INDEX")
    environ = {k: v for k, v in os.environ.items() if not k.startswith(dropped)}
    environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), environ.get("PYTHONPATH")]))
    environ.update({k: str(v) for k, v in extra.items()})
    return environ


def hmcpso(*args, environ=None, timeout: float = 120) -> subprocess.CompletedProcess:
    """``hmcpso ARGS`` as a real process (the console script's module), from the repository root."""
    return subprocess.run([sys.executable, "-m", "hmcpso_dist.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=REPO, env=environ or clean_env(), timeout=timeout)


def write_broken_capture(folder: Path) -> Path:
    """A folder that looks like a capture (it holds calibration/Calib.toml) but cannot be opened."""
    (folder / "calibration").mkdir(parents=True)
    (folder / "calibration" / "Calib.toml").write_text("[cam_01]\nname = \n", encoding="utf-8")
    return folder
