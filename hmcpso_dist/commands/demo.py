"""``hmcpso demo``: the built-in synthetic demo.

The tracker is not built yet, so for now the demo does the part that exists:
it writes the synthetic demo capture (a walk seen by 4 HumanEva-II-like
cameras), reads it back and checks it, and says so.
"""

from __future__ import annotations

import time
from pathlib import Path

import click

from hmcpso_dist.errors import HmcpsoError

DEMO_SEED = 2015  # the paper's year; any fixed seed would do
DEMO_MOTION = "walk"
DEMO_CAMERAS = 4
MIN_MARKERS_INSIDE = 0.98


@click.command("demo")
@click.option("--out", "out", type=click.Path(file_okay=False), default="hmcpso-demo/capture", show_default=True,
              help="Where to write the demo capture (an earlier demo capture there is replaced).")
@click.option("--frames", "n_frames", type=click.IntRange(min=1), default=30, show_default=True,
              help="Frames of the walk to render.")
def command(out, n_frames):
    """Make the built-in synthetic capture, read it back and check it.

    The tracker (H-MCPSO, local master and workers) is not built yet: only the
    capture is made and checked, and nothing is tracked.
    """
    from hmcpso_dist.commands.synth import LazyProgress
    from hmcpso_dist.synth import check_capture, make_capture

    out = Path(out)
    start = time.perf_counter()
    with LazyProgress(n_frames * DEMO_CAMERAS, "rendering the demo capture") as progress:
        make_capture(out, motion=DEMO_MOTION, n_frames=n_frames, seed=DEMO_SEED, n_cameras=DEMO_CAMERAS,
                     force=True, progress=progress.update)
    made = time.perf_counter() - start
    check = check_capture(out)
    checked = time.perf_counter() - start - made
    w, h = check.sizes[0]
    click.echo(f"demo capture: {out}")
    click.echo(f"  {check.n_cameras} cameras, {w}x{h} px, {check.n_frames} frames at {check.fps:g} fps "
               f"({DEMO_MOTION}, seed {DEMO_SEED}), written in {made:.1f} s")
    click.echo(f"  read back with Capture.open and decoded in {checked:.1f} s")
    per_camera = ", ".join(f"{100 * f:.1f}" for f in check.per_camera_inside)
    click.echo(f"  ground-truth markers inside the rendered person: {100 * check.marker_inside:.1f} % "
               f"(per camera: {per_camera})")
    click.echo(f"  person {check.person_pixels:.0f} px and shadow {check.shadow_pixels:.0f} px per view on average")
    if check.marker_inside < MIN_MARKERS_INSIDE:
        raise HmcpsoError(f"{out}: only {100 * check.marker_inside:.1f} % of the ground-truth markers fall inside "
                          f"the rendered person (need {100 * MIN_MARKERS_INSIDE:.0f} %)")
    click.echo("capture OK.")
    click.echo("The tracker is not built yet: only the synthetic capture was made and checked; "
               "nothing was tracked and no result folder was written.")
