"""Several methods' results on one capture, side by side: their errors, their gaps and their cost.

``hmcpso compare`` (docs/keypoints.md, "`hmcpso compare`") runs the
triangulation baseline and the tracker and hands each method's run here as a
:class:`MethodRun`: the error table ``hmcpso eval`` computes for its folder
(:func:`hmcpso_dist.evaluation.metrics.error_table`, not scored again here),
the frames it gave no answer in, and the seconds it took. This module turns
them into one table: text for the terminal, Markdown for comparison.md, a
dict for comparison.json.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hmcpso_dist.evaluation.metrics import ErrorTable, match_markers
from hmcpso_dist.formats.trc import TrcData

__all__ = ["Gaps", "MethodRun", "comparison_dict", "comparison_markdown", "comparison_text", "find_gaps",
           "has_marker"]


@dataclass(frozen=True)
class Gaps:
    """Where a method gave no answer, over the frames it was asked for.

    Attributes
    ----------
    frames : int
        Frames asked for.
    without_answer : int
        Frames with none of the compared joints (absent from the file or every one missing).
    missing_per_joint : dict of str to int
        Per compared joint, the frames without it.
    """

    frames: int
    without_answer: int
    missing_per_joint: dict[str, int]


@dataclass(frozen=True)
class MethodRun:
    """One method's run for the comparison.

    Attributes
    ----------
    name : str
        The method (``"triangulate"``, ``"track"``): a column of the table.
    folder : Path
        Its result folder.
    wall_s, cpu_s : float
        Seconds from the command's start to its result written: wall clock, and CPU (every
        thread of the process and any child it waited for).
    gaps : Gaps
    errors : ErrorTable or None
        Its errors against the reference (None without one).
    resumed : bool
        The run continued an interrupted one: the seconds are this invocation's alone.
    """

    name: str
    folder: Path
    wall_s: float
    cpu_s: float
    gaps: Gaps
    errors: ErrorTable | None = None
    resumed: bool = False


def has_marker(data: TrcData, name: str) -> bool:
    """Whether ``data`` has the marker ``name`` (matched as the scorer matches names) in at least one frame."""
    pairs = match_markers([name], data.marker_names)
    return bool(pairs) and bool(np.isfinite(data.positions[:, pairs[0][1]]).all(axis=-1).any())


def find_gaps(estimate: TrcData, joints: Sequence[str], frames: Sequence[int]) -> Gaps:
    """The frames of ``frames`` where ``estimate`` lacks the joints.

    Parameters
    ----------
    estimate : TrcData
        A method's markers, ``positions`` ``(n_rows, n_markers, 3)``.
    joints : sequence of str
        The ``n_joints`` compared joints; one the estimate does not name is missing everywhere.
    frames : sequence of int
        The capture frame indices the method was asked for.

    Returns
    -------
    Gaps
    """
    frames = np.asarray(list(frames), dtype=np.int64)
    present = np.zeros((frames.size, len(joints)), dtype=bool)
    _, asked, rows = np.intersect1d(frames, estimate.frame_indices, return_indices=True)
    for i, j in match_markers(list(joints), estimate.marker_names):
        present[asked, i] = np.isfinite(estimate.positions[rows, j]).all(axis=-1)
    return Gaps(frames=int(frames.size), without_answer=int((~present.any(axis=1)).sum()),
                missing_per_joint={name: int((~present[:, i]).sum()) for i, name in enumerate(joints)})


def comparison_dict(runs: Sequence[MethodRun], joints: Sequence[str], context: dict) -> dict:
    """comparison.json: ``context`` (capture, reference, settings), the joints, then each method's figures.

    Per method: ``folder``, ``wall_s``, ``cpu_s``, ``resumed``, ``frames``, ``frames_without_answer``,
    ``missing_per_joint`` and ``eval``, what ``hmcpso eval --json`` prints for its folder (None without a
    reference).
    """
    return {
        **context,
        "joints": list(joints),
        "methods": {
            run.name: {"folder": str(run.folder), "wall_s": run.wall_s, "cpu_s": run.cpu_s, "resumed": run.resumed,
                       "frames": run.gaps.frames, "frames_without_answer": run.gaps.without_answer,
                       "missing_per_joint": run.gaps.missing_per_joint,
                       "eval": run.errors.to_dict() if run.errors is not None else None}
            for run in runs
        },
    }


def _rows(runs: Sequence[MethodRun], joints: Sequence[str]) -> list[tuple[str, list[str]]]:
    """The table's rows: a label and one cell per method."""

    def millimetres(run: MethodRun, name: str) -> str:
        missing = run.gaps.missing_per_joint[name]
        gap = f" ({missing} missing)" if missing else ""  # frames without the joint, where there are any
        if run.errors is None or name not in run.errors.joint_names:
            return "-" + gap
        value = run.errors.joint_mean_mm[run.errors.joint_names.index(name)]
        return ("-" if math.isnan(value) else f"{value:.1f}") + gap

    def mean(run: MethodRun) -> str:
        if run.errors is None or math.isnan(run.errors.mean_mm):
            return "-"
        return f"{run.errors.mean_mm:.1f} +- {run.errors.std_mm:.1f}"

    rows = []
    if any(run.errors is not None for run in runs):
        rows += [(f"{name} mm", [millimetres(run, name) for run in runs]) for name in joints]
        rows.append(("mean +- sd mm", [mean(run) for run in runs]))
        rows.append(("frames scored", [str(int(np.isfinite(run.errors.frame_mean_mm).sum()))
                                       if run.errors is not None else "-" for run in runs]))
    rows.append(("frames without an answer", [f"{run.gaps.without_answer} of {run.gaps.frames}" for run in runs]))
    rows.append(("wall s", [f"{run.wall_s:.1f}" + (" (resumed)" if run.resumed else "") for run in runs]))
    rows.append(("CPU s", [f"{run.cpu_s:.1f}" for run in runs]))
    return rows


def comparison_text(runs: Sequence[MethodRun], joints: Sequence[str]) -> str:
    """The table as aligned text: one row a joint and a figure, one column a method."""
    rows = _rows(runs, joints)
    first = max(len(label) for label, _ in rows)
    widths = [max(len(run.name), *(len(cells[m]) for _, cells in rows)) for m, run in enumerate(runs)]
    lines = ["  ".join([" " * first] + [f"{run.name:>{w}}" for run, w in zip(runs, widths)])]
    lines += ["  ".join([f"{label:<{first}}"] + [f"{cell:>{w}}" for cell, w in zip(cells, widths)])
              for label, cells in rows]
    return "\n".join(lines)


def comparison_markdown(runs: Sequence[MethodRun], joints: Sequence[str], heading: str) -> str:
    """comparison.md: ``heading`` (a paragraph) and the table of :func:`comparison_text` in Markdown."""
    rows = _rows(runs, joints)
    lines = [heading, "", "| | " + " | ".join(run.name for run in runs) + " |",
             "| --- |" + " ---: |" * len(runs)]
    lines += [f"| {label} | " + " | ".join(cells) + " |" for label, cells in rows]
    return "\n".join(lines) + "\n"
