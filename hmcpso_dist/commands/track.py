"""`hmcpso track`: track a capture in one process."""

from __future__ import annotations

import sys

import click

from hmcpso_dist.commands.cli_support import ProgressLine, interrupt_on_sigterm, resume_hint
from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.imaging.map_scales import DEFAULT_MAP_SCALE, MAP_SCALES
from hmcpso_dist.imaging.person_masks import DEFAULT_SILHOUETTES, SILHOUETTE_SOURCES
from hmcpso_dist.likelihood.keypoint_term import DEFAULT_EVIDENCE, DEFAULT_KEYPOINT_WEIGHT, EVIDENCE_MODES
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


#: What `hmcpso track` and `hmcpso-master` score a pose with unless told: the 2D keypoints wherever the
#: capture has them, the paper's silhouettes and edges alone wherever it has none (so a capture without
#: pose/ tracks exactly as before). TrackerConfig keeps "silhouettes", the paper's configuration, which
#: the experiments use. Chosen by measurement: docs/method.md, 5b, "The default".
COMMAND_EVIDENCE = "auto"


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
        click.option("--evidence", type=click.Choice(list(EVIDENCE_MODES)), default=COMMAND_EVIDENCE,
                     show_default=True,
                     help="What scores a pose: silhouettes (the paper's silhouette + edge terms alone), all "
                          "(those + the 2D keypoint term), keypoints (the keypoint term, silhouettes at a "
                          "tenth), auto (all on a frame with keypoints, else silhouettes: a capture without "
                          "pose/ is tracked with the silhouettes alone); docs/method.md."),
        click.option("--keypoint-weight", type=click.FloatRange(min=0.0, min_open=True), default=DEFAULT_KEYPOINT_WEIGHT,
                     show_default=True,
                     help="w, the keypoint term's weight against BiS+E (docs/method.md, 5b: chosen on synthetic "
                          "renders; 2 was 2 mm nearer the reference on the real balancing capture and 3 mm "
                          "further on a rendered random body)."),
        click.option("--silhouettes", type=click.Choice(list(SILHOUETTE_SOURCES)), default=DEFAULT_SILHOUETTES,
                     show_default=True,
                     help="Each view's silhouette: subtracted (background subtraction), learned (the capture's "
                          "person mask, masks/camXX/NNNNNN.png, where the frame has one), joined (the mask plus "
                          "the subtraction's pixels just around it); without a mask, the subtraction."),
        click.option("--map-scale", type=click.Choice(list(MAP_SCALES)), default=DEFAULT_MAP_SCALE,
                     show_default=True,
                     help="Working resolution of the background subtraction: sensor (long side at most 1000 "
                          "px) or subject (reduced further while the capture volume stays 250 px tall in each "
                          "view: faster on HD footage of a near subject; docs/method.md)."),
        click.option("--frames", "frames_text", default=None, metavar="A:B",
                     help="Frame indices to track (B exclusive)."),
        click.option("--body", "body_path", type=click.Path(dir_okay=False), default=None, metavar="BODY.toml",
                     help="Track with this body (e.g. a result's body.toml) instead of calibrating one."),
        click.option("--calibrate/--no-calibrate", default=None,
                     help="Fit the subject's body to the capture's silhouettes before tracking (docs/body.md); "
                          "--no-calibrate tracks with the capture's stated body (height or [body] table). "
                          "Default: calibrate, unless the run scores 2D keypoints (the fit then made the "
                          "track worse; docs/body.md)."),
        click.option("--follow-subject/--no-follow-subject", default=True, show_default=True,
                     help="With 2D keypoints, take each camera's person nearest the tracked body of the frame "
                          "before (for another person in view whom the detector may pick; docs/keypoints.md); "
                          "--no-follow-subject chooses by the cameras' agreement alone."),
        click.option("--keypoint-bones", is_flag=True,
                     help="Calibrating with 2D keypoints, take the bone lengths and widths from them "
                          "triangulated (the shape search then fits only the rest; docs/body.md, 'From "
                          "keypoints'). Off by default: a detector's joints are its own definition."),
        click.option("--keypoint-offsets", is_flag=True,
                     help="With 2D keypoints, measure where the detector's points sit from the body's over the "
                          "calibration window, record them in body.toml and score the keypoints there "
                          "(docs/body.md, 'Keypoint definitions')."),
        click.option("--shape-search/--no-shape-search", default=True, show_default=True,
                     help="Calibrating, search the body's shape against the silhouettes (docs/body.md); "
                          "--no-shape-search keeps what the keypoints do not give as the capture states it."),
        click.option("--calibration-frames", type=click.IntRange(min=2), default=40, show_default=True,
                     help="Frames the calibration follows (from the first tracked frame) to choose key frames."),
        click.option("--calibration-stride", type=click.IntRange(min=1), default=1, show_default=True,
                     help="Follow every Nth frame of those only (faster; docs/body.md, \"Budget\", measures it)."),
        click.option("--force", is_flag=True, help="Replace an existing result."),
        click.option("--resume", is_flag=True, help="Continue an interrupted run from its journal."),
    ]):
        function = option(function)
    return function


def output_options(function):
    """The result-file settings of `hmcpso track`: marker set and TRC frame numbering."""
    from hmcpso_dist.body.markers import DEFAULT_MARKER_SET, MARKER_SETS
    from hmcpso_dist.formats.trc import DEFAULT_TRC_STYLE, TRC_STYLES

    function = click.option("--trc-style", type=click.Choice(list(TRC_STYLES)), default=DEFAULT_TRC_STYLE,
                            show_default=True,
                            help="joints.trc frame numbering: Pose2Sim 0.10 (Frame# and Time from 0) or "
                                 "Pose2Sim 0.8 (Frame# from 1, Time = Frame#/rate).")(function)
    return click.option("--markers", "marker_set", type=click.Choice(list(MARKER_SETS)),
                        default=DEFAULT_MARKER_SET, show_default=True,
                        help="joints.trc markers: Pose2Sim's HALPE_26 names (scaling and IK accept them "
                             "as they are) or the body's 15 joints.")(function)


def should_calibrate(calibrate: bool | None, keypoints) -> bool:
    """``--calibrate``'s value, or its default: calibrate unless the run scores 2D keypoints.

    With keypoints the silhouette calibration moved the track away from the joints: on the real
    balancing capture 59.8 mm against 50.2 with the stated body, on a random-body render 25.1
    against 24.7 (docs/body.md, "With keypoints").
    """
    if calibrate is not None:
        return calibrate
    if keypoints is not None:
        say("the capture has 2D keypoints: tracking with its stated body (--calibrate fits it to the silhouettes)")
        return False
    return True


def make_config(algorithm: str, seed: int, particles: int, subswarms: int, iterations: int,
                fitness_kind: str, evidence: str = DEFAULT_EVIDENCE,
                silhouettes: str = DEFAULT_SILHOUETTES,
                keypoint_weight: float = DEFAULT_KEYPOINT_WEIGHT, map_scale: str = DEFAULT_MAP_SCALE) -> TrackerConfig:
    try:
        return TrackerConfig(algorithm=algorithm, seed=seed, particles=particles, subswarms=subswarms,
                             iterations=iterations, fitness=fitness_kind, evidence=evidence,
                             silhouettes=silhouettes, keypoint_weight=keypoint_weight, map_scale=map_scale)
    except ValueError as exc:
        raise HmcpsoError(str(exc)) from None


def say(message: str) -> None:
    """A progress line of the calibration on stderr."""
    click.echo(message, err=True)


@click.command("track")
@click.argument("capture_path", metavar="CAPTURE", type=click.Path(file_okay=False))
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="Result folder to write.")
@click.option("--algorithm", type=click.Choice(ALGORITHMS), default="hmcpso", show_default=True)
@tracker_options
@output_options
def command(capture_path, out, algorithm, seed, particles, subswarms, iterations, fitness_kind, evidence,
            keypoint_weight, silhouettes, map_scale, frames_text, body_path, calibrate, follow_subject, keypoint_bones,
            keypoint_offsets, shape_search, calibration_frames, calibration_stride, force, resume, marker_set,
            trc_style):
    """Track CAPTURE in this process and write the result folder OUT.

    Writes OUT/joints.trc (Pose2Sim TRC), OUT/poses.csv, OUT/body.toml (the body
    tracked with) and OUT/run.json, and journals every frame in OUT/journal so
    that --resume can continue.
    """
    from hmcpso_dist.bodyfit.settings import ShapeFitSettings
    from hmcpso_dist.bodyfit.shape_fit import resolve_body
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.evidence.subject_keypoints import open_subject_keypoints
    from hmcpso_dist.results.folder import ResultFolder
    from hmcpso_dist.trackers.loop import capture_masks, track

    interrupt_on_sigterm()
    config = make_config(algorithm, seed, particles, subswarms, iterations, fitness_kind, evidence, silhouettes,
                         keypoint_weight, map_scale)
    ResultFolder.check(out, force=force, resume=resume)  # a bad OUT is refused before any decoding
    with resume_hint(out), Capture.open(capture_path) as capture, ProgressLine() as progress:
        frames = parse_frames(frames_text, capture.start, capture.stop)
        keypoints = open_subject_keypoints(capture, config.evidence, follow_subject)
        capture_masks(capture, config.silhouettes)  # a missing or malformed masks/ is refused before calibrating
        body, calibration, start_pose = resolve_body(
            capture, config, out, body_path=body_path, calibrate=should_calibrate(calibrate, keypoints),
            frames=frames, resume=resume,
            progress=say, settings=ShapeFitSettings(window=calibration_frames, follow_stride=calibration_stride),
            keypoints=keypoints if keypoint_bones else None, shape_search=shape_search,
            definitions=keypoints if keypoint_offsets else None)
        summary = track(capture, config, out, frames=frames, force=force, resume=resume, body=body,
                        start_pose=start_pose, progress=progress, keypoints=keypoints,
                        run_record={"command": sys.argv, "calibration": calibration, "markers": marker_set,
                                  "trc_style": trc_style})
    n = summary.n_frames
    click.echo(f"tracked {n} frames with {algorithm} in {summary.wall_s:.1f} s -> {out}")
