"""The runtime benchmarks run and print their figures (tiny settings: this checks the plumbing, not speed)."""

from __future__ import annotations

import json

from click.testing import CliRunner

from hmcpso_dist.bench import barrier, frame


def test_bench_barrier_json():
    result = CliRunner().invoke(barrier.command, ["--json", "--rounds", "20", "--warmup", "5", "--max-workers", "2"],
                                catch_exceptions=False)
    figures = json.loads(result.output)
    assert set(figures) == {f"barrier{raw}_{s}_us_{k}_workers" for raw in ("", "_raw") for s in ("median", "p99")
                            for k in (1, 2)}
    assert all(0 < v < 1e6 for v in figures.values())
    assert figures["barrier_p99_us_2_workers"] >= figures["barrier_median_us_2_workers"]


def test_bench_frame_json_tiny():
    result = CliRunner().invoke(frame.command, ["--json", "--frames", "2", "--cameras", "2", "--size", "160x120",
                                                "--iterations", "3"], catch_exceptions=False)
    figures = json.loads(result.output)
    for key in ("frame_s_inprocess", "frame_s_local3", "speedup_local3", "worker_rss_mb",
                "frame_eval_s_local3", "frame_master_work_s_local3"):
        assert figures[key] > 0, key
    # a master that always has a report or its own step to work on never waits
    assert figures["frame_barrier_wait_s_local3"] >= 0
    assert figures["poses_identical"] == 1
    assert 20 < figures["worker_rss_mb"] < 1000
