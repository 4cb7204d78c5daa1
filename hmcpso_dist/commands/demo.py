"""``hmcpso demo``: the whole job on the built-in synthetic capture.

Renders a walk seen by 4 HumanEva-II-like cameras, tracks it with a local
``hmcpso-master`` and ``hmcpso-worker`` processes sized to the cores as
``--local auto`` sizes them (or a given number with ``--workers N``, or in this
process with ``--in-process``), and prints the error table against the ground
truth.

The master runs as a child process (``python -m master.cli``): the core package
never imports the runtime (docs/architecture.md, "Packages").
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import click

from hmcpso_dist.errors import HmcpsoError

DEMO_SEED = 2015  # the paper's year; any fixed seed would do
DEMO_MOTION = "walk"
DEMO_CAMERAS = 4
MIN_MARKERS_INSIDE = 0.98


@click.command("demo")
@click.option("--out", "out", type=click.Path(file_okay=False), default="hmcpso-demo", show_default=True,
              help="Folder for the demo capture and result (an earlier demo there is replaced).")
@click.option("--frames", "n_frames", type=click.IntRange(min=2), default=20, show_default=True,
              help="Frames of the walk to render and track.")
@click.option("--workers", default="auto", show_default=True,
              help="Local sub-swarm workers: a count, or auto (as many as suit this machine's cores, as "
                   "hmcpso-master --local auto chooses them).")
@click.option("--in-process", is_flag=True, help="Track in this process instead of with a master and workers.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Tracker seed.")
def command(out, n_frames, workers, in_process, seed):
    """Render the built-in synthetic walk, track it, and print the error table."""
    from hmcpso_dist.commands.eval import evaluate_result
    from hmcpso_dist.commands.synth import LazyProgress
    from hmcpso_dist.synth.check import check_capture
    from hmcpso_dist.synth.writer import make_capture

    if workers != "auto" and not (workers.isdigit() and int(workers) >= 1):
        raise click.BadParameter(f"{workers!r} is neither a worker count >= 1 nor auto", param_hint="--workers")
    out = Path(out)
    capture, result = out / "capture", out / "result"
    start = time.perf_counter()
    with LazyProgress(n_frames * DEMO_CAMERAS, "rendering the demo capture") as progress:
        make_capture(capture, motion=DEMO_MOTION, n_frames=n_frames, seed=DEMO_SEED, n_cameras=DEMO_CAMERAS,
                     force=True, progress=progress.update)
    check = check_capture(capture)
    w, h = check.sizes[0]
    click.echo(f"demo capture: {capture} ({check.n_cameras} cameras, {w}x{h} px, {check.n_frames} frames at "
               f"{check.fps:g} fps, {DEMO_MOTION}), rendered in {time.perf_counter() - start:.1f} s")
    if check.marker_inside < MIN_MARKERS_INSIDE:
        raise HmcpsoError(f"{capture}: only {100 * check.marker_inside:.1f} % of the ground-truth markers fall "
                          f"inside the rendered person (need {100 * MIN_MARKERS_INSIDE:.0f} %)")
    started = time.perf_counter()
    if in_process:
        argv = [sys.executable, "-m", "hmcpso_dist.cli", "track", str(capture), "--out", str(result)]
        how = "in one process"
    else:
        # Any free port: the demo's workers are its own, and two demos (or a tracking job) on one
        # machine must not fail for the default port.
        argv = [sys.executable, "-m", "master.cli", str(capture), "--out", str(result), "--local", str(workers),
                "--bind", "tcp://127.0.0.1:0"]
        how = ("with a local master and workers sized to the cores" if workers == "auto"
               else f"with a local master and {workers} workers")
    click.echo(f"tracking {how}: {' '.join(argv[1:])}")
    finished = subprocess.run([*argv, "--seed", str(seed), "--force"], check=False)
    if finished.returncode != 0:
        raise HmcpsoError(f"tracking the demo capture failed (exit {finished.returncode}); see the messages above")
    elapsed = time.perf_counter() - started
    table = evaluate_result(result, capture / "gt" / "joints.trc")
    click.echo(table.format())
    click.echo(f"H-MCPSO on the demo walk: mean 3D joint error {table.mean_mm:.1f} +- {table.std_mm:.1f} mm over "
               f"{table.frame_numbers.size} frames, {elapsed:.1f} s in all (the body calibration and the "
               f"automatic initialisation included)")
    click.echo(f"result: {result} (joints.trc, poses.csv, body.toml, run.json, eval.json, error_per_frame.png)")
