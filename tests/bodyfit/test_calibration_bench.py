"""`hmcpso bench calibration` (hmcpso_dist/bench/calibration.py) on a tiny synthetic capture."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from hmcpso_dist.body.shape import segment_lengths
from hmcpso_dist.bodyfit.key_frames import follow_window
from hmcpso_dist.bodyfit.settings import ShapeFitSettings
from hmcpso_dist.bodyfit.shape_fit import fit_shape, start_body
from hmcpso_dist.capture.reader import Capture
from hmcpso_dist.trackers.config import TrackerConfig

SEED, ITERATIONS = 7, 4
SMALL = {"window": 4, "key_frames": 3, "rounds": 1, "particles": 4, "iterations": 3, "inner_particles": 3,
         "inner_iterations": 2}
LARGER = {**SMALL, "rounds": 2}


def _spec(name: str, settings: dict) -> str:
    return name + ":" + ",".join(f"{key}={value}" for key, value in settings.items())


@pytest.fixture(scope="module")
def capture(synthetic_capture):
    return synthetic_capture.tiny(n_frames=5, body="random")


@pytest.fixture(scope="module")
def measured(capture, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "calibration.json"
    # "again" repeats "small" after "larger": the shared follow pass must not change a budget's body
    budgets = [_spec("small", SMALL), _spec("larger", LARGER), _spec("again", SMALL)]
    done = subprocess.run([sys.executable, "-m", "hmcpso_dist.cli", "bench", "calibration", str(capture),
                           "--seed", str(SEED), "--iterations", str(ITERATIONS), "--json", str(out),
                           *[arg for budget in budgets for arg in ("--budget", budget)]],
                          check=False, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return done.stdout, json.loads(out.read_text())


def test_every_budget_gets_a_row_against_the_first_body_and_the_truth(measured):
    stdout, result = measured
    rows = {row["budget"]: row for row in result["budgets"]}
    assert [row["budget"] for row in result["budgets"]] == ["small", "larger", "again"]
    table_rows = [line for line in stdout.splitlines() if line.startswith("| ") and not line.startswith("| ---")]
    assert len(table_rows) == 1 + 3 and "from_truth_max_mm" in table_rows[0]
    assert rows["small"]["from_first_max_mm"] == 0.0
    assert rows["again"]["lengths_m"] == rows["small"]["lengths_m"] and rows["again"]["from_first_max_mm"] == 0.0
    # a second round searches again: more evaluations, over the same follow pass
    assert rows["larger"]["follow_evaluations"] == rows["small"]["follow_evaluations"]
    assert rows["larger"]["evaluations"] > rows["small"]["evaluations"] > rows["small"]["follow_evaluations"]
    for row in rows.values():
        assert row["seconds"] == pytest.approx(row["follow_s"] + row["search_s"])
        assert row["from_truth_max_mm"] >= row["from_truth_mean_mm"] > 0.0


def test_a_row_is_the_calibration_hmcpso_track_would_run(capture, measured):
    _, result = measured
    row = result["budgets"][1]
    with Capture.open(capture) as cap:
        fit = fit_shape(cap, TrackerConfig(seed=SEED, iterations=ITERATIONS, evidence="silhouettes"),
                        start_body(cap), settings=ShapeFitSettings(**LARGER))
        average = segment_lengths(start_body(cap).model())
    assert row["evaluations"] == fit.evaluations and row["key_frames"] == fit.key_frames
    assert row["lengths_m"] == segment_lengths(fit.body.model())
    assert row["lengths_m"] != average  # the budget is large enough to move the body, so the comparison means something


def test_the_body_does_not_depend_on_how_many_threads_search(capture):
    """Candidate shapes and key frames are searched in threads where cores are free: one thread
    or several give the same body, key poses and evaluations, to the last bit."""
    config = TrackerConfig(seed=SEED, iterations=ITERATIONS, evidence="silhouettes")
    with Capture.open(capture) as cap:
        fits = [fit_shape(cap, config, start_body(cap), settings=ShapeFitSettings(**LARGER), threads=threads)
                for threads in (1, 3)]
    one, several = fits
    assert one.shape.tobytes() == several.shape.tobytes()
    assert one.key_poses.tobytes() == several.key_poses.tobytes()
    assert one.cost_per_round == several.cost_per_round and one.evaluations == several.evaluations


def test_the_follow_pass_tracks_every_nth_frame_of_the_window(capture):
    """``follow_stride`` (``--calibration-stride``): the key frames come from every nth frame of the
    window, and the frame both passes start on is searched alike."""
    assert ShapeFitSettings(window=40, follow_stride=4).followed_of(range(100)) == range(0, 40, 4)
    assert ShapeFitSettings(window=40, follow_stride=4).followed_of(range(3, 100, 2)) == range(3, 83, 8)
    config = TrackerConfig(seed=SEED, iterations=ITERATIONS, evidence="silhouettes")
    with Capture.open(capture) as cap:
        every, strided = (follow_window(cap, config, start_body(cap), range(5),
                                        ShapeFitSettings(**SMALL, follow_stride=n)) for n in (1, 2))
    assert strided.frames[0] == every.frames[0] == 0 and set(strided.frames) <= {0, 2}
    assert strided.poses[0].tobytes() == every.poses[0].tobytes()
    assert strided.evaluations < every.evaluations
