"""`hmcpso eval`: per-joint and mean 3D errors of a result against a reference TRC, and the
held-out-camera check that needs no reference (:mod:`hmcpso_dist.evaluation.heldout`)."""

from __future__ import annotations

import json
from pathlib import Path

import click

from hmcpso_dist.errors import HmcpsoError, ResultError

#: The joints with a counterpart in Pose2Sim's keypoints whose definitions agree
#: closely enough to compare (its README: hips differ most, Head is not the head top).
POSE2SIM_JOINTS = ("RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist",
                   "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle")


def result_markers(result: Path):
    """The markers a result is scored on.

    A tracked result's are the body's own 15 markers (Head = top of the head),
    rebuilt from ``poses.csv`` on ``body.toml`` whatever marker set
    ``joints.trc`` holds (:func:`hmcpso_dist.results.export.body_markers`); a
    folder without them (``hmcpso triangulate``'s) is read from ``joints.trc``
    as it is.

    Returns
    -------
    hmcpso_dist.formats.trc.TrcData
        ``positions`` ``(n_frames, n_markers, 3)``, metres; NaN where missing.
    """
    from hmcpso_dist.formats.trc import read_trc
    from hmcpso_dist.results.export import body_markers, load_result

    trc = result / "joints.trc"
    if (result / "poses.csv").is_file() and ((result / "body.toml").is_file() or (result / "run.json").is_file()):
        return body_markers(load_result(result))
    if trc.is_file():
        return read_trc(trc)
    raise ResultError(f"{trc}: not found; is {result} a finished result folder?")


def evaluate_result(result: Path, truth: Path, joints=None, plot: bool = True):
    """Compare the result's markers (:func:`result_markers`) with ``truth``; write eval.json and the per-frame plot.

    Returns
    -------
    hmcpso_dist.evaluation.metrics.ErrorTable
    """
    from hmcpso_dist._util.atomic_files import atomic_write_text
    from hmcpso_dist.evaluation.figures import line_plot
    from hmcpso_dist.evaluation.metrics import error_table

    table = error_table(result_markers(result), truth, joints=joints)
    report = {"result": str(result), "truth": str(truth), **table.to_dict()}
    atomic_write_text(result / "eval.json", json.dumps(report, indent=1))
    if plot:
        line_plot(result / "error_per_frame.png", {"mean 3D error": (table.frame_numbers, table.frame_mean_mm)},
                  title=f"3D joint error per frame (mean {table.mean_mm:.1f} mm)", xlabel="frame",
                  ylabel="error (mm)")
    return table


def parse_cameras(text: str | None, cameras) -> list[int] | None:
    """``--cameras cam01,3``: camera names or 1-based numbers -> indices (None: all)."""
    if not text:
        return None
    names = [c.name for c in cameras]
    out = []
    for item in (t.strip() for t in text.split(",")):
        if not item:
            continue
        if item in names:
            out.append(names.index(item))
        elif item.isdigit() and 1 <= int(item) <= len(names):
            out.append(int(item) - 1)
        else:
            raise HmcpsoError(f"--cameras: {item!r} is neither a camera of the capture ({', '.join(names)}) "
                              f"nor a number 1..{len(names)}")
    return sorted(set(out))


def heldout_command(result: Path, capture_path: Path | None, frames_text: str | None, cameras_text: str | None,
                    force: bool, as_json: bool) -> None:
    """``hmcpso eval RESULT --heldout-camera``: see :func:`hmcpso_dist.evaluation.heldout.heldout_check`."""
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.commands.cli_support import ProgressLine
    from hmcpso_dist.commands.track import parse_frames
    from hmcpso_dist.evaluation.heldout import HELDOUT_JSON, capture_of, format_report, heldout_check, read_result

    if (result / HELDOUT_JSON).exists() and not force:
        raise HmcpsoError(f"{result / HELDOUT_JSON}: already exists (pass --force to replace it)")
    run = read_result(result)
    capture_path = capture_of(run, capture_path)
    with Capture.open(capture_path) as capture:
        frames = None
        if frames_text:
            frames = parse_frames(frames_text, int(run.frames.min()), int(run.frames.max()) + 1)
        leave_out = parse_cameras(cameras_text, capture.cameras)

        def progress(name):
            return ProgressLine(extra=lambda: f"without {name}")

        report = heldout_check(result, capture, frames=frames, leave_out=leave_out, force=force,
                               progress=None if as_json else progress)
    if as_json:
        click.echo(json.dumps(report))
    else:
        click.echo(format_report(report))
        click.echo(f"-> {result / HELDOUT_JSON}")


@click.command("eval")
@click.argument("result", type=click.Path(file_okay=False, exists=True, path_type=Path))
@click.option("--truth", default=None, type=click.Path(dir_okay=False, exists=True, path_type=Path),
              help="Reference TRC (a capture's gt/joints.trc, or Pose2Sim keypoints).")
@click.option("--joints", default=None, help="Comma-separated joint names to compare (default: all in common); "
              "'pose2sim' = shoulders, elbows, wrists, hips, knees, ankles.")
@click.option("--heldout-camera", "heldout", is_flag=True,
              help="No reference needed: re-track without each camera in turn and report, in the camera left "
                   "out, the model's silhouette IoU and, where the capture has them, its keypoint reprojection "
                   "error (px) and person-mask IoU (writes RESULT/heldout.json).")
@click.option("--capture", "capture_path", default=None, type=click.Path(file_okay=False, path_type=Path),
              help="With --heldout-camera: the capture (default: the one run.json names).")
@click.option("--frames", "frames_text", default=None, metavar="A:B",
              help="With --heldout-camera: check only these frames (B exclusive; within the result's).")
@click.option("--cameras", "cameras_text", default=None, metavar="NAME|N,...",
              help="With --heldout-camera: hold out only these cameras (names or 1-based numbers).")
@click.option("--force", is_flag=True, help="With --heldout-camera: replace heldout.json and its re-tracks.")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as one JSON object.")
def command(result, truth, joints, heldout, capture_path, frames_text, cameras_text, force, as_json):
    """Per-joint and mean error (mm) of RESULT's body markers against TRUTH, or,
    with --heldout-camera, the held-out-camera check that needs no reference.

    The markers scored are the body's own 15, rebuilt from poses.csv and
    body.toml whatever set joints.trc holds (joints.trc itself when the result
    has no poses.csv). Markers are matched by name and frames by Frame#. Writes RESULT/eval.json
    and RESULT/error_per_frame.png (the per-frame curve of the paper's Fig 7).

    --heldout-camera tracks the capture again with every camera but one (the
    result's settings and body.toml), for each camera in turn, and reports the
    IoU of the re-tracked model's silhouette against the silhouette that camera
    observed (mean, median, min over frames), beside the result's own per-frame
    cost. With keypoints in the capture (pose/), it also reports the distance
    of the re-tracked model's keypoint markers, projected into the camera left
    out, to that camera's detections of confidence >= 0.5 (median, 90th
    percentile, per keypoint, px); the re-track reads the other cameras'
    keypoints only. With person masks (masks/), the IoU against the mask
    beside the one against the subtracted silhouette. The re-tracks go to
    RESULT/heldout/, the report to RESULT/heldout.json (docs/formats.md).
    """
    if truth is None and not heldout:
        raise HmcpsoError("eval: give --truth TRC (a reference) or --heldout-camera (no reference needed)")
    if not heldout and any(v is not None for v in (capture_path, frames_text, cameras_text)):
        raise HmcpsoError("eval: --capture, --frames and --cameras go with --heldout-camera")
    if heldout:
        heldout_command(result, capture_path, frames_text, cameras_text, force, as_json and truth is None)
        if truth is None:
            return
    if joints == "pose2sim":
        joints = POSE2SIM_JOINTS
    elif joints:
        joints = [name.strip() for name in joints.split(",") if name.strip()]
    table = evaluate_result(result, truth, joints)
    if as_json:
        click.echo(json.dumps(table.to_dict()))
    else:
        click.echo(table.format())
        click.echo(f"mean 3D error {table.mean_mm:.1f} +- {table.std_mm:.1f} mm over "
                   f"{table.frame_numbers.size} frames -> {result / 'eval.json'}")
