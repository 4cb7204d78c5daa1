"""Entry point of `hmcpso-master`."""

import sys

import click


def main(args=None) -> None:
    """Console-script entry point."""
    click.echo("hmcpso-master: the distributed service is not built yet; use `hmcpso track`.", err=True)
    sys.exit(1)
