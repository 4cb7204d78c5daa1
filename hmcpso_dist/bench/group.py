"""`hmcpso bench`: benchmarks that print figures."""

import click

from hmcpso_dist.commands.cli_support import LazyGroup

# `barrier` and `intake` time the master's own runtime, so they live with the master (master/ may import
# the core, never the reverse); the table names them as strings and loads one only when it is run.
_BENCHMARKS = {
    "fk": "hmcpso_dist.bench.fk:command",
    "fitness": "hmcpso_dist.bench.fitness:command",
    "barrier": "master.bench_barrier:command",
    "intake": "master.bench_intake:command",
    "frame": "hmcpso_dist.bench.frame:command",
    "soak": "hmcpso_dist.bench.soak:command",
    "calibration": "hmcpso_dist.bench.calibration:command",
    "run": "hmcpso_dist.bench.run:command",
}


@click.group(cls=LazyGroup, lazy_commands=_BENCHMARKS)
def command() -> None:
    """Benchmarks that print figures (one JSON object with --json)."""
