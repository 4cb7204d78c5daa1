"""`hmcpso bench calibration`: the body calibration's budget against its effect.

Runs the shape calibration alone (:func:`~hmcpso_dist.bodyfit.shape_fit.fit_shape`,
no tracking after it) on one capture at a series of budgets
(:class:`~hmcpso_dist.bodyfit.settings.ShapeFitSettings`: :data:`LADDER`, or
as given), and prints per budget: the fitness evaluations, the seconds
(follow pass and shape search), and how far the fitted body's segment lengths and hip and shoulder widths
(:func:`~hmcpso_dist.body.shape.segment_lengths`) are from the first budget's
body and, on a synthetic capture, from the true body (``gt/body.toml``), in mm.
docs/body.md ("Calibration") quotes the curve and the budget it chose.

Budgets that share a calibration window and a key-frame count share one
follow pass (its poses and key frames depend on nothing else): it is run once
and its seconds and evaluations are counted in every such budget, so each row
reads as a calibration of its own. Everything is seeded from ``--seed``, as
``hmcpso track --seed`` seeds its calibration, so a budget gives the same body
on every run.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import click
import numpy as np

from hmcpso_dist.bench.report import machine_description

#: The default budget: window 40, 6 key frames, 2 rounds of an 8 x 8 shape PSO
#: with an 8 x 5 inner search, one pose pass a round (stated in full, so that the
#: ladder does not move if the defaults do).
FORMER = {"rounds": 2, "pose_passes": 1}

#: The budgets measured by default, reference first: the default budget, then
#: one dimension changed at a time, up ("rounds3", "shape12x12", "inner12x8":
#: does the body still move with more search?) and down (docs/body.md, "Budget").
LADDER: dict[str, dict[str, int]] = {
    "rounds2": FORMER,
    "rounds3": {**FORMER, "rounds": 3},
    "rounds1": {**FORMER, "rounds": 1},
    "rounds1_passes2": {"rounds": 1, "pose_passes": 2},
    "shape12x12": {**FORMER, "particles": 12, "iterations": 12},
    "shape6x6": {**FORMER, "particles": 6, "iterations": 6},
    "shape4x4": {**FORMER, "particles": 4, "iterations": 4},
    "inner12x8": {**FORMER, "inner_particles": 12, "inner_iterations": 8},
    "inner6x3": {**FORMER, "inner_particles": 6, "inner_iterations": 3},
    "keys4": {**FORMER, "key_frames": 4},
    "window20": {**FORMER, "window": 20},
    "window10": {**FORMER, "window": 10},
}


def parse_budget(text: str):
    """A budget named in :data:`LADDER`, or ``name:key=value,key=value`` over the default settings.

    Returns
    -------
    (str, ShapeFitSettings)
    """
    from hmcpso_dist.bodyfit.settings import ShapeFitSettings

    if text in LADDER:
        return text, dataclasses.replace(ShapeFitSettings(), **LADDER[text])
    name, _, spec = text.partition(":")
    if not spec:
        raise click.BadParameter(f"{text!r} is neither a budget of {', '.join(LADDER)} nor NAME:KEY=VALUE,...")
    fields = {f.name: f.type for f in dataclasses.fields(ShapeFitSettings)}
    changes = {}
    for item in spec.split(","):
        key, _, value = item.partition("=")
        if key not in fields:
            raise click.BadParameter(f"{key!r} is no calibration setting (known: {', '.join(fields)})")
        try:
            changes[key] = int(value) if fields[key] == "int" else float(value)
        except ValueError:
            raise click.BadParameter(f"{item!r}: {value!r} is not a number") from None
    return name, dataclasses.replace(ShapeFitSettings(), **changes)


def body_distance_mm(lengths: dict[str, float], reference: dict[str, float]) -> tuple[float, float]:
    """The largest and the mean absolute difference of two bodies' measurable lengths, mm.

    Parameters
    ----------
    lengths, reference : dict of str to float
        :func:`~hmcpso_dist.body.shape.segment_lengths` of two bodies, m.

    Returns
    -------
    (float, float)
        max and mean over the keys of ``|lengths - reference|``, mm.
    """
    differences = np.array([abs(lengths[key] - reference[key]) for key in reference]) * 1000.0
    return float(differences.max()), float(differences.mean())


def measure(capture_path, budgets, seed: int = 1, frames: str | None = None, iterations: int = 30,
            progress=lambda message: None) -> dict:
    """Calibrate ``capture_path`` at every budget; the figures of the module docstring.

    Parameters
    ----------
    capture_path : str or Path
    budgets : sequence of (str, ShapeFitSettings)
        The first is the reference the others are compared with.
    seed : int
        The tracker's seed, as ``hmcpso track --seed``.
    frames : str, optional
        ``A:B``, the frames a track would cover (the window is their start).
    iterations : int
        The tracker's iterations per stage (as ``hmcpso track --iterations``),
        which the follow pass and the pose step run.
    progress : callable
        ``progress(message)`` as the calibration goes.

    Returns
    -------
    dict
        ``capture``, ``seed``, ``machine`` and ``budgets``: one dict per budget
        (its name, settings, figures and fitted lengths in m).
    """
    from hmcpso_dist.body.layouts import layout_by_name
    from hmcpso_dist.body.shape import BodySpec, segment_lengths
    from hmcpso_dist.bodyfit.key_frames import follow_window
    from hmcpso_dist.bodyfit.shape_fit import fit_shape, start_body
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.commands.track import parse_frames
    from hmcpso_dist.trackers.config import TrackerConfig

    config = TrackerConfig(seed=seed, iterations=iterations, evidence="silhouettes")
    truth_path = Path(capture_path) / "gt" / "body.toml"
    rows, follows = [], {}
    with Capture.open(capture_path) as capture:
        layout = layout_by_name(capture.model_name)
        truth = segment_lengths(BodySpec.load(truth_path).model(layout)) if truth_path.is_file() else None
        span = parse_frames(frames, capture.start, capture.stop)
        start = start_body(capture)
        for name, settings in budgets:
            follow_key = (settings.window, settings.follow_stride, settings.key_frames)
            if follow_key not in follows:
                began = time.perf_counter()
                keys = follow_window(capture, config, start, span, settings, progress)
                follows[follow_key] = (keys, time.perf_counter() - began)
            keys, follow_s = follows[follow_key]
            fit = fit_shape(capture, config, start, frames=span, settings=settings, progress=progress, keys=keys)
            lengths = segment_lengths(fit.body.model(layout))
            row = {"budget": name, "settings": settings.to_dict(), "evaluations": fit.evaluations,
                   "seconds": follow_s + fit.wall_s, "follow_s": follow_s, "search_s": fit.wall_s,
                   "follow_evaluations": keys.evaluations, "key_frames": fit.key_frames,
                   "key_frame_cost": fit.cost_per_round[-1], "lengths_m": lengths}
            reference = rows[0]["lengths_m"] if rows else lengths
            row["from_first_max_mm"], row["from_first_mean_mm"] = body_distance_mm(lengths, reference)
            if truth is not None:
                row["from_truth_max_mm"], row["from_truth_mean_mm"] = body_distance_mm(lengths, truth)
            rows.append(row)
            progress(f"bench calibration: {name} done, {fit.evaluations} evaluations")
    return {"capture": str(capture_path), "seed": seed, "machine": machine_description(), "budgets": rows}


_COLUMNS = (("budget", "{}"), ("evaluations", "{:d}"), ("seconds", "{:.1f}"), ("follow_s", "{:.1f}"),
            ("search_s", "{:.1f}"), ("key_frame_cost", "{:.4f}"), ("from_first_max_mm", "{:.1f}"),
            ("from_first_mean_mm", "{:.1f}"), ("from_truth_max_mm", "{:.1f}"), ("from_truth_mean_mm", "{:.1f}"))


def table(result: dict) -> str:
    """``measure``'s result as a Markdown table (the truth columns only where there is a truth)."""
    columns = [(key, form) for key, form in _COLUMNS if key in result["budgets"][0]]
    lines = [f"calibration budgets, {result['capture']}, seed {result['seed']}  ({result['machine']})",
             "| " + " | ".join(key for key, _ in columns) + " |", "|" + " --- |" * len(columns)]
    for row in result["budgets"]:
        lines.append("| " + " | ".join(form.format(row[key]) for key, form in columns) + " |")
    return "\n".join(lines)


@click.command("calibration")
@click.argument("capture_path", metavar="CAPTURE", type=click.Path(exists=True, file_okay=False))
@click.option("--budget", "budget_texts", multiple=True, metavar="NAME|NAME:KEY=VALUE,...",
              help=f"A budget to measure (repeatable; the first is the reference). Named: {', '.join(LADDER)}. "
                   "Default: all of those.")
@click.option("--seed", type=int, default=1, show_default=True, help="The tracker's seed (as hmcpso track --seed).")
@click.option("--frames", "frames_text", metavar="A:B", help="The frames a track would cover.")
@click.option("--iterations", type=click.IntRange(min=2), default=30, show_default=True,
              help="The tracker's iterations per stage (as hmcpso track --iterations).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False),
              help="Also write every figure and the fitted lengths to this JSON file.")
def command(capture_path, budget_texts, seed, frames_text, iterations, json_path) -> None:
    """Calibrate CAPTURE's body at a series of budgets and print evaluations, seconds, and mm moved."""
    budgets = [parse_budget(text) for text in (budget_texts or LADDER)]
    result = measure(capture_path, budgets, seed=seed, frames=frames_text, iterations=iterations,
                     progress=lambda message: click.echo(message, err=True))
    if json_path:
        Path(json_path).write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
    click.echo(table(result))
