"""The runtime benchmarks run and print their figures (tiny settings: this checks the plumbing, not speed)."""

from __future__ import annotations

import json
import math

import click
import pytest
from click.testing import CliRunner

from hmcpso_dist.bench import frame
from master import bench_barrier as barrier

pytestmark = pytest.mark.slow  # real processes: outside the quick loop (pytest -m 'not slow')


def _figures(command, args) -> dict:
    result = CliRunner().invoke(command, ["--json", *args], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return json.loads(result.output)


def test_busiest_worker_sums_the_subswarms_a_worker_owns():
    # 3 sub-swarms on 2 workers: worker 0 runs sub-swarms 0 and 2
    assert barrier.busiest_worker_s([1.0, 2.0, 4.0], 2) == 5.0
    assert barrier.busiest_worker_s([1.0, 2.0, 4.0], 1) == 7.0
    assert barrier.busiest_worker_s([1.0, 2.0, 4.0], 4) == 4.0  # a standby worker runs nothing


def test_parse_locals_and_size():
    assert frame.parse_locals("2,3,2") == [2, 3]
    assert frame.parse_locals("2,auto") == [2, "auto"]
    assert frame.parse_size("1088x1920") == (1088, 1920)
    for bad in ("0", "2,x", ""):
        with pytest.raises(click.BadParameter):
            frame.parse_locals(bad)
    with pytest.raises(click.BadParameter):
        frame.parse_size("1088")


def test_bench_barrier_json():
    figures = _figures(barrier.command, ["--rounds", "2", "--warmup", "1", "--max-workers", "2",
                                         "--iterations", "3", "--cameras", "2", "--size", "96x72"])
    names = ("stage_us_median", "stage_us_p99", "stage_inprocess_us_median", "stage_slowest_us_median",
             "stage_cpu_floor_us_median", "stage_sync_us_median", "stage_sync_us_p99",
             "stage_beyond_floor_us_median", "stage_master_wait_us_median", "stage_master_work_us_median",
             "stage_worker_eval_us_median")
    assert set(figures) == {f"{name}_w{k}" for name in names for k in (1, 2)}
    assert all(math.isfinite(v) for v in figures.values())
    for k in (1, 2):
        for name in ("stage_us_median", "stage_inprocess_us_median", "stage_slowest_us_median",
                     "stage_cpu_floor_us_median", "stage_worker_eval_us_median"):
            assert 0 < figures[f"{name}_w{k}"] < 1e7, (name, k)
        # 12 distinct stage times: the 99th percentile lies above their median
        assert figures[f"stage_us_p99_w{k}"] > figures[f"stage_us_median_w{k}"]
        # and so does that of their 12 distinct synchronisation costs (stage time less the slowest compute)
        assert figures[f"stage_sync_us_p99_w{k}"] > figures[f"stage_sync_us_median_w{k}"]
        # the floor is never below the slowest process's compute it is built from
        assert figures[f"stage_cpu_floor_us_median_w{k}"] >= figures[f"stage_slowest_us_median_w{k}"]


def test_median_step_leaves_out_the_last_frame_without_prefetch():
    assert frame._median_step([0.0, 1.0, 3.0, 3.1]) == 1.5  # steps 1, 2 (and 0.1, left out)
    assert frame._median_step([0.0, 2.0]) == 2.0  # a single step is kept
    assert math.isnan(frame._median_step([0.0]))


def test_summarise_takes_medians_over_rounds_and_ratios_within_rounds():
    def side(frame_s, cpu_s, **extra):
        return {"frame_s": frame_s, "frame0_s": 1.0, "cpu_s": cpu_s, **extra}

    rounds = [{"inprocess": side(1.0, 1.0), 2: side(0.5, 1.2, rss_mb=100.0, identical=True)},
              {"inprocess": side(2.0, 2.0), 2: side(2.0, 2.0, rss_mb=120.0, identical=True)},
              {"inprocess": side(4.0, 1.0), 2: side(1.0, 1.1, rss_mb=110.0, identical=False)}]
    figures = frame.summarise(rounds, [2])
    assert figures["frame_s_inprocess"] == 2.0 and figures["frame_s_local2"] == 1.0
    # the median of the per-round ratios (2, 1, 4), not the ratio of the medians (2 / 1)
    assert figures["speedup_local2"] == 2.0
    assert figures["cpu_ratio_local2"] == pytest.approx(1.1)
    assert figures["worker_rss_mb_local2"] == 120.0
    assert figures["poses_identical_local2"] == 0 and figures["poses_identical"] == 0
    rounds[1]["inprocess"]["frame_s"] = 8.0  # ratios (2, 4, 4)
    assert frame.summarise(rounds, [2])["speedup_local2"] == 4.0


def test_bench_frame_json_tiny_several_locals():
    # 2 rounds: a tiny frame costs a side 2-3 of /proc's 10 ms CPU ticks, so one round's CPU step (3 frames:
    # one step) can read 0, as it did once in CI; the median of two rounds (their mean) needs both to
    figures = _figures(frame.command, ["--frames", "3", "--cameras", "2", "--size", "96x72", "--iterations", "3",
                                       "--local", "1,2", "--rounds", "2"])
    assert figures["rounds"] == 2
    for side in ("inprocess", "local1", "local2"):
        for key in ("frame_s", "frame0_s", "cpu_s_per_frame", "frame_search_s", "frame_eval_s",
                    "frame_master_work_s"):
            value = figures[f"{key}_{side}"]
            assert math.isfinite(value) and value > 0, (key, side)
    # both sides build frame k+1's maps while frame k is searched (in process a thread, the master a child
    # process), so what is left on the frame's path is the wait for them and the fitness over them
    assert figures["frame_maps_s_inprocess"] > 0
    for n in (1, 2):
        for key in ("speedup", "cpu_ratio", "frame_worker_eval_s", "frame_master_intake_cpu_s"):
            value = figures[f"{key}_local{n}"]
            assert math.isfinite(value) and value > 0, (key, n)
        assert 0 < figures[f"frame_maps_s_local{n}"] < figures[f"frame_s_local{n}"], n
        # the frame's first stage waits behind the workers loading its maps, timed on the master's clock
        assert 0 < figures[f"frame_worker_ready_s_local{n}"] < figures[f"frame_search_s_local{n}"], n
        # the master blocks for reports only when it has no step of its own to run (on local1 that is most
        # of the search), never while it runs one: the two are disjoint parts of the search
        # (3 frames: the medians over the 2 frames after frame 0 are means, as run.json's timings are)
        assert figures[f"frame_barrier_wait_s_local{n}"] + figures[f"frame_master_work_s_local{n}"] \
            <= figures[f"frame_search_s_local{n}"], n
        assert figures[f"poses_identical_local{n}"] == 1
        assert 20 < figures[f"worker_rss_mb_local{n}"] < 1000
    assert figures["poses_identical"] == 1
