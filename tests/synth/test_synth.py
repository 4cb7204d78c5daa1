"""Synthetic captures: the rig, the rendering, the folder on disk and the commands.

A small capture (3 cameras, 320 x 240, 6 frames of the walk) is written once with
``make_capture`` and read back with ``Capture.open``; the tests check it against
the renderer, which is rebuilt from the same arguments with ``build_sequence``.
The full-size, 4-camera path runs through ``hmcpso demo``.
"""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from hmcpso_dist._util.threads import usable_cores
from hmcpso_dist.body.anthropometry import PART_NAMES
from hmcpso_dist.body.layouts import DOF_NAMES_34
from hmcpso_dist.body.model import MARKER_NAMES, BodyModel
from hmcpso_dist.capture.reader import Capture
from hmcpso_dist.formats.pose_csv import read_poses_csv
from hmcpso_dist.formats.trc import read_trc
from hmcpso_dist.synth.check import check_capture
from hmcpso_dist.synth.rig import make_rig
from hmcpso_dist.synth.writer import build_sequence, fit_rig, make_capture
from master.local import auto_split

pytestmark = pytest.mark.slow  # renders and writes real videos: outside the quick loop

ARGS = dict(motion="walk", n_frames=6, seed=3, n_cameras=3, size=(320, 240), fps=60.0, height=1.75)


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "hmcpso_dist.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300)  # a whole demo on a loaded 2-core machine


@pytest.fixture(scope="module")
def capture_dir(synthetic_capture):
    return synthetic_capture(**ARGS)


@pytest.fixture(scope="module")
def sequence():
    seq, _label = build_sequence(**ARGS)
    return seq


@pytest.fixture(scope="module")
def views(sequence):
    return [[sequence.render(k, c) for c in range(len(sequence.cameras))] for k in range(sequence.n_frames)]


def _mask(path):
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    assert image is not None, path
    return image > 127


def test_rig_is_humaneva_like():
    cameras = make_rig(4, (656, 490), seed=0)
    target = np.array([0.0, 0.0, 1.0])
    azimuths = []
    for c in cameras:
        assert c.size == (656, 490)
        centre = c.center
        assert 3.2 <= np.hypot(*(centre[:2] - target[:2])) <= 3.8
        assert 1.6 <= centre[2] <= 2.4
        hfov = np.degrees(2 * np.arctan(0.5 * 656 / c.K[0, 0]))
        assert 50 <= hfov <= 60
        assert abs(c.dist[0]) <= 0.1 and c.dist.shape == (4,)
        # Looking at the target: it projects near the image centre.
        uv, depth = c.project(target)
        assert depth > 3 and np.all(np.abs(uv - (328, 245)) < 60)
        azimuths.append(np.degrees(np.arctan2(*(centre[1::-1] - target[1::-1]))) % 360)
    gaps = np.diff(np.sort(azimuths + [min(azimuths) + 360]))
    assert np.all(gaps > 60), "cameras spread around the subject"
    assert not np.allclose(gaps, gaps[0], atol=1.0), "jittered, not symmetric"
    again = make_rig(4, (656, 490), seed=0)
    other = make_rig(4, (656, 490), seed=1)
    assert all(np.array_equal(a.R, b.R) and np.array_equal(a.K, b.K) for a, b in zip(cameras, again))
    assert not np.allclose(cameras[0].t, other[0].t)


def test_capture_reads_back_as_rendered(capture_dir, sequence, views):
    with Capture.open(capture_dir) as capture:
        assert len(capture.cameras) == 3
        assert capture.n_frames == 6 and capture.fps == 60.0
        assert capture.subject_height == 1.75 and capture.model_name == "34dof"
        synthetic = capture.settings["synthetic"]
        assert synthetic["motion"] == "walk" and synthetic["seed"] == 3
        assert capture.background is not None and len(capture.background) == 3
        # The calibration is the rig the frames were rendered with.
        for read, made in zip(capture.cameras, sequence.cameras):
            assert read.size == made.size == (320, 240)
            np.testing.assert_allclose(read.K, made.K, rtol=0, atol=1e-12)
            np.testing.assert_allclose(read.dist, made.dist, rtol=0, atol=1e-15)
            np.testing.assert_allclose(read.R, made.R, rtol=0, atol=1e-12)
            np.testing.assert_allclose(read.t, made.t, rtol=0, atol=1e-12)
        # Videos decode to exactly the rendered images (the default codec is lossless).
        n = 0
        for k, images in capture.frames():
            for c, image in enumerate(images):
                assert image.shape == (240, 320, 3) and image.dtype == np.uint8
                assert np.array_equal(image, views[k][c].image), f"frame {k} camera {c}"
            n += 1
        assert n == 6
        for c, plate in enumerate(capture.background):
            assert np.array_equal(plate, sequence.background(c))


def test_ground_truth_files(capture_dir, sequence, views):
    trc = read_trc(capture_dir / "gt" / "joints.trc")
    assert trc.marker_names == list(MARKER_NAMES) and trc.fps == 60.0
    np.testing.assert_allclose(trc.positions, sequence.markers, atol=1e-12)
    names, frames, _times, poses = read_poses_csv(capture_dir / "gt" / "poses.csv")
    assert names == list(DOF_NAMES_34) and frames.tolist() == list(range(6))
    np.testing.assert_array_equal(poses, sequence.poses)
    np.testing.assert_allclose(BodyModel(1.75).markers(poses), trc.positions, atol=1e-12)
    for c in range(3):
        for k in range(6):
            person = _mask(capture_dir / "gt" / "masks" / f"cam{c + 1:02d}" / f"{k:06d}.png")
            shadow = _mask(capture_dir / "gt" / "shadows" / f"cam{c + 1:02d}" / f"{k:06d}.png")
            assert np.array_equal(person, views[k][c].person)
            assert np.array_equal(shadow, views[k][c].shadow)
            assert not (person & shadow).any()


def test_markers_fall_inside_the_rendered_person(capture_dir):
    with Capture.open(capture_dir) as capture:
        cameras, trc = capture.cameras, read_trc(capture.truth_trc)
    hits = []
    for c, camera in enumerate(cameras):
        for row, k in enumerate(trc.frame_indices.tolist()):
            person = _mask(capture_dir / "gt" / "masks" / f"cam{c + 1:02d}" / f"{k:06d}.png")
            uv, depth = camera.project(trc.positions[row])
            px = np.rint(uv).astype(int)
            w, h = camera.size
            ok = (depth > 0) & (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
            hit = np.zeros(len(px), bool)
            hit[ok] = person[px[ok, 1], px[ok, 0]]
            hits.append(hit)
    hits = np.array(hits).reshape(len(cameras), -1)  # (camera, frame x marker)
    assert hits.mean() >= 0.98
    assert np.all(hits.mean(axis=1) >= 0.98), "in every view"
    check = check_capture(capture_dir)
    assert check.marker_inside == hits.mean() and check.per_camera_inside == hits.mean(axis=1).tolist()


def test_person_is_shaded_and_coloured_not_a_flat_mask(views):
    for row in views:
        for view in row:
            pixels = view.image[view.person].astype(np.float64)  # (n, 3) BGR
            assert pixels.shape[0] > 300
            grey = pixels.mean(axis=1)
            assert grey.std() > 10, "shading and clothes give a spread of intensities"
            assert np.percentile(grey, 90) - np.percentile(grey, 10) > 25
            # Several colours (shirt, trousers, skin), not one.
            hue = cv2.cvtColor(view.image, cv2.COLOR_BGR2HSV)[..., 0][view.person]
            counts = np.bincount(hue // 15, minlength=12)
            assert (counts > 0.03 * hue.size).sum() >= 2


def test_shadow_darkens_the_floor_keeping_its_colour(sequence, views):
    seen = 0
    for row in views:
        for c, view in enumerate(row):
            shadow = view.shadow
            if shadow.sum() < 20:
                continue
            seen += 1
            plate = sequence.background(c).astype(np.float64)[shadow]
            frame = view.image.astype(np.float64)[shadow]
            ratio = frame.sum(axis=0) / plate.sum(axis=0)  # per channel
            assert np.all(ratio < 0.9), "shadow pixels are darker than the clean plate"
            assert np.all(ratio > 0.4)
            assert np.ptp(ratio) < 0.05, "all channels scale alike: hue and saturation kept"
    assert seen >= 0.8 * sum(len(row) for row in views), "the shadow is visible in most views"


def test_same_seed_same_images_other_seed_different(sequence):
    again, _ = build_sequence(**ARGS)
    other, _ = build_sequence(**{**ARGS, "seed": 4})
    for k, c in ((0, 0), (5, 2)):
        assert np.array_equal(sequence.render(k, c).image, again.render(k, c).image)
        assert np.array_equal(sequence.background(c), again.background(c))
        assert not np.array_equal(sequence.render(k, c).image, other.render(k, c).image)
    # Independent sensor noise: two plates of one camera differ, by about the noise.
    diff = sequence.background(0, 0).astype(float) - sequence.background(0, 1).astype(float)
    assert 0.5 < diff.std() < 10


def test_fit_rig_steps_back_for_a_long_path():
    body = BodyModel(1.75)
    poses = np.repeat(body.neutral_pose()[None], 2, axis=0)
    poses[1, 0] = 3.0  # 3 m along x
    markers = body.markers(poses)
    cameras = fit_rig(markers, 4, (656, 490), seed=0, height=1.75)
    for camera in cameras:
        uv, depth = camera.project(markers.reshape(-1, 3))
        assert np.all(depth > 0) and np.all((uv >= 0) & (uv < (656, 490)))


def test_synth_command_and_overwrite_refusal(tmp_path):
    out = tmp_path / "cap"
    args = ("synth", str(out), "--motion", "walk", "--frames", "3", "--seed", "1", "--cameras", "2",
            "--size", "160x120")
    first = run_cli(*args)
    assert first.returncode == 0, first.stderr
    with Capture.open(out) as capture:
        assert capture.n_frames == 3 and len(capture.cameras) == 2 and capture.cameras[0].size == (160, 120)
    second = run_cli(*args)
    assert second.returncode == 2
    lines = second.stderr.strip().splitlines()
    assert lines[-1].startswith("error: ") and "already exists" in lines[-1] and "--force" in lines[-1]
    assert "Traceback" not in second.stderr
    with Capture.open(out) as capture:
        assert capture.n_frames == 3  # untouched
    third = run_cli(*args[:4], "--frames", "2", *args[6:], "--force")
    assert third.returncode == 0, third.stderr
    with Capture.open(out) as capture:
        assert capture.n_frames == 2


@pytest.mark.parametrize("motion, fault", [("moonwalk", "unknown motion"), ("nope.bvh", "not found"),
                                           ("bad.bvh", "bad.bvh")])
def test_synth_bad_motion_is_one_line_error(tmp_path, motion, fault):
    if motion == "bad.bvh":
        (tmp_path / motion).write_text("HIERARCHY\nROOT Hips\n{ OFFSET 0 0\n")
    arg = str(tmp_path / motion) if motion.endswith(".bvh") else motion
    result = run_cli("synth", str(tmp_path / "cap"), "--motion", arg, "--frames", "2", "--size", "160x120")
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and fault in lines[0]
    assert not (tmp_path / "cap").exists()
    assert not list(tmp_path.glob(".cap*")), "no staging folder left behind"


def test_synth_from_a_bvh_clip(cmu_mocap, tmp_path):
    clip = cmu_mocap / "07_01_walk.bvh"
    if not clip.is_file():
        pytest.skip(f"{clip} not found")
    out = make_capture(tmp_path / "bvh", motion=clip, n_frames=3, seed=0, n_cameras=2, size=(160, 120))
    with Capture.open(out) as capture:
        assert capture.n_frames == 3
        assert capture.settings["synthetic"]["motion"] == str(clip)
    assert check_capture(out).marker_inside >= 0.98


def test_synth_refuses_to_replace_a_folder_that_is_not_a_capture(tmp_path):
    folder = tmp_path / "precious"
    folder.mkdir()
    (folder / "thesis.txt").write_text("do not delete")
    result = run_cli("synth", str(folder), "--frames", "2", "--size", "160x120", "--force")
    assert result.returncode == 2 and "not a capture" in result.stderr
    assert (folder / "thesis.txt").read_text() == "do not delete"


def test_demo_renders_tracks_with_local_workers_and_reports_the_error(tmp_path):
    import socket

    # The master's default port taken (another job, another demo): the demo's own workers need none of it.
    with socket.socket() as taken:
        try:
            taken.bind(("127.0.0.1", 5750))
            taken.listen()
        except OSError:
            pass  # already taken by someone else: the same situation
        result = run_cli("demo", "--out", str(tmp_path / "demo"), "--frames", "3")
    assert result.returncode == 0, result.stderr
    assert "with a local master and workers sized to the cores" in result.stdout
    assert "--local auto" in result.stdout  # the command line it shows, as a user would rerun it
    assert "all joints" in result.stdout and "mean 3D joint error" in result.stdout
    with Capture.open(tmp_path / "demo" / "capture") as capture:
        assert len(capture.cameras) == 4 and capture.cameras[0].size == (656, 490) and capture.n_frames == 3
    check = check_capture(tmp_path / "demo" / "capture")
    assert check.marker_inside >= 0.98
    evaluation = json.loads((tmp_path / "demo" / "result" / "eval.json").read_text())
    assert evaluation["n_frames"] == 3 and evaluation["mean_mm"] < 80.0
    run = json.loads((tmp_path / "demo" / "result" / "run.json").read_text())
    assert run["distributed"]["workers_joined"] == auto_split(3, usable_cores())[0]


def test_demo_refuses_a_worker_count_that_is_not_one(tmp_path):
    result = run_cli("demo", "--out", str(tmp_path / "demo"), "--workers", "0")
    assert result.returncode == 2 and "neither a worker count >= 1 nor auto" in result.stderr
    assert not (tmp_path / "demo").exists()


# --------------------------------------------------------------------------- subjects who are not the average


def _segments_equal(a: BodyModel, b: BodyModel) -> bool:
    return (np.array_equal(a.part_lengths, b.part_lengths) and np.array_equal(a.part_radii, b.part_radii)
            and a.hip_width == b.hip_width and a.shoulder_width == b.shoulder_width)


def test_synth_random_body_is_saved_and_differs_from_the_average(tmp_path):
    from hmcpso_dist.body.shape import BodySpec

    out = tmp_path / "cap"
    run = run_cli("synth", str(out), "--body", "random", "--frames", "2", "--seed", "7", "--cameras", "2",
                  "--size", "160x120")
    assert run.returncode == 0, run.stderr
    body = BodySpec.load(out / "gt" / "body.toml")
    model = body.model()
    average = BodyModel(1.75)
    assert not _segments_equal(model, average)
    # Within adult variation of the average: lengths +-10 %, radii +-20 %.
    ratio = model.part_lengths / average.part_lengths
    assert np.all((ratio > 0.89) & (ratio < 1.11)) and np.ptp(ratio) > 0.02
    radii = np.asarray(model.part_radii) / np.asarray(average.part_radii)
    assert np.all((radii > 0.79) & (radii < 1.21))
    depth, width = radii[PART_NAMES.index("torso"), 0]  # scales of section axes a and b, drawn apart
    assert abs(depth - width) > 1e-6
    # The joints sit elsewhere in the flesh: hips and shoulders move front or back (up to 25 mm).
    assert average.hip_forward == 0.0 and 0 < abs(model.hip_forward) <= 0.025
    assert 0 < abs(model.shoulder_forward) <= 0.025
    # It is the body that was rendered (round trip through BODY.toml), and the tracker is not told.
    seq, _ = build_sequence("walk", 2, 7, 2, (160, 120), body="random")
    assert _segments_equal(seq.body, model)
    assert BodySpec.from_model(BodySpec.load(out / "gt" / "body.toml").model()).to_dict() == \
        BodySpec.from_model(seq.body).to_dict()
    with Capture.open(out) as capture:
        assert capture.subject_height == 1.75 and capture.settings["synthetic"]["body"] == "random"
        assert "body" not in capture.settings


def test_random_bodies_and_outfits_depend_on_the_seed():
    from hmcpso_dist.synth.render import OUTFITS

    a, _ = build_sequence("walk", 1, 11, 1, (160, 120), body="random")
    b, _ = build_sequence("walk", 1, 12, 1, (160, 120), body="random")
    again, _ = build_sequence("walk", 1, 11, 1, (160, 120), body="random")
    assert not _segments_equal(a.body, b.body) and _segments_equal(a.body, again.body)
    assert a.outfit != b.outfit and a.outfit == again.outfit
    assert a.outfit not in OUTFITS and a.outfit.skin != b.outfit.skin
    # The default subject is the average body in one of the fixed outfits: old captures keep their images.
    plain, _ = build_sequence("walk", 1, 11, 1, (160, 120))
    assert _segments_equal(plain.body, BodyModel(1.75)) and plain.outfit in OUTFITS
    assert np.array_equal(plain.poses[:, 3:], build_sequence("walk", 1, 11, 1, (160, 120))[0].poses[:, 3:])


def test_a_wider_torso_gives_a_wider_silhouette():
    from hmcpso_dist.body.shape import BodySpec

    average = BodyModel(1.75)
    wide = BodySpec.from_model(average).to_dict()
    radii = np.asarray(wide["segments"]["torso"]["radii"])
    radii[:, 1] *= 1.3  # section axis b: the width
    wide["segments"]["torso"]["radii"] = radii.tolist()
    spec = BodySpec.from_mapping(wide, "wide torso")
    plain, _ = build_sequence("balance", 1, 3, 3, (320, 240), body=BodySpec.from_model(average))
    broad, _ = build_sequence("balance", 1, 3, 3, (320, 240), body=spec)
    assert np.allclose(plain.poses, broad.poses)  # same pose: only the torso differs
    grown = 0
    for c in range(3):
        a, b = plain.render(0, c).person, broad.render(0, c).person
        assert (a & ~b).sum() <= 2  # the wide torso covers the average one
        grown += b.sum() > a.sum() + 50  # (a camera that sees the subject side-on sees the depth only)
    assert grown >= 2
    # Seen from the front or back the silhouette is wider at the chest.
    chest = plain.markers[0, [MARKER_NAMES.index("LShoulder"), MARKER_NAMES.index("RShoulder")]].mean(axis=0)
    widths = []
    for c, camera in enumerate(plain.cameras):
        uv, _ = camera.project((chest - [0, 0, 0.15])[None])
        row = int(round(uv[0, 1]))
        widths.append((plain.render(0, c).person[row].sum(), broad.render(0, c).person[row].sum()))
    assert max(b - a for a, b in widths) >= 3, widths


def test_synth_body_from_a_file_and_a_bad_file(tmp_path):
    from hmcpso_dist.body.shape import BodySpec, random_body

    spec = random_body(np.random.default_rng(5), 1.62)
    file = tmp_path / "subject.toml"
    file.write_text(spec.to_toml("a test subject"))
    out = tmp_path / "cap"
    run = run_cli("synth", str(out), "--body", str(file), "--frames", "2", "--cameras", "2", "--size", "160x120")
    assert run.returncode == 0, run.stderr
    assert _segments_equal(BodySpec.load(out / "gt" / "body.toml").model(), spec.model())
    with Capture.open(out) as capture:
        assert capture.subject_height == pytest.approx(1.62)
    bad = tmp_path / "bad.toml"
    bad.write_text("height = 1.7\n[segments.torso]\nlength = -1\n")
    run = run_cli("synth", str(tmp_path / "cap2"), "--body", str(bad), "--frames", "2", "--size", "160x120")
    assert run.returncode == 2 and "Traceback" not in run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "bad.toml" in lines[0]
    assert not (tmp_path / "cap2").exists()
