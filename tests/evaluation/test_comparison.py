"""The comparison table's own figures: where a method gave no answer, and which markers it has."""

from __future__ import annotations

import numpy as np

from hmcpso_dist.evaluation.comparison import find_gaps, has_marker
from hmcpso_dist.formats.trc import TrcData


def _markers(names, positions, frame_indices):
    frames = np.asarray(frame_indices, dtype=np.int64)
    return TrcData(marker_names=list(names), positions=np.asarray(positions, dtype=float), frame_numbers=frames,
                   times=frames / 60.0, fps=60.0, frame_base=0)


def test_gaps_count_absent_rows_empty_frames_and_joints_the_file_lacks():
    positions = np.ones((3, 2, 3))
    positions[1] = np.nan  # frame 11: nothing
    positions[2, 1, 2] = np.nan  # frame 12: RKnee incomplete, so missing
    estimate = _markers(["RHip", "rknee"], positions, [10, 11, 12])
    gaps = find_gaps(estimate, ["RHip", "RKnee", "Head"], range(9, 13))  # frame 9 is not in the file
    assert gaps.frames == 4 and gaps.without_answer == 2
    assert gaps.missing_per_joint == {"RHip": 2, "RKnee": 3, "Head": 4}


def test_a_marker_counts_only_where_some_frame_has_it():
    positions = np.ones((2, 2, 3))
    positions[:, 1] = np.nan  # an empty Head column, as a detector without a head point leaves it
    estimate = _markers(["RHip", "Head"], positions, [0, 1])
    assert has_marker(estimate, "rhip") and not has_marker(estimate, "Head") and not has_marker(estimate, "Neck")
