"""Keypoint definition offsets: a detector whose points sit off the body's are measured, carried and scored there."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from batch_support import REPO, clean_env, hmcpso

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "evidence"))  # the evidence tests' helpers
from evidence_support import write_projected_keypoints  # noqa: E402

from hmcpso_dist.body.markers import KEYPOINT_MARKERS, marker_positions
from hmcpso_dist.body.shape import MAX_KEYPOINT_OFFSET_M, BodySpec, random_body
from hmcpso_dist.bodyfit.keypoint_offsets import keypoint_offsets_from_poses
from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.likelihood.keypoint_term import keypoint_anchors, keypoint_points
from hmcpso_dist.motion import make_motion

#: A detector's definitions, in the frame of the joint each point hangs off (m): hips low and inward, as
#: MediaPipe's sit against another detector's on the real capture.
DEFINITIONS = {"LHip": [0.0, -0.02, -0.035], "RHip": [0.0, 0.02, -0.035], "LShoulder": [0.01, 0.0, 0.02]}


@pytest.fixture(scope="module")
def walk():
    body = random_body(np.random.default_rng(3), 1.74)
    poses = make_motion("walk", 30, height=1.74)
    return body, poses


def test_the_offsets_are_measured_where_the_detector_puts_its_points(walk) -> None:
    body, poses = walk
    model = body.model()
    detector = BodySpec(body.height, body.segments, "detector", DEFINITIONS).model()
    points = keypoint_points(detector, *keypoint_anchors(detector), poses)  # what that detector would triangulate
    points[::4, KEYPOINT_MARKERS.index("LHip")] += 0.3  # a quarter of the frames slipped: the median holds
    offsets = keypoint_offsets_from_poses(model, poses, points)
    assert set(offsets) == set(KEYPOINT_MARKERS)
    for name in KEYPOINT_MARKERS:
        expected = DEFINITIONS.get(name, [0.0, 0.0, 0.0])
        assert np.allclose(offsets[name], expected, atol=1e-9), name


def test_a_keypoint_seen_too_rarely_or_too_far_gets_no_offset(walk) -> None:
    body, poses = walk
    model = body.model()
    points = marker_positions(model, poses, "keypoints")
    points[5:, KEYPOINT_MARKERS.index("Nose")] = np.nan  # seen in 5 frames: enough
    points[3:, KEYPOINT_MARKERS.index("LEar")] = np.nan  # seen in 3: not enough
    points[:, KEYPOINT_MARKERS.index("RWrist")] += 2 * MAX_KEYPOINT_OFFSET_M  # another person's, not a definition
    offsets = keypoint_offsets_from_poses(model, poses, points)
    assert "Nose" in offsets and "LEar" not in offsets and "RWrist" not in offsets


def test_the_term_expects_the_detection_at_the_offset_point_and_the_joints_stay(walk) -> None:
    body, poses = walk
    plain = body.model()
    shifted = BodySpec(body.height, body.segments, "detector", DEFINITIONS).model()
    k = KEYPOINT_MARKERS.index("LHip")
    moved = keypoint_points(shifted, *keypoint_anchors(shifted), poses[:3])[:, k]
    kin = plain.forward(poses[:3])
    expected = marker_positions(plain, kin, "keypoints")[:, k] + np.einsum(
        "nij,j->ni", _joint_rotation(kin, "l_hip"), DEFINITIONS["LHip"])
    assert np.allclose(moved, expected, atol=1e-12)
    assert np.array_equal(shifted.forward(poses).joint_positions, plain.forward(poses).joint_positions)
    assert np.array_equal(marker_positions(shifted, poses, "pose2sim"), marker_positions(plain, poses, "pose2sim"))


def _joint_rotation(kin, joint):
    from hmcpso_dist.body.model import JOINT_NAMES

    return kin.joint_rotations[:, JOINT_NAMES.index(joint)]


def test_body_toml_carries_the_offsets_and_a_body_without_them_is_written_as_before(walk, tmp_path) -> None:
    body, _ = walk
    with_offsets = BodySpec(body.height, body.segments, "fitted", DEFINITIONS)
    path = tmp_path / "body.toml"
    path.write_text(with_offsets.to_toml())
    again = BodySpec.load(path)
    assert again.keypoint_offsets == DEFINITIONS
    assert BodySpec.from_model(again.model()).keypoint_offsets == DEFINITIONS  # what travels to the workers
    assert "keypoint_offsets" not in body.to_dict() and "keypoint_offsets" not in body.to_toml()


@pytest.mark.parametrize(("table", "message"), [
    ({"Hip": [0, 0, 0]}, "names 'Hip', not a keypoint"),
    ({"LHip": [0, 0]}, "keypoint_offsets.LHip must be [x, y, z] metres"),
    ({"LHip": [0, "a", 0]}, "keypoint_offsets.LHip must be [x, y, z] metres"),
    ({"LHip": [0, float("nan"), 0]}, "keypoint_offsets.LHip must be [x, y, z] metres"),
    ({"LHip": [0.2, 0, 0]}, "keypoint_offsets.LHip is 0.200 m long"),
    ([1, 2], "keypoint_offsets must be a table"),
])
def test_a_bad_offsets_table_is_one_line_naming_the_file(tmp_path, table, message) -> None:
    from hmcpso_dist._util.toml_writer import toml_text

    path = tmp_path / "BODY.toml"
    text = toml_text({"height": 1.7, "keypoint_offsets": table}) if isinstance(table, dict) else (
        "height = 1.7\nkeypoint_offsets = [1, 2]\n")
    path.write_text(text)
    with pytest.raises(HmcpsoError) as caught:
        BodySpec.load(path)
    assert message in str(caught.value) and str(path) in str(caught.value) and "\n" not in str(caught.value)


@pytest.mark.slow
def test_track_measures_the_offsets_records_them_and_the_master_gets_the_same_body(tmp_path) -> None:
    """`hmcpso track --keypoint-offsets` on a capture whose keypoints are the truth's: offsets of a few
    centimetres at most (the track's own error), in body.toml and run.json, with run.json's record of the
    keypoint files; `hmcpso-master --local` the same body and poses."""
    from hmcpso_dist.synth.writer import make_capture

    capture = make_capture(tmp_path / "cap", n_frames=6, n_cameras=3, size=(240, 180), seed=5, write_masks=False)
    write_projected_keypoints(capture, skip={(1, 4)})  # camera 2 has no file for frame 4: no detection there
    common = ["--frames", "0:6", "--calibration-frames", "6", "--keypoint-offsets", "--iterations", "6",
              "--particles", "12", "--seed", "2"]
    result = hmcpso("-q", "track", capture, "--out", tmp_path / "track", *common)
    assert result.returncode == 0, result.stderr
    body = BodySpec.load(tmp_path / "track" / "body.toml")
    assert body.keypoint_offsets and all(np.linalg.norm(v) < 0.08 for v in body.keypoint_offsets.values())
    run = json.loads((tmp_path / "track" / "run.json").read_text())
    record = run["calibration"]["keypoint_offsets"]
    assert record["frames"] == 6 and record["offsets_m"] == body.keypoint_offsets
    keypoints = run["keypoints"]  # what the run read, and the missing file counted
    assert keypoints["layout"] == "HALPE_26" and keypoints["follow_subject"] is True
    assert list(keypoints["missing_files"].values()) == [0, 1, 0]
    master = subprocess.run(
        [sys.executable, "-m", "master.cli", str(capture), "--out", str(tmp_path / "master"), "--local", "1",
         "--bind", "tcp://127.0.0.1:0", *common],  # any free port: the default may be another run's
        capture_output=True, text=True, timeout=300, cwd=REPO, env=clean_env())
    assert master.returncode == 0, master.stderr
    assert (tmp_path / "master" / "body.toml").read_bytes() == (tmp_path / "track" / "body.toml").read_bytes()
    assert (tmp_path / "master" / "poses.csv").read_bytes() == (tmp_path / "track" / "poses.csv").read_bytes()
    assert record["tracked_by"] == "in-process"
    master_record = json.loads((tmp_path / "master" / "run.json").read_text())["calibration"]["keypoint_offsets"]
    assert master_record["tracked_by"].startswith("distributed")  # the window over the master's worker
