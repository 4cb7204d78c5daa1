"""Shape calibration (hmcpso_dist/bodyfit/shape_fit.py) through both runtimes' commands."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from runtime_support import ITERATIONS, SEED, free_port, run_json

from hmcpso_dist.body.shape import BodySpec

pytestmark = pytest.mark.slow

CALIBRATION = ("--calibration-frames", "4")


@pytest.fixture(scope="module")
def capture(synthetic_capture):
    return synthetic_capture.tiny(n_frames=5)


def _track(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hmcpso_dist.cli", "track", *map(str, args)],
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def calibrated(capture, tmp_path_factory):
    out = tmp_path_factory.mktemp("calibrated") / "out"
    done = _track(capture, "--out", out, "--seed", SEED, "--iterations", ITERATIONS, *CALIBRATION)
    assert done.returncode == 0, done.stderr
    return out


def test_track_calibrates_by_default_and_records_it(calibrated):
    info = json.loads((calibrated / "run.json").read_text())
    calibration = info["calibration"]
    assert calibration["evaluations"] > 0 and calibration["wall_s"] > 0
    assert len(calibration["key_frames"]) == 4 and calibration["settings"]["window"] == 4
    # the silhouette cost of the key frames does not rise over the rounds
    assert calibration["cost_per_round"][-1] <= calibration["cost_per_round"][0]
    body = BodySpec.load(calibrated / "body.toml")
    assert info["body"] == body.to_dict()
    average = BodySpec(body.height).model()
    assert not np.array_equal(body.model().part_lengths, average.part_lengths)


def test_master_calibrates_the_same_body_and_gives_the_same_poses(capture, calibrated, procs, tmp_path):
    out = tmp_path / "out"
    master = procs.master(capture, out, "--local", 2, "--bind", "tcp://127.0.0.1:0", "--calibrate", *CALIBRATION)
    assert master.wait(300) == 0, master.text()
    assert (out / "body.toml").read_bytes() == (calibrated / "body.toml").read_bytes()
    assert (out / "poses.csv").read_bytes() == (calibrated / "poses.csv").read_bytes()
    checks = run_json(out)["distributed"]["checks"]
    # the workers did the calibration's work: every candidate and key frame a task, none left to the master
    assert checks["calibration_tasks"] > 0 and checks["calibration_by_master"] == 0, checks
    assert "calibration_reevaluated" not in checks  # its own --local workers: not re-evaluated


def test_a_given_body_is_used_as_it_is_and_round_trips(capture, calibrated, tmp_path):
    out = tmp_path / "again"
    done = _track(capture, "--out", out, "--seed", SEED, "--iterations", ITERATIONS,
                  "--body", calibrated / "body.toml")
    assert done.returncode == 0, done.stderr
    assert (out / "body.toml").read_bytes() == (calibrated / "body.toml").read_bytes()
    info = json.loads((out / "run.json").read_text())
    assert info["calibration"] is None and info["body"] == json.loads((calibrated / "run.json").read_text())["body"]
    # (the poses differ from the calibrated run's: that one starts from the calibration's first pose,
    # this one initialises frame 0 automatically)


def test_a_bad_body_file_is_one_line(capture, tmp_path):
    bad = tmp_path / "BODY.toml"
    bad.write_text("height = 1.7\n[segments.torso]\nlength = 'long'\n")
    done = _track(capture, "--out", tmp_path / "out", "--body", bad)
    assert done.returncode != 0
    assert "Traceback" not in done.stderr and str(bad) in done.stderr
    assert not (tmp_path / "out").exists()


def test_capture_toml_body_table_fixes_what_it_states(capture, tmp_path):
    import shutil

    from hmcpso_dist.body.shape import shape_from_body
    from hmcpso_dist.bodyfit.shape_fit import start_body
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.errors import HmcpsoError

    copy = tmp_path / "cap"
    shutil.copytree(capture, copy)
    settings = copy / "capture.toml"
    original = settings.read_text()
    settings.write_text(original + "\n[body]\nheight = 1.81\n[body.segments.torso]\nlength = 0.47\n"
                        "[body.segments.pelvis]\nhip_width = 0.2\n")
    with Capture.open(copy) as cap:
        body = start_body(cap)
    assert body.height == 1.81 and body.model().hip_width == 0.2
    assert set(shape_from_body(body)[1]) == {"torso_length", "hip_width"}
    settings.write_text(original + "\n[body]\n[body.segments.torso]\nlength = 'long'\n")
    with Capture.open(copy) as cap, pytest.raises(HmcpsoError, match=r"capture\.toml \[body\]"):
        start_body(cap)


def _calibrated_beside(procs, capture, out, mode: str):
    """A master calibrating over an honest ``hmcpso-worker`` and ``tests/calibration_worker.py MODE``
    (``--insecure``: workers it did not start, whose results it checks); its log and the run record."""
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    master = procs.master(capture, out, "--expect-workers", 2, "--bind", endpoint, "--insecure", "--calibrate",
                          *CALIBRATION)
    master.wait_for(r"listening on tcp://")
    procs.worker(endpoint, name="honest")
    failing = procs.test_worker("calibration_worker.py", mode, endpoint, name="failing")
    assert master.wait(300) == 0, master.text()[-3000:]
    return master.text(), run_json(out)["distributed"], failing


@pytest.mark.parametrize("mode, caught", [("die", "lost"), ("better", "fault"), ("pose", "fault"),
                                          ("garbage", "schema")])
def test_a_worker_that_fails_in_the_calibration_leaves_the_body_and_poses_as_they_were(
        capture, calibrated, procs, tmp_path, mode, caught):
    """A worker killed at its third candidate, or lying about its candidates' or key frames' costs, or
    answering with a result of the wrong size: it is lost (a lie as a fault), its tasks are computed
    again, and the body and poses are `hmcpso track`'s, byte for byte. The honest worker's results,
    re-evaluated too, are never taken for lies."""
    out = tmp_path / "out"
    log, record, failing = _calibrated_beside(procs, capture, out, mode)
    assert (out / "body.toml").read_bytes() == (calibrated / "body.toml").read_bytes()
    assert (out / "poses.csv").read_bytes() == (calibrated / "poses.csv").read_bytes()
    assert record["failure_counts"].get(caught, 0) >= 1, record
    assert not any(f.startswith("worker honest") for f in record["failures"]), record["failures"]  # only the other
    assert record["checks"].get("calibration_reevaluated", 0) > 0
    if mode == "die":
        assert "SIGKILL at its third score task" in failing.text()
        assert record["checks"].get("faults", 0) == 0
    if caught == "fault":
        assert record["checks"]["faults"] >= 1
        assert ("candidate cost" if mode == "better" else "pose cost") in log


def test_results_for_tasks_a_worker_was_not_sent_are_dropped_and_change_nothing(capture, calibrated, procs,
                                                                               tmp_path):
    """A worker that answers its tasks and also sends results for tasks it does not owe (false costs
    for another worker's task, or for none): those are dropped as stale, the worker keeps its part, the
    body and poses are `hmcpso track`'s."""
    out = tmp_path / "out"
    _, record, _ = _calibrated_beside(procs, capture, out, "stray")
    assert (out / "body.toml").read_bytes() == (calibrated / "body.toml").read_bytes()
    assert (out / "poses.csv").read_bytes() == (calibrated / "poses.csv").read_bytes()
    assert record["dropped_messages"].get("stale", 0) >= 2, record["dropped_messages"]
    assert record["workers_lost"] == 0 and record["checks"].get("faults", 0) == 0, record
