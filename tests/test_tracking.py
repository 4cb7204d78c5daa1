"""H-MCPSO tracks a short synthetic capture in one process, under a stated error bound.

Measured on this capture (walk, 10 frames, 4 cameras 328x246, capture seed 4):
44.0 mm mean eq-15 error with tracker seed 1 (the seed used here), 19.5 mm with
seed 2. The bound leaves margin for other platforms' floating point, not for a
broken tracker: a wrong heading or a tracker that does not follow gives well
over 100 mm.
"""

from __future__ import annotations

import json

import pytest

from hmcpso_dist.capture import Capture
from hmcpso_dist.metrics import error_table
from hmcpso_dist.synth import make_capture
from hmcpso_dist.trackers.config import TrackerConfig
from hmcpso_dist.trackers.loop import track

MEAN_ERROR_BOUND_MM = 60.0


@pytest.fixture(scope="module")
def walk_capture(tmp_path_factory):
    path = tmp_path_factory.mktemp("tracking") / "walk"
    make_capture(path, motion="walk", n_frames=10, seed=4, n_cameras=4, size=(328, 246))
    return path


def test_hmcpso_tracks_a_short_walk_under_the_bound(walk_capture, tmp_path):
    with Capture.open(walk_capture) as capture:
        summary = track(capture, TrackerConfig(seed=1), tmp_path / "result")
        table = error_table(tmp_path / "result" / "joints.trc", capture.truth_trc)
    assert table.frame_numbers.size == 10
    assert table.mean_mm < MEAN_ERROR_BOUND_MM, table.format()
    assert max(table.frame_mean_mm) < 2 * MEAN_ERROR_BOUND_MM
    run = json.loads((tmp_path / "result" / "run.json").read_text())
    assert run["evaluations_per_frame"][1:] == [3600] * 9
    assert summary.records[0].initialised and summary.records[0].extra_evaluations > 0
