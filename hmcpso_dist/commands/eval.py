"""`hmcpso eval`: per-joint and mean 3D errors of a result against a reference TRC."""

from __future__ import annotations

import json
from pathlib import Path

import click

from hmcpso_dist.errors import ResultError

#: The joints with a counterpart in Pose2Sim's keypoints whose definitions agree
#: closely enough to compare (its README: hips differ most, Head is not the head top).
POSE2SIM_JOINTS = ("RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist",
                   "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle")


def evaluate_result(result: Path, truth: Path, joints=None, plot: bool = True):
    """Compare the result's body markers with ``truth``; write eval.json and the per-frame plot.

    The estimate is the body's own 15 markers (Head = top of the head), rebuilt
    from ``poses.csv`` on ``body.toml`` whatever marker set ``joints.trc`` holds
    (:func:`hmcpso_dist.result_export.body_markers`); a folder without them is
    read from ``joints.trc`` as it is.

    Returns
    -------
    hmcpso_dist.metrics.ErrorTable
    """
    from hmcpso_dist.export import atomic_write_text
    from hmcpso_dist.metrics import error_table
    from hmcpso_dist.plots import line_plot
    from hmcpso_dist.result_export import body_markers, load_result

    trc = result / "joints.trc"
    if (result / "poses.csv").is_file() and ((result / "body.toml").is_file() or (result / "run.json").is_file()):
        estimate = body_markers(load_result(result))
    elif trc.is_file():
        estimate = trc
    else:
        raise ResultError(f"{trc}: not found; is {result} a finished result folder?")
    table = error_table(estimate, truth, joints=joints)
    report = {"result": str(result), "truth": str(truth), **table.to_dict()}
    atomic_write_text(result / "eval.json", json.dumps(report, indent=1))
    if plot:
        line_plot(result / "error_per_frame.png", {"mean 3D error": (table.frame_numbers, table.frame_mean_mm)},
                  title=f"3D joint error per frame (mean {table.mean_mm:.1f} mm)", xlabel="frame",
                  ylabel="error (mm)")
    return table


@click.command("eval")
@click.argument("result", type=click.Path(file_okay=False, exists=True, path_type=Path))
@click.option("--truth", required=True, type=click.Path(dir_okay=False, exists=True, path_type=Path),
              help="Reference TRC (a capture's gt/joints.trc, or Pose2Sim keypoints).")
@click.option("--joints", default=None, help="Comma-separated joint names to compare (default: all in common); "
              "'pose2sim' = shoulders, elbows, wrists, hips, knees, ankles.")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as one JSON object.")
def command(result, truth, joints, as_json):
    """Per-joint and mean error (mm) of RESULT/joints.trc against TRUTH.

    Markers are matched by name and frames by Frame#. Writes RESULT/eval.json
    and RESULT/error_per_frame.png (the per-frame curve of the paper's Fig 7).
    """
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
