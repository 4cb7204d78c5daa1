"""The `hmcpso` command group. Sub-commands live in :mod:`hmcpso_dist.commands`."""

from __future__ import annotations

import click

from hmcpso_dist import __version__
from hmcpso_dist.commands.cli_support import LazyGroup, common_options, configure_logging, run_main

_COMMANDS = {
    "demo": "hmcpso_dist.commands.demo:command",
    "synth": "hmcpso_dist.commands.synth:command",
    "track": "hmcpso_dist.commands.track:command",
    "detect": "hmcpso_dist.commands.detect:command",
    "batch": "hmcpso_dist.commands.batch:command",
    "body": "hmcpso_dist.commands.body:command",
    "eval": "hmcpso_dist.commands.eval:command",
    "triangulate": "hmcpso_dist.commands.triangulate:command",
    "compare": "hmcpso_dist.commands.compare:command",
    "sync": "hmcpso_dist.commands.sync:command",
    "export": "hmcpso_dist.commands.export:command",
    "kinematics": "hmcpso_dist.commands.kinematics:command",
    "maps": "hmcpso_dist.commands.maps:command",
    "render": "hmcpso_dist.commands.render:command",
    "keys": "hmcpso_dist.commands.keys:command",
    "experiment": "hmcpso_dist.commands.experiment:command",
    "bench": "hmcpso_dist.bench.group:command",
}


@click.group(cls=LazyGroup, lazy_commands=_COMMANDS, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="hmcpso")
@common_options
def cli(verbose: int, quiet: int) -> None:
    """Markerless multi-camera human motion tracking with H-MCPSO."""
    configure_logging(verbose, quiet)


def main(args=None) -> None:
    """Console-script entry point."""
    run_main(cli, args=args, prog_name="hmcpso")


if __name__ == "__main__":
    main()
