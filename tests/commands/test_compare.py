"""`hmcpso compare`: the triangulation baseline and the tracker on one synthetic capture, as real processes."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from batch_support import hmcpso

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "evidence"))  # the evidence tests' helpers
from evidence_support import write_projected_keypoints

from hmcpso_dist.formats.trc import write_trc

#: Small enough to track in seconds: the numbers are compared with `hmcpso eval`'s, not judged.
TRACKER = ("--iterations", "3", "--particles", "6", "--no-calibrate", "--seed", "2")
CAPTURE = {"n_frames": 3, "n_cameras": 3, "size": (160, 120), "seed": 3, "write_masks": False}
LIMB_AND_HEAD = ["RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist",
                 "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "Head"]


@pytest.fixture(scope="module")
def capture(synthetic_capture, tmp_path_factory) -> Path:
    """A synthetic capture with keypoints projected from its truth, no camera's file for frame 1."""
    path = synthetic_capture(**CAPTURE, copy_to=tmp_path_factory.mktemp("compare") / "capture")
    write_projected_keypoints(path, noise_px=0.5, skip={(c, 1) for c in range(3)})
    return path


def _one_line_error(result, *words):
    assert result.returncode == 2, result.stdout + result.stderr
    lines = [line for line in result.stderr.splitlines() if " INFO " not in line]  # the keypoint reader's log
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert all(word in lines[0] for word in words), lines[0]


@pytest.mark.slow  # a real track
def test_both_folders_are_their_commands_and_the_table_is_evals(capture, tmp_path):
    out = tmp_path / "out"
    compared = hmcpso("compare", capture, "--out", out, *TRACKER)
    assert compared.returncode == 0, compared.stderr
    report = json.loads((out / "comparison.json").read_text())
    assert report["truth_source"] == "capture ground truth" and report["joints"] == LIMB_AND_HEAD

    # Each folder is what its own command writes with the same options.
    alone = tmp_path / "alone"
    assert hmcpso("-q", "triangulate", capture, "--out", alone / "triangulate").returncode == 0
    assert hmcpso("-q", "track", capture, "--out", alone / "track", *TRACKER).returncode == 0
    for name in ("triangulate/joints.trc", "track/joints.trc", "track/poses.csv", "track/body.toml"):
        assert (out / name).read_bytes() == (alone / name).read_bytes(), name

    truth = capture / "gt" / "joints.trc"
    rows = {cells[0]: cells[1:] for cells in (re.split(r"\s{2,}", line.strip()) for line in compared.stdout.splitlines())}
    for column, method in enumerate(("triangulate", "track")):
        evaluated = hmcpso("eval", out / method, "--truth", truth, "--joints", ",".join(LIMB_AND_HEAD), "--json")
        assert evaluated.returncode == 0, evaluated.stderr
        scores = json.loads(evaluated.stdout)
        figures = report["methods"][method]
        assert figures["eval"] == scores
        assert rows["mean +- sd mm"][column] == f"{scores['mean_mm']:.1f} +- {scores['std_mm']:.1f}"
        for joint in LIMB_AND_HEAD:
            assert rows[f"{joint} mm"][column].split()[0] == f"{scores['joints'][joint]['mean_mm']:.1f}", joint
        # Timed from the command's start to its result: at least what the command itself recorded.
        run = json.loads((out / method / "run.json").read_text())
        recorded = run["summary"]["wall_s"] if method == "triangulate" else run["frames_summary"]["wall_s"]["total"]
        assert figures["wall_s"] >= recorded and figures["cpu_s"] > 0
    # No camera has frame 1: the baseline has no answer there, the tracker has one everywhere.
    assert [report["methods"][m]["frames_without_answer"] for m in ("triangulate", "track")] == [1, 0]
    assert rows["RKnee mm"][0].endswith(" (1 missing)") and "missing" not in rows["RKnee mm"][1]
    assert "| frames without an answer | 1 of 3 | 0 of 3 |" in (out / "comparison.md").read_text()
    assert (out / "error_per_frame.png").stat().st_size > 0


def test_a_capture_without_keypoints_is_refused_in_one_line(synthetic_capture, tmp_path):
    result = hmcpso("compare", synthetic_capture(**CAPTURE), "--out", tmp_path / "out", *TRACKER)
    _one_line_error(result, "pose", "hmcpso detect")
    assert not (tmp_path / "out").exists()


def test_a_bad_reference_is_refused_before_any_work(capture, tmp_path):
    out = tmp_path / "out"
    _one_line_error(hmcpso("compare", capture, "--out", out, "--truth", tmp_path / "none.trc"), "none.trc")
    _one_line_error(hmcpso("compare", capture, "--out", out, "--truth", tmp_path), "a folder")
    (tmp_path / "text.trc").write_text("not a TRC\n")
    _one_line_error(hmcpso("compare", capture, "--out", out, "--truth", tmp_path / "text.trc"), "text.trc")
    write_trc(tmp_path / "feet.trc", ["Foot"], np.zeros((3, 1, 3)), 60.0)
    _one_line_error(hmcpso("compare", capture, "--out", out, "--truth", tmp_path / "feet.trc"), "feet.trc", "RShoulder")
    write_trc(tmp_path / "later.trc", ["RShoulder"], np.zeros((3, 1, 3)), 60.0, frame_indices=[50, 51, 52])
    _one_line_error(hmcpso("compare", capture, "--out", out, "--truth", tmp_path / "later.trc"), "later.trc", "0:3")
    assert not out.exists()
