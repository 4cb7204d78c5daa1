"""`hmcpso bench run` (hmcpso_dist/bench/run.py): whole runs of the real commands, side by side."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # real trackers, a master and its workers


def _bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hmcpso_dist.cli", "bench", "run", *args],
                          capture_output=True, text=True, check=False, timeout=600)


def test_both_trackers_are_timed_whole_and_split_and_write_the_same_poses(tiny_capture):
    done = _bench(str(tiny_capture), "--json", "--no-detect", "--no-calibrate", "--iterations", "4", "--local", "1")
    assert done.returncode == 0, done.stderr
    figures = json.loads(done.stdout)
    assert figures["poses_identical"] == 1 and figures["rounds"] == 1
    for side in ("track", "master"):
        whole = figures[f"whole_run_s_{side}"]
        assert whole > 0 and figures[f"cpu_s_{side}"] > 0
        assert figures[f"calibration_s_{side}"] == 0.0  # --no-calibrate reached both
        assert 0 < figures[f"frames_s_{side}"] < whole
        parts = figures[f"calibration_s_{side}"] + figures[f"frames_s_{side}"] + figures[f"rest_s_{side}"]
        assert parts == pytest.approx(whole)
    assert figures["master_speedup"] == pytest.approx(figures["whole_run_s_track"] / figures["whole_run_s_master"])
    assert "detect_s" not in figures


def test_a_failing_command_is_one_line_naming_it(tiny_capture):
    done = _bench(str(tiny_capture), "--no-detect", "--frames", "0:99")
    assert done.returncode != 0 and "Traceback" not in done.stderr
    assert done.stderr.strip().count("\n") == 0 and "track exited with status" in done.stderr


def test_detect_without_the_detector_says_how_to_install_it(tiny_capture):
    try:
        import mediapipe  # noqa: F401
    except ImportError:
        done = _bench(str(tiny_capture), "--detect")
        assert done.returncode != 0 and "pip install" in done.stderr and "Traceback" not in done.stderr
    else:
        pytest.skip("the detector is installed here: --detect runs it")
