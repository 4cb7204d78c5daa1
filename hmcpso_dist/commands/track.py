"""`hmcpso track`: track a capture in one process."""

from __future__ import annotations

import sys

import click

from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.trackers.config import ALGORITHMS, TrackerConfig


def parse_frames(text: str | None, start: int, stop: int) -> range:
    """``A:B`` (B exclusive, either side may be empty) within ``[start, stop)``."""
    if not text:
        return range(start, stop)
    try:
        left, _, right = text.partition(":")
        a = int(left) if left.strip() else start
        b = int(right) if right.strip() else stop
    except ValueError:
        raise HmcpsoError(f"--frames {text!r}: expected A:B with whole numbers, e.g. 0:100") from None
    if not start <= a < b <= stop:
        raise HmcpsoError(f"--frames {text!r}: must lie within the capture's frames {start}:{stop} and not be empty")
    return range(a, b)


def tracker_options(function):
    """The tracker settings shared by `hmcpso track` and `hmcpso-master`."""
    for option in reversed([
        click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Random seed."),
        click.option("--particles", type=click.IntRange(min=2), default=20, show_default=True,
                     help="Particles in all swarms together."),
        click.option("--subswarms", type=click.IntRange(min=1), default=3, show_default=True, help="Sub-swarms."),
        click.option("--iterations", type=click.IntRange(min=2), default=30, show_default=True,
                     help="Iterations per hierarchy stage (the initial evaluation included)."),
        click.option("--fitness", "fitness_kind", type=click.Choice(["bis_e", "s_e"]), default="bis_e",
                     show_default=True, help="Bidirectional silhouette + edge, or one-sided."),
        click.option("--frames", "frames_text", default=None, metavar="A:B",
                     help="Frame indices to track (B exclusive)."),
        click.option("--force", is_flag=True, help="Replace an existing result."),
        click.option("--resume", is_flag=True, help="Continue an interrupted run from its journal."),
    ]):
        function = option(function)
    return function


def make_config(algorithm: str, seed: int, particles: int, subswarms: int, iterations: int,
                fitness_kind: str) -> TrackerConfig:
    try:
        return TrackerConfig(algorithm=algorithm, seed=seed, particles=particles, subswarms=subswarms,
                             iterations=iterations, fitness=fitness_kind)
    except ValueError as exc:
        raise HmcpsoError(str(exc)) from None


@click.command("track")
@click.argument("capture_path", metavar="CAPTURE", type=click.Path(file_okay=False))
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="Result folder to write.")
@click.option("--algorithm", type=click.Choice(ALGORITHMS), default="hmcpso", show_default=True)
@tracker_options
def command(capture_path, out, algorithm, seed, particles, subswarms, iterations, fitness_kind, frames_text,
            force, resume):
    """Track CAPTURE in this process and write the result folder OUT.

    Writes OUT/joints.trc (Pose2Sim TRC), OUT/poses.csv and OUT/run.json, and
    journals every frame in OUT/journal so that --resume can continue.
    """
    from hmcpso_dist.capture import Capture
    from hmcpso_dist.trackers.loop import ProgressLine, track

    config = make_config(algorithm, seed, particles, subswarms, iterations, fitness_kind)
    with Capture.open(capture_path) as capture:
        frames = parse_frames(frames_text, capture.start, capture.stop)
        summary = track(capture, config, out, frames=frames, force=force, resume=resume,
                        progress=ProgressLine(), run_info={"command": sys.argv})
    n = summary.n_frames
    click.echo(f"tracked {n} frames with {algorithm} in {summary.wall_s:.1f} s -> {out}")
