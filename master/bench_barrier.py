"""`hmcpso bench barrier`: what a streamed stage costs beyond its slowest worker's compute.

What is timed is the synchronisation path production uses (master/runner.py):
``DistributedRunner.run_stage(plan)`` sends one ``stage`` message that releases every
iteration, each worker runs its sub-swarms' iterations back to back and reports
every ``report_every`` of them, and the master computes its own swarm as the
trails come in. A stage's wall time runs from that message to the last report
(and the master's last iteration and check of the stage's winner).

Setup: a small synthetic capture (``synth.make_capture``, 2 frames), frame 0's
maps and fitness built as ``trackers.loop.FrameSource`` builds them, and the
six H-MCPSO stage plans of that frame (the schedule driven once in this
process from the truncated pose: real dimensions and bounds of the 34-DOF
model). For each worker count ``k`` (1 .. ``--max-workers``) a
``MasterServer`` on ``tcp://127.0.0.1:0`` and ``k`` real worker processes
(``master.local.LocalWorkers``) are started, sent the frame, and then each
round runs every plan, interleaved:

1. distributed: ``runner.run_stage(plan)``, its wall time;
2. in process: ``run_stage(plan)`` (every swarm, one after the other);
3. one sub-swarm alone, and the master swarm alone, in this process:
   ``run_stage`` on the plan cut to that one swarm.

The master and its workers are wired as ``hmcpso-master --local k`` wires
them (master/cli.py): CURVE with keys made for the run, reports checked but
not re-evaluated.

How to read the figures (``_wK``: with ``k`` workers; microseconds per stage):

* ``stage_us_median_wK`` / ``stage_us_p99_wK``: distributed stage wall time;
* ``stage_inprocess_us_median_wK``: the same plans in one process, measured in
  the same rounds (so machine load drifts on both sides alike);
* ``stage_slowest_us_median_wK``: the compute of the slowest process of the
  stage, the least the stage could take on enough idle cores: the busiest
  worker (the sum of the sub-swarms it owns; sub-swarm ``s`` goes to worker
  ``s mod k``, what ``assign_frame`` gives a fresh pool), or the master's own
  swarm if that is longer, each timed alone in this process (step 3). Timing
  the swarms here rather than reading what workers report was chosen because
  a worker's ``eval_s`` covers the fitness only, not the swarm update, and
  the runner sums it over workers: the swarm timed alone is exactly a
  worker's compute, with no message in it and no other process on its core.
  The sub-swarms of a stage are the same work, so one is timed for all;
* ``stage_sync_us_median_wK`` / ``..._p99_wK``: the *synchronisation
  overhead*, per stage ``distributed wall - slowest compute`` of the same
  round, then the median (p99) of those differences. It holds the messages,
  the codec, the master's checks of each report, the master's
  iterations after the last report (up to ``report_every``), and what the
  processes lose to each other on shared cores;
* ``stage_cpu_floor_us_median_wK``: the slowest compute, or the whole stage's
  compute (in process) divided by the usable cores if larger: with more busy
  processes than cores (the master and three workers on two cores) no split
  can beat it; ``stage_beyond_floor_us_median_wK`` is the wall beyond it, the
  synchronisation cost that core contention does not explain;
* ``stage_master_wait_us_median_wK``, ``stage_master_work_us_median_wK``,
  ``stage_worker_eval_us_median_wK``: the runner's own split of a stage
  (``run_record()["timing_s"]`` before and after): the master blocked waiting
  for reports, the master's own swarm and checks, the workers' fitness
  seconds summed over workers.

Medians, not means: on a shared machine single stages now and then take
several times as long. The default (4 rounds of 6 stages after 2 warm-up
stages, 1 to 4 workers) takes about a minute on 2 idle cores; with 24 stages per
worker count the p99 is close to the slowest of them: raise ``--rounds`` for
a p99 that means more.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import click
import numpy as np

from hmcpso_dist.bench.report import emit
from master.cli import run_keys
from master.local import LocalWorkers
from master.runner import DistributedRunner
from master.server import MasterServer


def usable_cores() -> int:
    """Cores this process may run on (the affinity mask, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def frame_plans(capture, config, seed: int):
    """``(body, prepared frame 0, its H-MCPSO stage plans)``: the regular pass from the truncated pose.

    The schedule is driven once with ``run_stage`` in this process, so each
    plan starts from the pose the previous stage found, as in a real frame.
    """
    from hmcpso_dist.body.layouts import layout_by_name
    from hmcpso_dist.body.shape import BodySpec
    from hmcpso_dist.trackers import schedules
    from hmcpso_dist.trackers.initialisation import truncated_pose
    from hmcpso_dist.trackers.loop import FrameSource
    from hmcpso_dist.trackers.stages import run_stage

    body = BodySpec(capture.subject_height, source="subject_height")
    layout = layout_by_name(capture.model_name)
    model = body.model(layout)
    source = FrameSource(capture, model, config.fitness)
    prepared = source.prepare(capture.start)
    start = truncated_pose(model, capture.cameras, prepared.silhouettes)
    plans = []

    def record(plan):
        plans.append(plan)
        return run_stage(plan, seed, prepared.fitness)

    schedules.drive(schedules.hmcpso_schedule(config, layout, prepared.frame, start), record)
    return body, prepared, plans


def swarm_alone_s(plan, seed: int, pose_fitness, particles: int) -> float:
    """Seconds one swarm of ``particles`` takes over the whole stage alone in this process.

    ``run_stage`` on the plan cut to one sub-swarm of that size and no master:
    the very code a worker runs for a sub-swarm (iteration 0, then its
    compiled spans), on the same fitness, with no message and no other swarm.
    """
    from hmcpso_dist.trackers.stages import run_stage

    alone = dataclasses.replace(plan, n_subswarms=1, subswarm_particles=particles, master_particles=0)
    return _timed(run_stage, alone, seed, pose_fitness)


def busiest_worker_s(per_swarm: list[float], k: int) -> float:
    """The compute of the most loaded of ``k`` workers when sub-swarm ``s`` runs on worker ``s mod k``."""
    loads = [0.0] * min(k, len(per_swarm))
    for s, seconds in enumerate(per_swarm):
        loads[s % len(loads)] += seconds
    return max(loads)


def measure(k: int, capture, config, body, prepared, plans, rounds: int, warmup: int) -> dict[str, list[float]]:
    """Per-stage seconds with ``k`` workers, paired by index: ``wall``, ``inprocess``, ``slowest``,
    ``floor`` and the master's ``wait``, ``master`` (its work) and ``worker_eval`` (module docstring)."""
    from hmcpso_dist.trackers.stages import run_stage

    cores = usable_cores()
    log = logging.getLogger("hmcpso.master")
    level = log.level
    log.setLevel(max(logging.WARNING, log.getEffectiveLevel()))  # a join per worker count is no figure
    out: dict[str, list[float]] = {"wall": [], "inprocess": [], "slowest": [], "floor": [],
                                   "wait": [], "master": [], "worker_eval": []}
    # wired as `hmcpso-master --local k` is (master/cli.py): CURVE with keys made for the run, so
    # only these workers may join, and their reports are checked but not re-evaluated
    with contextlib.ExitStack() as stack:
        keys = stack.enter_context(run_keys(None, True))
        server = MasterServer("tcp://127.0.0.1:0", keys=keys)
        stack.callback(server.close)
        stack.callback(log.setLevel, level)
        runner = DistributedRunner(server, config, capture.cameras, capture.model_name, body, expect_workers=k,
                                   join_timeout=120.0, reevaluate=False)
        workers = LocalWorkers(k, server.endpoint, keys=keys, quiet=True)
        stack.callback(workers.stop)
        stack.callback(runner.close)
        runner.begin_frame(prepared.frame, prepared.maps, prepared.fitness)
        # warm-up stages first (numba compiles in every fresh worker, caches fill), then the rounds
        order = [(None, plans[i % len(plans)]) for i in range(warmup)]
        order += [(r, plan) for r in range(rounds) for plan in plans]
        for r, plan in order:
            # the distributed side first in even rounds, second in odd ones: neither always
            # follows the other (caches, a core just freed by the other side)
            if r is not None and r % 2:
                inprocess = _timed(run_stage, plan, config.seed, prepared.fitness)
                before = runner.run_record()["timing_s"]
                wall = _timed(runner.run_stage, plan)
            else:
                before = runner.run_record()["timing_s"]
                wall = _timed(runner.run_stage, plan)
                inprocess = _timed(run_stage, plan, config.seed, prepared.fitness)
            after = runner.run_record()["timing_s"]
            if r is None:
                continue
            # every sub-swarm is the same work (same particles, iterations, fitness): one is timed
            one = swarm_alone_s(plan, config.seed, prepared.fitness, plan.subswarm_particles)
            master_swarm = swarm_alone_s(plan, config.seed, prepared.fitness, plan.master_particles) \
                if plan.has_master else 0.0
            slowest = max(busiest_worker_s([one] * plan.n_subswarms, k), master_swarm)
            out["wall"].append(wall)
            out["inprocess"].append(inprocess)
            out["slowest"].append(slowest)
            out["floor"].append(max(slowest, inprocess / cores))
            for key, name in (("wait", "barrier_wait"), ("master", "master_work"), ("worker_eval", "worker_eval")):
                out[key].append(after[name] - before[name])
        runner.end_frame(prepared.frame)
    return out


def _timed(function, *args) -> float:
    """Seconds ``function(*args)`` takes."""
    started = time.perf_counter()
    function(*args)
    return time.perf_counter() - started


def figures_of(k: int, times: dict[str, list[float]]) -> dict[str, float]:
    """The keys of worker count ``k`` (microseconds) from :func:`measure`'s lists."""
    sync = [w - c for w, c in zip(times["wall"], times["slowest"])]
    beyond_floor = [w - f for w, f in zip(times["wall"], times["floor"])]
    us = 1e6
    return {
        f"stage_us_median_w{k}": statistics.median(times["wall"]) * us,
        f"stage_us_p99_w{k}": float(np.percentile(times["wall"], 99)) * us,
        f"stage_inprocess_us_median_w{k}": statistics.median(times["inprocess"]) * us,
        f"stage_slowest_us_median_w{k}": statistics.median(times["slowest"]) * us,
        f"stage_cpu_floor_us_median_w{k}": statistics.median(times["floor"]) * us,
        f"stage_sync_us_median_w{k}": statistics.median(sync) * us,
        f"stage_sync_us_p99_w{k}": float(np.percentile(sync, 99)) * us,
        f"stage_beyond_floor_us_median_w{k}": statistics.median(beyond_floor) * us,
        f"stage_master_wait_us_median_w{k}": statistics.median(times["wait"]) * us,
        f"stage_master_work_us_median_w{k}": statistics.median(times["master"]) * us,
        f"stage_worker_eval_us_median_w{k}": statistics.median(times["worker_eval"]) * us,
    }


@click.command("barrier")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object of the figures.")
@click.option("--rounds", type=click.IntRange(min=1), default=4, show_default=True,
              help="Timed rounds per worker count (each runs the frame's 6 stages).")
@click.option("--warmup", type=click.IntRange(min=0), default=2, show_default=True,
              help="Untimed stages first, for each worker count (numba compilation in the workers, caches).")
@click.option("--max-workers", type=click.IntRange(1, 8), default=4, show_default=True)
@click.option("--iterations", type=click.IntRange(min=2), default=30, show_default=True,
              help="Iterations per stage (30 in the paper).")
@click.option("--cameras", type=click.IntRange(min=1), default=4, show_default=True)
@click.option("--size", default="160x120", show_default=True, metavar="WxH", help="Image size of the capture, px.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
def command(as_json, rounds, warmup, max_workers, iterations, cameras, size, seed):
    """Stage wall time over 1 to 4 worker processes against one process, and its synchronisation overhead (us)."""
    from hmcpso_dist.bench.frame import parse_size
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.synth.writer import make_capture
    from hmcpso_dist.trackers.config import TrackerConfig

    width, height = parse_size(size)
    config = TrackerConfig(seed=seed, iterations=iterations)
    figures: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="hmcpso-bench-barrier-") as tmp:
        path = make_capture(Path(tmp) / "capture", motion="walk", n_frames=2, seed=seed, n_cameras=cameras,
                            size=(width, height), write_masks=False)
        with Capture.open(path) as capture:
            body, prepared, plans = frame_plans(capture, config, seed)
            for k in range(1, max_workers + 1):
                figures.update(figures_of(k, measure(k, capture, config, body, prepared, plans, rounds, warmup)))
    emit(figures, as_json, f"stage wall time, H-MCPSO {iterations} iterations, {len(plans)} stages x {rounds} rounds, "
                           f"{cameras} x {width}x{height}, {usable_cores()} usable cores",
         units={key: "us" for key in figures})


if __name__ == "__main__":
    command(sys.argv[1:])
