"""The paper's experiments (Saini et al. 2015, Tables 2-6) on synthetic captures.

Each table is a set of tracking runs on synthetic walk, jog and balance
captures (rendered with sensor noise, lighting flicker and floor shadows, and
segmented by the same background subtraction as real footage, so the
silhouettes carry realistic segmentation noise), repeated over seeds, and
reported as mean +- std of the eq-15 error next to the published numbers
(docs/method.md, "The paper's figures"; subject S2). Runs shared between tables (H-MCPSO at 20
particles and 3 sub-swarms is in Tables 2-5) are run once.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hmcpso_dist._util.atomic_files import atomic_write_text

MOTIONS = ("walk", "jog", "balance")

#: Published mean errors (mm) for subject S2, walk / jog / balance (docs/method.md, "The paper's figures").
PAPER = {
    "table2": {"apf": (84, 92, 98), "hpso": (62, 72, 68), "pso": (72, 78, 66), "mcpso": (60, 70, 60),
               "hmcpso": (48, 52, 42)},
    "table3": {"20": (48, 52, 42), "40": (38, 42, 36), "60": (34, 40, 34)},
    "table4": {"2": (58, 66, 46), "3": (48, 52, 42), "4": (48, 50, 41), "5": (44, 47, 41)},
    "table5": {"hierarchical": (48, 52, 42), "not hierarchical": (60, 70, 60)},
    # Table 6 [P]: ms per fitness evaluation on their machine (MATLAB): BiS+E 33.55, S+E 13.5.
    "table6_ms_per_eval": {"bis_e": 33.55, "s_e": 13.5},
}


@dataclass(frozen=True)
class Sizes:
    """How big a run of the experiments is."""

    frames: int
    runs: int
    cameras: int
    image_size: tuple[int, int]

    def describe(self) -> str:
        w, h = self.image_size
        return (f"{len(MOTIONS)} synthetic captures (one per motion: {', '.join(MOTIONS)}), {self.frames} frames "
                f"each, {self.cameras} cameras at {w}x{h}, 60 Hz; {self.runs} runs (seeds) per configuration")


DEFAULT_SIZES = Sizes(frames=100, runs=5, cameras=4, image_size=(656, 490))  # about 35 min on 2 cores
QUICK_SIZES = Sizes(frames=6, runs=2, cameras=4, image_size=(328, 246))


@dataclass(frozen=True)
class Job:
    """One tracking run."""

    key: str
    motion: str
    seed: int
    settings: tuple  # sorted (name, value) pairs of TrackerConfig
    inject_at: int | None = None


def _config_key(settings: dict) -> str:
    return ",".join(f"{k}={v}" for k, v in sorted(settings.items()))


VARIANTS = {
    "table2": {name: {"algorithm": name} for name in ("hmcpso", "mcpso", "hpso", "pso", "apf")},
    "table3": {str(n): {"algorithm": "hmcpso", "particles": n} for n in (20, 40, 60)},
    "table4": {str(k): {"algorithm": "hmcpso", "subswarms": k} for k in (2, 3, 4, 5)},
    "table5": {"hierarchical": {"algorithm": "hmcpso"}, "not hierarchical": {"algorithm": "mcpso"}},
    "table6": {"bis_e": {"algorithm": "hmcpso"}, "s_e": {"algorithm": "hmcpso", "fitness": "s_e"}},
}
_DEFAULTS = {"particles": 20, "subswarms": 3, "fitness": "bis_e"}


def _normalised(settings: dict) -> dict:
    return {**_DEFAULTS, **settings}


def plan_jobs(sizes: Sizes) -> list[Job]:
    """Every distinct run the tables need (shared configurations once), plus the recovery runs."""
    jobs: dict[str, Job] = {}
    for variants in VARIANTS.values():
        for settings in variants.values():
            settings = _normalised(settings)
            for motion in MOTIONS:
                for run in range(sizes.runs):
                    key = f"{motion}|{run}|{_config_key(settings)}"
                    jobs.setdefault(key, Job(key, motion, run, tuple(sorted(settings.items()))))
    for motion in MOTIONS:
        settings = _normalised({"algorithm": "hmcpso"})
        key = f"{motion}|recovery|{_config_key(settings)}"
        jobs[key] = Job(key, motion, 0, tuple(sorted(settings.items())), inject_at=max(2, sizes.frames // 3))
    # Longest first, so the two workers finish together.
    weight = {"apf": 1.0, "pf": 1.0}
    return sorted(jobs.values(), key=lambda j: -dict(j.settings)["particles"] * weight.get(
        dict(j.settings)["algorithm"], 1.0))


def wrong_pose(pose: np.ndarray, model) -> np.ndarray:
    """A plausible but wrong pose for the self-recovery test: the body moved 25 cm and turned 0.8 rad,
    the limbs bent the other way."""
    layout = model.layout
    wrong = np.array(pose, dtype=np.float64)
    wrong[layout.index("root_tx")] += 0.25
    wrong[layout.index("pelvis_z")] += 0.8
    for name in ("l_shoulder_y", "r_hip_y", "l_knee_y", "r_elbow_y"):
        wrong[layout.index(name)] += 0.6
    return model.clip(wrong[None])[0]


def run_job(job: Job, capture_path: str, out_dir: str) -> dict:
    """Track one capture with one configuration and score it against its ground truth."""
    from hmcpso_dist.body.model import BodyModel
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.evaluation.metrics import error_table
    from hmcpso_dist.trackers.config import TrackerConfig
    from hmcpso_dist.trackers.loop import LocalRunner, track

    settings = dict(job.settings)
    config = TrackerConfig(seed=job.seed, **settings)
    result = Path(out_dir) / job.key.replace("|", "__").replace(",", "_").replace("=", "-")
    with Capture.open(capture_path) as capture:
        inject = None
        if job.inject_at is not None:
            _, _, _, truth_poses = _truth_poses(capture)
            model = BodyModel(height=capture.subject_height)
            inject = {capture.start + job.inject_at: wrong_pose(truth_poses[job.inject_at], model)}
        started = time.perf_counter()
        # One thread a job: the jobs run side by side, one process a core (run_paper), and the
        # paper's seconds a frame are one core's, as its configuration is.
        summary = track(capture, config, result, force=True, inject=inject, runner=LocalRunner(config.seed, threads=1))
        wall = time.perf_counter() - started
        table = error_table(result / "joints.trc", capture.truth_trc)
    records = summary.records  # read back from the journal
    regular = [r for r in records if not r.initialised]
    frame_s = float(np.mean([r.wall_s for r in regular])) if regular else math.nan
    evals = float(np.mean([r.evaluations for r in regular])) if regular else math.nan
    return {
        "key": job.key, "motion": job.motion, "seed": job.seed, "settings": settings,
        "mean_mm": table.mean_mm, "std_mm": table.std_mm, "per_frame_mm": table.frame_mean_mm.tolist(),
        "frame_numbers": table.frame_numbers.tolist(), "frame_s": frame_s, "evaluations_per_frame": evals,
        "us_per_evaluation": frame_s / evals * 1e6 if evals else math.nan, "wall_s": wall,
        "inject_at": job.inject_at, "init_evaluations": records[0].evaluations,
    }


def _truth_poses(capture):
    from hmcpso_dist.formats.pose_csv import read_poses_csv

    return read_poses_csv(capture.truth_poses)


def make_captures(folder: Path, sizes: Sizes, progress: Callable[[str], None] = print) -> dict[str, Path]:
    """The synthetic captures, one per motion (reused when already there)."""
    from hmcpso_dist.synth.writer import make_capture

    captures = {}
    for i, motion in enumerate(MOTIONS):
        path = folder / f"capture_{motion}"
        if not (path / "capture.toml").exists():
            progress(f"rendering the {motion} capture ({sizes.frames} frames)")
            make_capture(path, motion=motion, n_frames=sizes.frames, seed=100 + i, n_cameras=sizes.cameras,
                         size=sizes.image_size)
        captures[motion] = path
    return captures


def _mean_std(values) -> tuple[float, float]:
    values = [v for v in values if math.isfinite(v)]
    if not values:
        return math.nan, math.nan
    return float(np.mean(values)), float(np.std(values))


def _lookup(results: dict, motion: str, settings: dict) -> list[dict]:
    key = _config_key(_normalised(settings))
    return [r for r in results.values() if r["motion"] == motion and r["inject_at"] is None
            and _config_key(r["settings"]) == key]


def recovery_frames(per_frame: list[float], inject_index: int, factor: float = 1.5, before: int = 5) -> int | None:
    """Frames after an injected wrong pose until the error is back under ``factor`` times its level
    before (the mean over the ``before`` frames preceding the injection); None if it never is."""
    window = [v for v in per_frame[max(0, inject_index - before): inject_index] if math.isfinite(v)]
    if not window:
        return None
    level = factor * float(np.mean(window))
    for offset, value in enumerate(per_frame[inject_index:]):
        if math.isfinite(value) and value < level:
            return offset
    return None


def write_report(out: Path, results: dict, sizes: Sizes, machine: str, wall_s: float) -> str:
    """The tables as markdown (``out/paper.md``) and plots; returns the markdown."""
    from hmcpso_dist.evaluation.figures import bar_plot

    lines = ["# H-MCPSO: the paper's experiments on synthetic captures", "",
             f"Sizes: {sizes.describe()}.", f"Machine: {machine}. Total wall time: {wall_s / 60:.1f} min.", "",
             "Errors are the mean eq-15 3D joint error (mm) over the frames of a run, then mean +- std over runs. "
             "Paper: subject S2 of HumanEva-II (docs/method.md); ours are synthetic captures, so the "
             "comparison is of order and scale, not of exact values.", ""]
    titles = {"table2": "Table 2: algorithms at 3600 evaluations per frame",
              "table3": "Table 3: H-MCPSO particle count", "table4": "Table 4: H-MCPSO sub-swarm count",
              "table5": "Table 5: hierarchical or not (H-MCPSO vs MCPSO)"}
    for table in ("table2", "table3", "table4", "table5"):
        lines += [f"## {titles[table]}", "", "| variant | " + " | ".join(f"{m} (ours)" for m in MOTIONS)
                  + " | " + " | ".join(f"{m} (paper)" for m in MOTIONS) + " |",
                  "|---" * (1 + 2 * len(MOTIONS)) + "|"]
        groups = {}
        for variant, settings in VARIANTS[table].items():
            cells = []
            for motion in MOTIONS:
                mean, std = _mean_std([r["mean_mm"] for r in _lookup(results, motion, settings)])
                cells.append(f"{mean:.1f} +- {std:.1f}")
                groups.setdefault(motion, {})[variant] = (mean, std)
            paper = PAPER[table].get(variant, ("-",) * 3)
            lines.append(f"| {variant} | " + " | ".join(cells) + " | " + " | ".join(str(p) for p in paper) + " |")
        lines.append("")
        bar_plot(out / f"{table}.png", groups, title=titles[table], ylabel="mean 3D error (mm)")
        lines += [f"![{table}]({table}.png)", ""]
    lines += ["## Table 6: time per frame and per evaluation (in-process, one core)", "",
              "| configuration | s per frame | us per evaluation | paper ms per evaluation |", "|---|---|---|---|"]
    for variant, settings in {**VARIANTS["table2"], "hmcpso s_e": VARIANTS["table6"]["s_e"]}.items():
        rows = [r for m in MOTIONS for r in _lookup(results, m, settings)]
        frame_mean, frame_std = _mean_std([r["frame_s"] for r in rows])
        eval_mean, eval_std = _mean_std([r["us_per_evaluation"] for r in rows])
        kind = dict(_normalised(settings))["fitness"]
        paper = PAPER["table6_ms_per_eval"][kind] if variant in ("hmcpso", "hmcpso s_e") else "-"
        lines.append(f"| {variant} | {frame_mean:.3f} +- {frame_std:.3f} | {eval_mean:.1f} +- {eval_std:.1f} | "
                     f"{paper} |")
    lines += ["", "## Self-recovery", "",
              "A wrong pose (root moved 25 cm, turned 0.8 rad, four limbs bent 0.6 rad) replaces the propagated "
              "pose at one frame; the count is the frames until the error is back under 1.5x its mean over the "
              "5 frames before.", "", "| motion | injected at frame | error before (mm) | frames to recover |",
              "|---|---|---|---|"]
    for motion in MOTIONS:
        for r in results.values():
            if r["motion"] == motion and r["inject_at"] is not None:
                index = r["inject_at"]
                frames = recovery_frames(r["per_frame_mm"], index)
                before = _mean_std(r["per_frame_mm"][max(0, index - 5):index])[0]
                lines.append(f"| {motion} | {index} | {before:.1f} | {'never' if frames is None else frames} |")
    text = "\n".join(lines) + "\n"
    atomic_write_text(out / "paper.md", text)
    atomic_write_text(out / "results.json", json.dumps(results, indent=1, default=float))
    return text


def run_paper(out: Path, sizes: Sizes, processes: int = 2, progress: Callable[[str], None] = print) -> str:
    """Run every table's jobs (``processes`` at a time) and write ``out/paper.md``."""
    from hmcpso_dist.bench.report import machine_description

    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    captures = make_captures(out / "captures", sizes, progress)
    jobs = plan_jobs(sizes)
    progress(f"{len(jobs)} tracking runs: {sizes.describe()}")
    results: dict[str, dict] = {}
    done_file = out / "runs.jsonl"
    if done_file.exists():  # an interrupted experiment continues where it stopped
        for line in done_file.read_text().splitlines():
            record = json.loads(line)
            results[record["key"]] = record
    todo = [job for job in jobs if job.key not in results]
    runs_dir = out / "runs"
    with ProcessPoolExecutor(max_workers=max(1, processes)) as pool:
        futures = {pool.submit(run_job, job, str(captures[job.motion]), str(runs_dir)): job for job in todo}
        for n, future in enumerate(as_completed(futures), start=1):
            record = future.result()
            results[record["key"]] = record
            with done_file.open("a") as handle:
                handle.write(json.dumps(record, default=float) + "\n")
            elapsed = time.perf_counter() - started
            progress(f"[{n}/{len(todo)}] {record['key']}: {record['mean_mm']:.1f} mm "
                     f"({record['frame_s']:.3f} s/frame; {elapsed / 60:.1f} min elapsed)")
    return write_report(out, results, sizes, machine_description(), time.perf_counter() - started)


def default_processes() -> int:
    return max(1, min(2, os.cpu_count() or 1))
