"""`hmcpso compare`: the triangulation baseline and the tracker on one capture, side by side.

Both run in this process, one after the other, as their own commands do
(``hmcpso triangulate``, then ``hmcpso track``), on the same capture, frames and
keypoints; each writes its result folder under OUT::

    OUT/
      triangulate/          what `hmcpso triangulate` writes, and eval.json
      track/                what `hmcpso track` writes, and eval.json
      comparison.json       per method: errors, frames without an answer, wall and CPU seconds
      comparison.md         the same table in Markdown
      error_per_frame.png   each method's mean joint error per frame (with a reference)

Each folder is scored by ``hmcpso eval``'s code
(:func:`hmcpso_dist.commands.eval.evaluate_result`) on one joint set for both:
the twelve limb joints of ``--joints pose2sim``, and Head where both methods
and the reference have it (docs/keypoints.md, "`hmcpso compare`").
"""

from __future__ import annotations

import json
import resource
import sys
import time
from pathlib import Path

import click

from hmcpso_dist.commands.eval import POSE2SIM_JOINTS
from hmcpso_dist.commands.track import output_options, tracker_options
from hmcpso_dist.errors import CaptureError, HmcpsoError

#: The methods in the order they run: the baseline first, since it takes seconds and the tracker minutes.
METHODS = ("triangulate", "track")
COMPARISON_FILES = ("comparison.json", "comparison.md", "error_per_frame.png")


def _reference(truth: Path | None, capture) -> tuple[Path | None, str | None]:
    """The reference TRC and where it came from: ``--truth``, else a synthetic capture's ``gt/joints.trc``."""
    if truth is not None:
        if not truth.is_file():
            what = "a folder" if truth.is_dir() else "no such file"
            raise HmcpsoError(f"--truth {truth}: {what}; expected a reference TRC (e.g. Pose2Sim's keypoints)")
        return truth, "--truth"
    if capture.truth_trc is not None:
        return Path(capture.truth_trc), "capture ground truth"
    return None, None


def _check_reference(truth: Path, frames: range) -> None:
    """Refuse a reference that cannot score this run before minutes of tracking are spent."""
    from hmcpso_dist.evaluation.metrics import match_markers
    from hmcpso_dist.formats.trc import read_trc

    reference = read_trc(truth)  # a file that is not a TRC stops here, one line naming it
    if not match_markers(POSE2SIM_JOINTS, reference.marker_names):
        raise HmcpsoError(f"--truth {truth}: none of the compared joints ({', '.join(POSE2SIM_JOINTS)}) among its "
                          f"markers ({', '.join(reference.marker_names[:6])}...)")
    if not set(frames) & set(reference.frame_indices.tolist()):
        raise HmcpsoError(f"--truth {truth}: no frame in common with frames {frames.start}:{frames.stop} "
                          f"(its frame indices {reference.frame_indices.min()}..{reference.frame_indices.max()})")


def _timed(run) -> tuple[float, float]:
    """Call ``run()``; return its wall and CPU seconds (this process's threads and the children it waited for)."""
    def cpu() -> float:
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        return time.process_time() + children.ru_utime + children.ru_stime

    wall, used = time.perf_counter(), cpu()
    run()
    return time.perf_counter() - wall, cpu() - used


def _joints(markers: dict, reference) -> list[str]:
    """The twelve limb joints, and Head where every method and the reference (when there is one) have it."""
    from hmcpso_dist.evaluation.comparison import has_marker

    with_head = all(has_marker(data, "Head") for data in markers.values())
    if reference is not None:
        with_head = with_head and has_marker(reference, "Head")
    return list(POSE2SIM_JOINTS) + (["Head"] if with_head else [])


@click.command("compare")
@click.argument("capture_path", metavar="CAPTURE", type=click.Path(file_okay=False))
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder to write: OUT/triangulate, OUT/track and the comparison.")
@click.option("--truth", default=None, type=click.Path(path_type=Path), metavar="TRC",  # checked in one line below
              help="Reference TRC (e.g. Pose2Sim's keypoints); default the capture's gt/joints.trc where it has one.")
@tracker_options
@output_options
def command(capture_path, out, truth, **tracker_settings):
    """Triangulate CAPTURE's 2D keypoints and track CAPTURE, then compare the two side by side.

    The baseline is `hmcpso triangulate` with its defaults, the tracker `hmcpso
    track` with the options given (the same --frames for both, the same
    keypoints: the tracker's default evidence scores them). Each writes its
    result folder, OUT/triangulate and OUT/track, as its own command does. Both
    are scored as `hmcpso eval` scores them against --truth (or the capture's
    own ground truth) over the twelve limb joints, and Head where both have
    it. Prints one table (per joint mm, mean +- sd, frames without an answer,
    wall and CPU seconds) and writes it to OUT/comparison.json and
    OUT/comparison.md. With --resume the tracker continues an interrupted run
    and the baseline is made again; the tracker's seconds are then this
    invocation's alone.
    """
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.commands import track, triangulate
    from hmcpso_dist.commands.track import parse_frames
    from hmcpso_dist.evidence.capture_keypoints import CaptureKeypoints
    from hmcpso_dist.results.folder import ResultFolder

    force, resume = tracker_settings["force"], tracker_settings["resume"]
    folders = {name: out / name for name in METHODS}
    # Every refusal before any work: a bad folder, no keypoints or an unusable reference costs nothing.
    ResultFolder.check(folders["triangulate"], force=force or resume)
    ResultFolder.check(folders["track"], force=force, resume=resume)
    with Capture.open(capture_path) as capture:
        frames = parse_frames(tracker_settings["frames_text"], capture.start, capture.stop)
        keypoints = CaptureKeypoints.open(capture.path, [c.name for c in capture.cameras], capture.n_frames,
                                          offsets=capture.offsets)
        if keypoints is None:
            raise CaptureError(f"{capture.path}: the baseline triangulates 2D keypoints and there are none: expected "
                               f"{capture.path / 'pose'}/camXX_json/ (write them with `hmcpso detect CAPTURE`, or "
                               "bring your own: docs/keypoints.md)")
        reference, source = _reference(truth, capture)
    if reference is not None:
        _check_reference(reference, frames)

    context = click.get_current_context()
    seconds = {
        "triangulate": _timed(lambda: context.invoke(
            triangulate.command, capture_path=capture_path, out=folders["triangulate"],
            frames_text=tracker_settings["frames_text"], trc_style=tracker_settings["trc_style"],
            force=force or resume)),
        "track": _timed(lambda: context.invoke(track.command, capture_path=capture_path, out=str(folders["track"]),
                                               **tracker_settings)),
    }
    runs, joints = _score(folders, seconds, reference, frames, resume)
    _write(out, runs, joints, {
        "capture": str(Path(capture_path).resolve()), "truth": str(reference) if reference else None,
        "truth_source": source, "frames": [frames.start, frames.stop], "command": sys.argv,
        "tracker": {k: v for k, v in tracker_settings.items() if k not in ("force", "resume")},
    }, reference)


def _score(folders: dict, seconds: dict, reference: Path | None, frames: range, resume: bool):
    """Each method's :class:`~hmcpso_dist.evaluation.comparison.MethodRun`, scored on one joint set."""
    from hmcpso_dist.commands.eval import evaluate_result, result_markers
    from hmcpso_dist.evaluation.comparison import MethodRun, find_gaps
    from hmcpso_dist.formats.trc import read_trc

    markers = {name: result_markers(folder) for name, folder in folders.items()}
    joints = _joints(markers, read_trc(reference) if reference is not None else None)
    runs = []
    for name, folder in folders.items():
        errors = evaluate_result(folder, reference, joints, plot=False) if reference is not None else None
        wall_s, cpu_s = seconds[name]
        runs.append(MethodRun(name=name, folder=folder, wall_s=wall_s, cpu_s=cpu_s,
                              gaps=find_gaps(markers[name], joints, frames), errors=errors,
                              resumed=resume and name == "track"))
    return runs, joints


def _write(out: Path, runs, joints, context: dict, reference: Path | None) -> None:
    """Print the table; write comparison.json, comparison.md and, with a reference, the per-frame plot."""
    from hmcpso_dist._util.atomic_files import atomic_write_text
    from hmcpso_dist.evaluation.comparison import comparison_dict, comparison_markdown, comparison_text
    from hmcpso_dist.evaluation.figures import line_plot

    against = (f"against {reference} ({context['truth_source']})" if reference is not None
               else "no reference (pass --truth TRC to score the joints)")
    heading = (f"{Path(context['capture']).name}, frames {context['frames'][0]}:{context['frames'][1]}, "
               f"seed {context['tracker']['seed']}; errors {against} over {', '.join(joints)}.")
    for name in COMPARISON_FILES:
        (out / name).unlink(missing_ok=True)  # no file of an earlier comparison stays beside this one's
    atomic_write_text(out / "comparison.json", json.dumps(comparison_dict(runs, joints, context), indent=1))
    atomic_write_text(out / "comparison.md", comparison_markdown(runs, joints, heading))
    if reference is not None:
        line_plot(out / "error_per_frame.png",
                  {run.name: (run.errors.frame_numbers, run.errors.frame_mean_mm) for run in runs},
                  title="mean 3D joint error per frame", xlabel="frame", ylabel="error (mm)")
    click.echo(heading)
    click.echo(comparison_text(runs, joints))
    click.echo(f"-> {out / 'comparison.json'}, {out / 'comparison.md'}")
