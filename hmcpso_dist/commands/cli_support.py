"""Shared command-line plumbing: lazy sub-commands, TOML config files, log levels,
and one-line errors instead of tracebacks.

Used by `hmcpso`, `hmcpso-master` and `hmcpso-worker` alike, so that every command
reads options the same way: flags, then ``HMCPSO_*`` environment variables, then a
``--config`` TOML file, then the defaults.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import click

from hmcpso_dist._util.interrupts import Terminated, interrupt_on_signals
from hmcpso_dist.errors import HmcpsoError, Interrupted

if TYPE_CHECKING:  # only named in annotations: the worker's start-up does not load the results module
    from hmcpso_dist.results.folder import FrameRecord

log = logging.getLogger("hmcpso")


class LazyGroup(click.Group):
    """A click group whose sub-commands are imported only when used.

    Keeps ``hmcpso --help`` and the worker start-up fast: OpenCV and the
    benchmarks are not imported until a command needs them.

    Parameters
    ----------
    lazy_commands : dict[str, str]
        Sub-command name -> ``"module.path:attribute"`` of a click command.
    """

    def __init__(self, *args, lazy_commands: dict[str, str] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy_commands = dict(lazy_commands or {})

    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | set(self.lazy_commands))

    def get_command(self, ctx, name):
        if name in self.lazy_commands:
            module_name, attribute = self.lazy_commands[name].split(":")
            return getattr(importlib.import_module(module_name), attribute)
        return super().get_command(ctx, name)


def load_config(path: str | Path | None) -> dict:
    """Read a TOML config file into a click ``default_map``.

    Top-level keys apply to the command itself; a table ``[track]`` applies to
    the sub-command ``track``. Keys may use dashes or underscores.
    """
    if path is None:
        return {}
    path = Path(path)
    try:
        with path.open("rb") as handle:
            data = tomllib.load(handle)
    except FileNotFoundError:
        raise HmcpsoError(f"{path}: config file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise HmcpsoError(f"{path}: not valid TOML ({exc})") from None
    return _normalise_keys(data)


def _normalise_keys(data: dict) -> dict:
    return {
        key.replace("-", "_"): _normalise_keys(value) if isinstance(value, dict) else value
        for key, value in data.items()
    }


def configure_logging(verbose: int, quiet: int) -> None:
    """Set the log level from counted ``-v`` / ``-q`` flags (default INFO)."""
    level = logging.INFO + 10 * (quiet - verbose)
    logging.basicConfig(
        level=max(logging.DEBUG, min(logging.CRITICAL, level)),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        datefmt="%H:%M:%S",
        stream=sys.stderr,
    )
    logging.getLogger().setLevel(max(logging.DEBUG, min(logging.CRITICAL, level)))


def common_options(function):
    """Add ``--config``, ``-v`` and ``-q`` to a top-level command or group."""
    function = click.option("-q", "--quiet", count=True, help="Less logging (repeatable).")(function)
    function = click.option("-v", "--verbose", count=True, help="More logging (repeatable).")(function)
    function = click.option(
        "--config",
        type=click.Path(dir_okay=False),
        default=None,
        is_eager=True,
        expose_value=False,
        callback=_config_callback,
        help="TOML file of option defaults ([command] tables for sub-commands).",
    )(function)
    return function


def _config_callback(ctx: click.Context, _param, value):
    if value is not None:
        try:
            ctx.default_map = {**(ctx.default_map or {}), **load_config(value)}
        except HmcpsoError as exc:
            raise click.BadParameter(str(exc)) from None
    return value


def interrupt_on_sigterm() -> None:
    """Let SIGTERM stop a run like Ctrl-C: clean-up runs and a message says what was kept;
    neither signal is lost (:mod:`hmcpso_dist._util.interrupts`)."""
    interrupt_on_signals()


@contextlib.contextmanager
def resume_hint(out):
    """Turn Ctrl-C / SIGTERM during a run writing the result folder ``out`` into one line
    that says how many frames are journaled there and that ``--resume`` continues."""
    try:
        yield
    except KeyboardInterrupt as exc:
        terminated = isinstance(exc, Terminated)
        how = "terminated (SIGTERM)" if terminated else "interrupted"
        journal = Path(out) / "journal"
        if journal.is_dir():
            done = len(list(journal.glob("frame_*.json")))
            kept = (f"{done} finished frame{'' if done == 1 else 's'} journaled in {journal}; "
                    "the same command with --resume continues from there")
        else:
            kept = f"nothing was written to {out}"
        raise Interrupted(f"{how}: {kept}", exit_code=143 if terminated else 130) from None


def run_main(command: click.Command, args=None, prog_name: str | None = None) -> None:
    """Run a click command, turning :class:`HmcpsoError` into one line and exit 2."""
    try:
        command.main(args=args, prog_name=prog_name, standalone_mode=False, auto_envvar_prefix="HMCPSO")
    except Interrupted as exc:
        click.echo(str(exc), err=True)
        sys.exit(exc.exit_code)
    except HmcpsoError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        sys.exit(130)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        click.echo("interrupted", err=True)
        sys.exit(130)


class ProgressLine:
    """A one-line progress display on stderr: frames, frames per second, cost."""

    def __init__(self, stream=None, extra: Callable[[], str] | None = None):
        # sys.stderr when the line is made, not when this module was imported (a test runner may
        # have swapped it for a stream it has closed since).
        self.stream = sys.stderr if stream is None else stream
        self.started = time.perf_counter()
        self.extra = extra
        self._open = False  # a line without its newline is on screen

    def __call__(self, record: FrameRecord, done: int, total: int) -> None:
        elapsed = time.perf_counter() - self.started
        rate = done / elapsed if elapsed > 0 else 0.0
        tail = f"  {self.extra()}" if self.extra else ""
        flags = " init" if record.initialised else (" lost->recovered" if record.lost else "")
        self.stream.write(f"\rframe {done}/{total}  {rate:5.2f} fps  cost {record.cost:.4f}  "
                          f"evals {record.evaluations}{flags}{tail}   ")
        self._open = done != total
        if not self._open:
            self.stream.write("\n")
        self.stream.flush()

    def end(self) -> None:
        """End an unfinished line, so that what is printed next (an error) starts on its own."""
        if self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False

    def __enter__(self) -> ProgressLine:
        return self

    def __exit__(self, *exc) -> None:
        self.end()
