"""The subject's keypoints of a frame, chosen among everyone detected, and a start pose fitted to them."""

from __future__ import annotations

import numpy as np
import pytest
from evidence_support import write_projected_keypoints

from hmcpso_dist.body.markers import marker_positions
from hmcpso_dist.body.shape import BodySpec
from hmcpso_dist.capture.reader import Capture
from hmcpso_dist.evidence.capture_keypoints import CaptureKeypoints
from hmcpso_dist.evidence.subject_keypoints import (
    SubjectKeypoints,
    open_subject_keypoints,
    start_pose_from_keypoints,
    triangulate_subject,
)
from hmcpso_dist.formats.pose_csv import read_poses_csv


@pytest.fixture(scope="module")
def capture_with_a_distractor(tmp_path_factory):
    from hmcpso_dist.synth.writer import make_capture

    capture = make_capture(tmp_path_factory.mktemp("subject") / "cap", n_frames=4, n_cameras=4, size=(320, 240),
                           seed=5, write_masks=False)
    points = write_projected_keypoints(capture, noise_px=0.3, distractor=True, seed=1,
                                       skip={(c, 3) for c in range(4)})
    return capture, points


def _subject(capture, follow_body=False):
    cap = Capture.open(capture)
    detections = CaptureKeypoints.open(cap.path, [c.name for c in cap.cameras], cap.n_frames)
    return cap, SubjectKeypoints(detections, cap.cameras, follow_body)


def test_the_subject_is_chosen_in_every_camera_and_a_frame_without_files_has_none(capture_with_a_distractor):
    capture, points = capture_with_a_distractor
    cap, subject = _subject(capture)
    for k in range(3):
        keypoints = subject.keypoints_for(k)
        assert keypoints.shape == (4, 23, 3)
        for c, camera in enumerate(cap.cameras):
            uv, _ = camera.project(points[k])
            assert np.abs(keypoints[c, :, :2] - uv).max() < 3.0  # the subject (0.3 px noise), not the other
            assert np.all(keypoints[c, :, 2] == 0.9)
    assert subject.keypoints_for(3) is None
    assert subject.frames_with_keypoints == 3


def test_the_choice_is_the_same_in_any_order(capture_with_a_distractor):
    capture, _ = capture_with_a_distractor
    _, forward = _subject(capture)
    _, backward = _subject(capture)
    ahead = [forward.keypoints_for(k) for k in range(3)]
    behind = [backward.keypoints_for(k) for k in reversed(range(3))][::-1]
    assert all(np.array_equal(a, b) for a, b in zip(ahead, behind))


def test_a_start_pose_from_keypoints_puts_the_true_body_on_the_person(capture_with_a_distractor):
    capture, _ = capture_with_a_distractor
    cap, subject = _subject(capture)
    model = BodySpec.load(capture / "gt" / "body.toml").model("34dof")
    _, _, _, truth = read_poses_csv(capture / "gt" / "poses.csv")
    pose = start_pose_from_keypoints(model, cap.cameras, subject.keypoints_for(0))
    assert pose is not None and pose.shape == (model.n_dof,)
    error = np.linalg.norm(marker_positions(model, pose[None], "joints") - marker_positions(model, truth[:1], "joints"),
                           axis=2)
    assert error.mean() < 0.03
    assert start_pose_from_keypoints(model, cap.cameras, None) is None


def test_too_few_keypoints_give_no_start_pose(capture_with_a_distractor):
    capture, _ = capture_with_a_distractor
    cap, subject = _subject(capture)
    keypoints = subject.keypoints_for(0)
    keypoints[:, 5:, 2] = 0.0  # only 5 keypoints seen
    model = BodySpec(1.7).model()
    assert start_pose_from_keypoints(model, cap.cameras, keypoints) is None


def test_the_subject_triangulates_over_a_window(capture_with_a_distractor):
    capture, points = capture_with_a_distractor
    cap, subject = _subject(capture)
    found = triangulate_subject(subject, range(4))
    assert found.shape == (4, 23, 3)
    assert np.abs(found[:3] - points[:3]).max() < 0.01  # 0.3 px noise; the distractor left out
    assert np.isnan(found[3]).all()  # no file in frame 3
    assert open_subject_keypoints(cap) is not None


def test_after_a_tracked_frame_a_camera_that_saw_only_the_other_person_gives_nothing(capture_with_a_distractor,
                                                                                       tmp_path):
    import json
    import shutil

    capture, points = capture_with_a_distractor
    copy = tmp_path / "cap"
    shutil.copytree(capture, copy)
    only_other = copy / "pose" / "cam01_json" / "cam01_000001.json"
    record = json.loads(only_other.read_text())
    record["people"] = record["people"][:1]  # the distractor, written first: what a one-person detector may give
    only_other.write_text(json.dumps(record))
    _, unfollowing = _subject(copy)
    cap, subject = _subject(copy, follow_body=True)
    model = BodySpec.load(copy / "gt" / "body.toml").model("34dof")
    _, _, _, truth = read_poses_csv(copy / "gt" / "poses.csv")
    ungated = subject.keypoints_for(1)  # no tracked body yet: the other cameras disagree with camera 1's person
    assert np.all(ungated[0, :, 2] == 0)
    for c, camera in enumerate(cap.cameras[1:], start=1):
        uv, _ = camera.project(points[1])
        assert np.abs(ungated[c, :, :2] - uv).max() < 3.0
    unfollowing.observe(0, truth[0], model)
    assert np.array_equal(unfollowing.keypoints_for(1), ungated)  # by default the body is not followed
    subject.observe(0, truth[0], model)
    gated = subject.keypoints_for(1)
    assert subject.frames_gated == 1
    assert np.all(gated[0, :, 2] == 0)  # the other walker is nobody's evidence
    for c, camera in enumerate(cap.cameras[1:], start=1):
        uv, _ = camera.project(points[1])
        assert np.abs(gated[c, :, :2] - uv).max() < 3.0  # the subject, not the other
    subject.observe(2, truth[2], model)  # a pose of another frame than the one before: no gate
    subject.keypoints_for(1)
    assert subject.frames_gated == 1
