"""`hmcpso experiment paper`: the paper's Tables 2-6 and the self-recovery measurement."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click


@click.group("experiment")
def command() -> None:
    """Reproduce the paper's experiments on synthetic captures."""


@command.command("paper")
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for captures, runs, paper.md and plots (an interrupted run continues).")
@click.option("--runs", type=click.IntRange(min=1), default=None, help="Runs (seeds) per configuration [5; quick 2].")
@click.option("--frames", type=click.IntRange(min=3), default=None,
              help="Frames per capture [100; quick 6].")
@click.option("--quick", is_flag=True, help="A few-minute version: fewer frames and runs, smaller images.")
@click.option("--processes", type=click.IntRange(min=1), default=None, help="Runs in parallel [cores, at most 2].")
def paper(out, runs, frames, quick, processes):
    """Tables 2-6 of Saini et al. 2015 (mean +- std over runs, next to the published numbers).

    The default size is chosen to finish in about an hour on a 2-core machine;
    the sizes are printed with the tables.
    """
    from hmcpso_dist import experiments

    sizes = experiments.QUICK_SIZES if quick else experiments.DEFAULT_SIZES
    sizes = dataclasses.replace(sizes, runs=runs or sizes.runs, frames=frames or sizes.frames)
    text = experiments.run_paper(out, sizes, processes or experiments.default_processes(),
                                 progress=lambda line: click.echo(line, err=True))
    click.echo(text)
