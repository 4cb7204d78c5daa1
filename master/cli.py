"""Entry point of `hmcpso-master` (also ``python -m master.cli``).

Every option may also come from an ``HMCPSO_*`` environment variable
(``HMCPSO_CAPTURE``, ``HMCPSO_OUT``, ``HMCPSO_BIND``, ``HMCPSO_EXPECT_WORKERS``,
``HMCPSO_KEYS``, ...) or a ``--config`` TOML file, so a container needs no flags.
"""

from __future__ import annotations

import os

# One BLAS thread per process: a worker runs one sub-swarm of a few particles at a time, and
# OpenBLAS's own threads would only contend with the other workers for the same cores.
# Set before numpy is first imported; a value in the environment wins.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import contextlib
import logging
import sys
import tempfile
from dataclasses import dataclass

import click

from hmcpso_dist.commands.cli_support import (
    common_options,
    configure_logging,
    interrupt_on_sigterm,
    resume_hint,
    run_main,
)
from hmcpso_dist.commands.track import make_config, output_options, parse_frames, tracker_options
from hmcpso_dist.trackers.config import PSO_FAMILY

log = logging.getLogger("hmcpso.master")

DEFAULT_BIND = "tcp://127.0.0.1:5750"  # = master.server.DEFAULT_BIND (not imported: keeps --help light)
DEFAULT_SPOT_CHECK = 1.0  # = master.reevaluation.DEFAULT_SPOT_CHECK (tests/master/test_spot_checks.py)


class HexKey(click.ParamType):
    """``--spot-check-key``: 1 to 64 bytes in hex."""

    name = "HEX"

    def convert(self, value, param, ctx):
        if isinstance(value, bytes):
            return value
        try:
            key = bytes.fromhex(str(value))
        except ValueError:
            self.fail(f"{value!r} is not hex", param, ctx)
        if not 1 <= len(key) <= 64:
            self.fail(f"{len(key)} bytes: expected 1 to 64", param, ctx)
        return key


class LocalWorkersType(click.ParamType):
    """``--local``: a worker count >= 1, or ``auto``."""

    name = "N|auto"

    def convert(self, value, param, ctx):
        if isinstance(value, int) or str(value).strip().lower() == "auto":
            return value if isinstance(value, int) else "auto"
        try:
            count = int(value)
        except ValueError:
            self.fail(f"{value!r} is neither a worker count nor 'auto'", param, ctx)
        if count < 1:
            self.fail(f"{count} workers: at least 1", param, ctx)
        return count


@click.command("hmcpso-master", context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("capture_path", metavar="CAPTURE", type=click.Path(file_okay=False), envvar="HMCPSO_CAPTURE")
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Result folder to write.")
@click.option("--local", "local", type=LocalWorkersType(), default=None, is_flag=False, flag_value="auto",
              metavar="N|auto", help="Start N workers on this machine (and stop them at the end); auto, or "
                                     "--local alone: as many as suit this machine's cores (master.local).")
@click.option("--expect-workers", type=click.IntRange(min=1), default=None, metavar="N",
              help="Wait for N workers to join before the first frame.")
@click.option("--bind", default=DEFAULT_BIND, show_default=True, metavar="tcp://ADDR:PORT",
              help="Where to listen (port 0: any free port). A non-loopback address needs --keys or --insecure.")
@click.option("--algorithm", type=click.Choice(PSO_FAMILY), default="hmcpso", show_default=True)
@tracker_options
@output_options
@click.option("--keys", type=click.Path(file_okay=False), default=None, metavar="DIR",
              help="CURVE keys of `hmcpso keys generate DIR`: only workers in DIR/workers/*.key may join.")
@click.option("--insecure", is_flag=True,
              help="Allow a non-loopback bind without keys (anyone may join); with --local, skip the run's "
                   "own CURVE keys (any local process may join).")
@click.option("--heartbeat-timeout", type=click.FloatRange(min=0.05), default=2.0, show_default=True,
              help="A worker whose connection is silent this long (s) is lost.")
@click.option("--stall-timeout", type=click.FloatRange(min=0.1), default=60.0, show_default=True,
              help="A worker that owes a report and sends nothing this long (s) is lost.")
@click.option("--join-timeout", type=click.FloatRange(min=0.1), default=60.0, show_default=True,
              help="How long (s) to wait for the expected workers.")
@click.option("--prefetch/--no-prefetch", default=True, show_default=True,
              help="Build the next frame's maps in a child process while the current frame is searched.")
@click.option("--report-every", type=click.IntRange(min=1), default=None, metavar="N",
              help="Iterations a worker runs between two reports [10]. The poses do not depend on it.")
@click.option("--map-codec", type=click.Choice(["auto", "up-zlib", "raw"]), default="auto", show_default=True,
              help="How each view's box of the maps travels to the workers: compressed (up-zlib), or as it "
                   "is (raw: less master CPU, ~5x the bytes); auto = raw for --local, else up-zlib. The "
                   "poses do not depend on it.")
@click.option("--spot-check", type=click.FloatRange(0.0, 1.0), default=DEFAULT_SPOT_CHECK, show_default=True,
              metavar="FRACTION",
              help="Fraction of the workers' reports whose bests the master re-evaluates when they become the "
                   "sub-swarms' best (a seeded, keyed sample); every stage's winner always is. 1: every "
                   "report. Not used with the run's own --local workers, which are not re-evaluated. The poses "
                   "do not depend on it.")
@click.option("--spot-check-key", type=HexKey(), default=None,
              help="The spot check's secret key, hex (default: a fresh one; run.json records it): the same key "
                   "and seed draw the same reports.")
@common_options
def command(capture_path, out, local, expect_workers, bind, algorithm, seed, particles, subswarms, iterations,
            fitness_kind, evidence, keypoint_weight, silhouettes, map_scale, frames_text, body_path, calibrate,
            follow_subject, keypoint_bones, keypoint_offsets, shape_search, calibration_frames, calibration_stride,
            force, resume, marker_set, trc_style, keys, insecure, heartbeat_timeout, stall_timeout, join_timeout,
            prefetch, report_every, map_codec, spot_check, spot_check_key, verbose, quiet):
    """Track CAPTURE with sub-swarm workers and write the result folder OUT.

    OUT holds the files `hmcpso track` writes (joints.trc, poses.csv, body.toml,
    run.json, journal/). The poses are identical to `hmcpso track` with the same settings and seed,
    whatever the number of workers and whatever fails on the way.
    """
    configure_logging(verbose, quiet)
    if (local is None) == (expect_workers is None):
        raise click.UsageError("give exactly one of --local N and --expect-workers N")
    interrupt_on_sigterm()
    config = make_config(algorithm, seed, particles, subswarms, iterations, fitness_kind, evidence, silhouettes,
                         keypoint_weight, map_scale)

    from hmcpso_dist._util.threads import usable_cores
    from hmcpso_dist.bodyfit.settings import ShapeFitSettings
    from hmcpso_dist.bodyfit.shape_fit import resolve_body
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.commands.track import say, should_calibrate
    from hmcpso_dist.evidence.subject_keypoints import open_subject_keypoints
    from hmcpso_dist.results.folder import ResultFolder
    from hmcpso_dist.trackers.loop import capture_masks
    from master.local import auto_split
    from master.runtime import WorkerRuntime

    ResultFolder.check(out, force=force, resume=resume)  # a bad OUT is refused before workers start
    with resume_hint(out), Capture.open(capture_path) as capture, contextlib.ExitStack() as stack:
        frames = parse_frames(frames_text, capture.start, capture.stop)
        keypoints = open_subject_keypoints(capture, config.evidence, follow_subject)
        capture_masks(capture, config.silhouettes)  # a missing or malformed masks/ is refused before calibrating
        # With the run's own keys only the workers started here can join: their reports are checked,
        # but not re-evaluated (master.reevaluation); any other worker's are spot-checked.
        own_workers_only = keys is None and local is not None and not insecure
        master_subswarms = 0
        if local == "auto":
            cores = usable_cores()
            local, master_subswarms = auto_split(config.stage_subswarms, cores)
            log.info("--local auto: %d workers for %d cores (the master runs %d sub-swarm(s) too)", local,
                     cores, master_subswarms)
        keys = stack.enter_context(run_keys(keys, own_workers_only))
        settings = RunnerSettings(local=local, expect_workers=expect_workers, keys=keys, insecure=insecure,
                                  heartbeat_timeout=heartbeat_timeout, stall_timeout=stall_timeout,
                                  join_timeout=join_timeout, prefetch=prefetch, report_every=report_every,
                                  reevaluate=not own_workers_only, spot_check=spot_check,
                                  spot_check_key=spot_check_key, master_subswarms=master_subswarms,
                                  quiet_workers=verbose == 0, map_codec=resolve_map_codec(map_codec, local))
        run_json = {"command": sys.argv, "calibration": None, "markers": marker_set, "trc_style": trc_style}
        # The workers start when there is work for them: the calibration's (which they share), else the track's.
        runtime = stack.enter_context(WorkerRuntime(capture, config, bind, settings, run_json, keypoints))
        body, calibration, start_pose = resolve_body(
            capture, config, out, body_path=body_path, calibrate=should_calibrate(calibrate, keypoints),
            frames=frames, resume=resume,
            progress=say, settings=ShapeFitSettings(window=calibration_frames, follow_stride=calibration_stride),
            keypoints=keypoints if keypoint_bones else None, shape_search=shape_search,
            definitions=keypoints if keypoint_offsets else None, fit_with=runtime.calibrate,
            window_runner=runtime.window_runner)
        run_json["calibration"] = calibration
        summary = runtime.track(out, body=body, start_pose=start_pose, frames=frames, force=force, resume=resume)
        runner, server = runtime.runner, runtime.server
    drops = server.drop_summary()
    click.echo(f"tracked {summary.n_frames} frames with {algorithm} over workers in {summary.wall_s:.1f} s "
               f"({runner.pool.joined} joined, {runner.pool.lost} lost, {sum(drops.values())} messages dropped) "
               f"-> {out}")


@dataclass(frozen=True)
class RunnerSettings:
    """The options of `hmcpso-master` that set up its workers and its runner (see the command's help)."""

    local: int | None
    expect_workers: int | None
    keys: str | None
    insecure: bool
    heartbeat_timeout: float
    stall_timeout: float
    join_timeout: float
    prefetch: bool
    report_every: int | None
    reevaluate: bool
    master_subswarms: int
    quiet_workers: bool
    map_codec: str
    spot_check: float = DEFAULT_SPOT_CHECK
    spot_check_key: bytes | None = None


def resolve_map_codec(choice: str, local: int | None) -> str:
    """``--map-codec auto``: the boxes as they are to this machine's own workers (loopback is
    fast; compressing costs the master CPU the workers share), compressed to any other."""
    if choice != "auto":
        return choice
    return "raw" if local else "up-zlib"


def track_over_workers(capture, config, out, bind: str, settings: RunnerSettings, *, body, start_pose, frames,
                       force: bool, resume: bool, run_json: dict, keypoints=None):
    """Bind the server, start the local workers (if any) and the maps source, and ``track()`` with a
    :class:`~master.runner.DistributedRunner` (:class:`master.runtime.WorkerRuntime`); everything is
    closed again, whatever happens.

    ``keypoints``: the 2D keypoints' provider (``keypoints_for(frame) -> (n_cams, K, 3) | None``),
    whose keypoints travel to the workers with each frame's maps.

    Returns
    -------
    (TrackSummary, DistributedRunner, MasterServer)
    """
    from master.runtime import WorkerRuntime

    with WorkerRuntime(capture, config, bind, settings, run_json, keypoints) as runtime:
        summary = runtime.track(out, body=body, start_pose=start_pose, frames=frames, force=force, resume=resume)
    return summary, runtime.runner, runtime.server


@contextlib.contextmanager
def run_keys(keys, ephemeral: bool):
    """The key folder of the run: ``keys`` when given; else, for ``--local`` (``ephemeral``), a fresh
    CURVE pair for the master and one for its own workers in a private temporary folder (mode 0700,
    secrets 0600), removed when the run ends, so no other process that cannot read it may join;
    else None (no CURVE)."""
    if keys is not None or not ephemeral:
        yield keys
        return
    from hmcpso_dist.commands.keys import generate_keys

    with tempfile.TemporaryDirectory(prefix="hmcpso-run-keys-") as folder:  # mkdtemp: mode 0700
        generate_keys(folder)
        log.info("--local: CURVE with keys made for this run only (pass --insecure to go without)")
        yield folder


def main(args=None) -> None:
    """Console-script entry point."""
    run_main(command, args=args, prog_name="hmcpso-master")


if __name__ == "__main__":
    main()
