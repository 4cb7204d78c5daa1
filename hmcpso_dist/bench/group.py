"""`hmcpso bench`: benchmarks that print figures."""

import click

from hmcpso_dist.commands.cli_support import LazyGroup

# `barrier` times the master's own runtime, so it lives with the master (master/ may import the
# core, never the reverse); the table names it as a string and loads it only when it is run.
_BENCHMARKS = {
    "fk": "hmcpso_dist.bench.fk:command",
    "fitness": "hmcpso_dist.bench.fitness:command",
    "barrier": "master.bench_barrier:command",
    "frame": "hmcpso_dist.bench.frame:command",
    "soak": "hmcpso_dist.bench.soak:command",
    "calibration": "hmcpso_dist.bench.calibration:command",
    "run": "hmcpso_dist.bench.run:command",
}


@click.group(cls=LazyGroup, lazy_commands=_BENCHMARKS)
def command() -> None:
    """Benchmarks that print figures (one JSON object with --json)."""
