"""`hmcpso bench`: benchmarks that print figures."""

import click

from hmcpso_dist.cli_support import LazyGroup

_BENCHMARKS = {
    "fk": "hmcpso_dist.bench.fk:command",
    "fitness": "hmcpso_dist.bench.fitness:command",
    "barrier": "hmcpso_dist.bench.barrier:command",
    "frame": "hmcpso_dist.bench.frame:command",
    "soak": "hmcpso_dist.bench.soak:command",
}


@click.group(cls=LazyGroup, lazy_commands=_BENCHMARKS)
def command() -> None:
    """Benchmarks that print figures (one JSON object with --json)."""
