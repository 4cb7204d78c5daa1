"""Entry point of `hmcpso-worker`."""

import sys

import click


def main(args=None) -> None:
    """Console-script entry point."""
    click.echo("hmcpso-worker: the distributed service is not built yet.", err=True)
    sys.exit(1)
