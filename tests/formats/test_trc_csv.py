"""_util.atomic_files, formats.trc and formats.pose_csv: atomic writes, TRC (ours and Pose2Sim's), pose CSV round trips."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from hmcpso_dist._util.atomic_files import atomic_write_bytes, atomic_write_text, write_atomically
from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.formats.pose_csv import read_poses_csv, write_poses_csv
from hmcpso_dist.formats.trc import read_trc, write_trc

MARKERS = ["Pelvis", "Thorax", "Head", "RWrist"]


def _awkward_floats(rng: np.random.Generator, shape) -> np.ndarray:
    # Values whose decimal text is long: a lossy format would change their bits.
    return rng.normal(size=shape) * np.array(1 / 3) + rng.normal(size=shape) * 1e-9


# --------------------------------------------------------------------- atomic writes


def test_atomic_write_replaces_and_leaves_no_temp(tmp_path: Path) -> None:
    target = tmp_path / "a.txt"
    atomic_write_text(target, "first\n")
    atomic_write_text(target, "second\nline\n")
    assert target.read_bytes() == b"second\nline\n"
    atomic_write_bytes(target, b"\x00\x01")
    assert target.read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
    # Permissions follow the umask, not mkstemp's 0600.
    mask = os.umask(0)
    os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~mask


def test_atomic_write_failure_keeps_old_file_and_removes_temp(tmp_path: Path) -> None:
    target = tmp_path / "b.txt"
    atomic_write_text(target, "old")

    # A payload that is not bytes-like fails inside the write, after the temp exists.
    with pytest.raises(TypeError):
        atomic_write_bytes(target, object())  # type: ignore[arg-type]
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.txt"]


def test_atomic_write_into_missing_folder_is_one_line_error(tmp_path: Path) -> None:
    target = tmp_path / "nope" / "c.txt"
    with pytest.raises(HmcpsoError) as info:
        atomic_write_text(target, "x")
    assert str(target) in str(info.value) and "\n" not in str(info.value)


def test_write_atomically_takes_a_str_path_and_fails_in_one_line(tmp_path: Path) -> None:
    target = str(tmp_path / "d.json")
    write_atomically(target, b"first")
    write_atomically(target, b"second")
    assert Path(target).read_bytes() == b"second"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.json"]
    missing = str(tmp_path / "nope" / "e.json")
    with pytest.raises(HmcpsoError) as info:
        write_atomically(missing, b"x")
    assert missing in str(info.value) and "\n" not in str(info.value)


# --------------------------------------------------------------------- TRC


def test_trc_round_trip_ours(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    positions = _awkward_floats(rng, (7, len(MARKERS), 3))
    positions[2, 1, :] = np.nan  # a missing marker
    positions[4, 3, 2] = np.nan  # one missing coordinate
    indices = np.arange(10, 17)
    path = write_trc(tmp_path / "joints.trc", MARKERS, positions, 60.0, frame_indices=indices)
    data = read_trc(path)
    assert data.marker_names == MARKERS
    assert data.fps == 60.0
    # Pose2Sim 0.10: Frame# is the frame index, Time = index / rate.
    np.testing.assert_array_equal(data.frame_numbers, indices)
    np.testing.assert_array_equal(data.frame_indices, indices)
    np.testing.assert_array_equal(data.times, indices / 60.0)
    assert data.frame_base == 0
    # Bit-exact, NaN where missing (assert_array_equal treats NaN == NaN).
    np.testing.assert_array_equal(data.positions, positions)
    assert np.isnan(data.positions[2, 1]).all() and np.isnan(data.positions[4, 3, 2])


def test_trc_header_matches_pose2sim_layout(tmp_path: Path, balancing_capture: Path) -> None:
    theirs = (balancing_capture / "reference" / "keypoints_butterworth.trc").read_text().splitlines()
    names = read_trc(balancing_capture / "reference" / "keypoints_butterworth.trc").marker_names
    positions = np.zeros((100, len(names), 3))
    path = write_trc(tmp_path / "S00_P00_T01_BalancingTrial_0-100.trc", names, positions, 60)
    ours = path.read_text().splitlines()
    # The header lines are Pose2Sim's byte for byte, but for the tab after the last
    # name on line 4 and after Z21 on line 5 that Pose2Sim 0.10 writes and 0.8 did not
    # (its trc_plot reads names as columns[2::3][:-1]); data starts on line 6.
    assert ours[:3] == theirs[:3]
    assert ours[3] == theirs[3] + "\t" and ours[4] == theirs[4] + "\t"
    assert ours[5].split("\t")[:2] == ["0", "0.0"]
    assert len(ours) == 5 + 100
    old = write_trc(tmp_path / "old.trc", names, positions, 60, style="pose2sim-0.8").read_text().splitlines()
    assert old[1:3] == theirs[1:3] and old[5].split("\t")[:2] == ["1", repr(1 / 60)]
    assert old[5].split("\t")[0] == theirs[5].split("\t")[0]


def _trc_plot_names(path: Path) -> list[str]:
    # Pose2Sim 0.10's trc_plot: pd.read_csv(path, sep="\t", skiprows=3, nrows=0).columns[2::3][:-1],
    # i.e. every third cell of line 4 from the third on, less the last.
    return [c for c in path.read_text().splitlines()[3].split("\t")[2::3][:-1]]


def test_trc_styles_number_frames_as_each_pose2sim_did_and_every_marker_reaches_trc_plot(tmp_path: Path) -> None:
    positions = np.arange(4 * 2 * 3, dtype=float).reshape(4, 2, 3)
    indices = [5, 6, 7, 8]
    new = write_trc(tmp_path / "new.trc", ["Nose", "LAnkle"], positions, 50.0, indices)
    old = write_trc(tmp_path / "old.trc", ["Nose", "LAnkle"], positions, 50.0, indices, style="pose2sim-0.8")
    rows = lambda p: [line.split("\t")[:2] for line in p.read_text().splitlines()[5:]]  # noqa: E731
    assert rows(new) == [[str(k), repr(k / 50.0)] for k in indices]
    assert rows(old) == [[str(k + 1), repr((k + 1) / 50.0)] for k in indices]
    for path in (new, old):
        assert _trc_plot_names(path) == ["Nose", "LAnkle"]
        assert path.read_text().splitlines()[2].split("\t")[6] == "5"  # OrigDataStartFrame
        np.testing.assert_array_equal(read_trc(path).frame_indices, indices)
        np.testing.assert_array_equal(read_trc(path).positions, positions)
    with pytest.raises(ValueError, match="style"):
        write_trc(tmp_path / "x.trc", ["A"], np.zeros((1, 1, 3)), 50.0, style="vicon")


def test_older_hmcpso_trc_files_still_read_with_their_frame_indices(tmp_path: Path) -> None:
    # hmcpso before 0.2 wrote Frame# = index + 1, Time = index / rate, OrigDataStartFrame = first index.
    lines = ["PathFileType\t4\t(X/Y/Z)\tjoints.trc",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             "60\t60\t2\t1\tm\t60\t3\t2", "Frame#\tTime\tHead\t\t", "\t\tX1\tY1\tZ1",
             "4\t0.05\t1.0\t2.0\t3.0", "5\t0.06666666666666667\t1.0\t2.0\t3.5"]
    (tmp_path / "old.trc").write_text("\n".join(lines) + "\n")
    data = read_trc(tmp_path / "old.trc")
    assert data.frame_base == 1
    np.testing.assert_array_equal(data.frame_indices, [3, 4])
    np.testing.assert_array_equal(data.positions[1, 0], [3.5, 1.0, 2.0])


def test_trc_axis_convention_and_frame_numbers(tmp_path: Path) -> None:
    # World (x, y, z) = (Z, X, Y) of the TRC row, so the row is (y, z, x).
    world = np.array([[[1.0, 2.0, 3.0]]])
    path = write_trc(tmp_path / "one.trc", ["Head"], world, 50.0)
    row = path.read_text().splitlines()[5].split("\t")
    assert row == ["0", "0.0", "2.0", "3.0", "1.0"]
    # Missing values are empty cells.
    write_trc(tmp_path / "gap.trc", ["Head"], np.full((1, 1, 3), np.nan), 50.0)
    assert (tmp_path / "gap.trc").read_text().splitlines()[5] == "0\t0.0\t\t\t"


def test_read_pose2sim_reference_trc(balancing_capture: Path) -> None:
    data = read_trc(balancing_capture / "reference" / "keypoints_butterworth.trc")
    assert len(data.marker_names) == 21 and data.marker_names[0] == "RHip"
    assert data.marker_names[-1] == "LWrist"
    assert data.positions.shape == (100, 21, 3)
    assert data.fps == 60.0
    np.testing.assert_array_equal(data.frame_numbers, np.arange(1, 101))
    assert not np.isnan(data.positions).any()
    z = data.positions[..., 2]
    name = data.marker_names.index
    # Z up, metres: the standing (left) ankle stays near the floor, the head is high,
    # the hips at about half the subject's 1.72 m.
    assert z[:, name("LAnkle")].max() < 0.3
    assert np.median(z[:, name("RAnkle")]) < 0.3
    assert z[:, name("Head")].min() > 1.4
    assert 0.8 < np.median(z[:, name("RHip")]) < 1.1
    assert (z[:, name("Head")] > z[:, name("Neck")]).all()
    assert (z[:, name("Neck")] > z[:, name("LHip")]).all()
    # The person stands within a few metres of the world origin.
    assert np.abs(data.positions).max() < 3.0
    raw = read_trc(balancing_capture / "reference" / "keypoints_raw.trc")
    assert raw.marker_names == data.marker_names and raw.positions.shape == (100, 21, 3)


def test_pose2sim_trc_rewritten_by_us_reads_back_the_same(tmp_path: Path, balancing_capture: Path) -> None:
    theirs = read_trc(balancing_capture / "reference" / "keypoints_butterworth.trc")
    path = write_trc(tmp_path / "copy.trc", theirs.marker_names, theirs.positions, theirs.fps,
                     frame_indices=theirs.frame_indices)
    ours = read_trc(path)
    assert ours.marker_names == theirs.marker_names
    np.testing.assert_array_equal(ours.positions, theirs.positions)
    np.testing.assert_array_equal(ours.frame_indices, theirs.frame_indices)
    assert theirs.frame_base == 1 and ours.frame_base == 0
    again = read_trc(write_trc(tmp_path / "copy08.trc", theirs.marker_names, theirs.positions, theirs.fps,
                               frame_indices=theirs.frame_indices, style="pose2sim-0.8"))
    np.testing.assert_array_equal(again.frame_numbers, theirs.frame_numbers)
    np.testing.assert_allclose(again.times, theirs.times, rtol=1e-14, atol=0)
    # Their rows, cell for cell as numbers.
    their_rows = (balancing_capture / "reference" / "keypoints_butterworth.trc").read_text().splitlines()[5:]
    our_rows = path.read_text().splitlines()[5:]
    for a, b in zip(their_rows[:3], our_rows[:3]):
        np.testing.assert_array_equal(np.array(a.split("\t")[2:], float), np.array(b.split("\t")[2:], float))


def test_trc_in_millimetres_is_read_in_metres(tmp_path: Path) -> None:
    path = write_trc(tmp_path / "m.trc", ["Head"], np.array([[[0.5, 1.25, 1.5]]]), 30)
    lines = path.read_text().splitlines()
    lines[2] = lines[2].replace("\tm\t", "\tmm\t")
    lines[5] = "1\t0.0\t1250.0\t1500.0\t500.0"
    path.write_text("\n".join(lines) + "\n")
    np.testing.assert_allclose(read_trc(path).positions, [[[0.5, 1.25, 1.5]]])


@pytest.mark.parametrize(
    "mutate, fault",
    [
        (lambda lines: ["hello"] + lines[1:], "PathFileType"),
        (lambda lines: lines[:5] + lines[6:], "NumFrames"),
        (lambda lines: lines[:6] + [lines[6].rsplit("\t", 1)[0] + "\tabc"] + lines[7:], "not a number"),
        (lambda lines: lines[:3] + [lines[3].replace("Head", "")] + lines[4:], "marker names"),
        (lambda lines: lines[:2] + [lines[2].replace("\tm\t", "\tinch\t")] + lines[3:], "Units"),
    ],
)
def test_bad_trc_is_one_line_error_naming_the_file(tmp_path: Path, mutate, fault: str) -> None:
    world = np.arange(2 * 2 * 3, dtype=float).reshape(2, 2, 3) + 1.0
    path = write_trc(tmp_path / "bad.trc", ["Pelvis", "Head"], world, 30)
    path.write_text("\n".join(mutate(path.read_text().splitlines())) + "\n")
    with pytest.raises(HmcpsoError) as info:
        read_trc(path)
    message = str(info.value)
    assert str(path) in message and fault in message and "\n" not in message


def test_missing_trc_is_one_line_error(tmp_path: Path) -> None:
    with pytest.raises(HmcpsoError, match="not found"):
        read_trc(tmp_path / "absent.trc")


# --------------------------------------------------------------------- pose CSV


def test_poses_csv_round_trip_bit_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    names = [f"dof_{i}" for i in range(34)]
    poses = _awkward_floats(rng, (9, 34))
    poses[0, 0] = 5e-324  # smallest subnormal
    poses[1, 1] = -0.0
    poses[2, 2] = 1.7976931348623157e308
    poses[3, 3] = np.nan
    indices = np.arange(3, 12)
    path = write_poses_csv(tmp_path / "poses.csv", names, poses, indices, 60.0)
    assert path.read_text().splitlines()[0] == "frame,time," + ",".join(names)
    got_names, got_frames, got_times, got_poses = read_poses_csv(path)
    assert got_names == names
    np.testing.assert_array_equal(got_frames, indices)
    assert got_frames.dtype == np.int64
    np.testing.assert_array_equal(got_times, indices / 60.0)
    # Bit-exact: compare the raw bytes (this also tells -0.0 from 0.0).
    finite = ~np.isnan(poses)
    assert got_poses[finite].tobytes() == poses[finite].tobytes()
    assert np.isnan(got_poses[3, 3])


def test_poses_csv_empty(tmp_path: Path) -> None:
    path = write_poses_csv(tmp_path / "p.csv", ["a", "b"], np.zeros((0, 2)), [], 30)
    names, frames, times, poses = read_poses_csv(path)
    assert names == ["a", "b"] and frames.shape == (0,) and poses.shape == (0, 2)


@pytest.mark.parametrize(
    "text, fault",
    [
        ("", "empty"),
        ("index,time,a\n0,0.0,1.0\n", "frame,time"),
        ("frame,time,a\n0,0.0\n", "line 2"),
        ("frame,time,a\n0,0.0,xyz\n", "not a number"),
        ("frame,time,a\n0.5,0.0,1.0\n", "not an integer"),
    ],
)
def test_bad_poses_csv_is_one_line_error(tmp_path: Path, text: str, fault: str) -> None:
    path = tmp_path / "poses.csv"
    path.write_text(text)
    with pytest.raises(HmcpsoError) as info:
        read_poses_csv(path)
    message = str(info.value)
    assert str(path) in message and fault in message and "\n" not in message


def test_writers_refuse_wrong_shapes(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        write_trc(tmp_path / "x.trc", ["A", "B"], np.zeros((3, 3, 3)), 30)
    with pytest.raises(ValueError):
        write_poses_csv(tmp_path / "x.csv", ["a"], np.zeros((3, 2)), [0, 1, 2], 30)
    assert not any(tmp_path.iterdir())
