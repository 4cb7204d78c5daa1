"""`hmcpso bench run`: a whole run as a user types it, command start to result written.

The time a user waits is not a frame's: it is the calibration, the background,
the start-up of the workers and every frame, then the result files. This
benchmark runs the commands themselves, each a process of its own timed from
its start to its exit, side by side and interleaved over ``--rounds``:

* ``hmcpso track CAPTURE`` (in one process);
* ``hmcpso-master CAPTURE --local auto`` (or ``--local N``);
* with ``--detect`` (the ``[detect]`` extra installed): the users' alternative,
  ``hmcpso detect`` on a scratch copy of the capture (its videos linked, its
  calibration and capture.toml copied, so the capture's own ``pose/`` is not
  touched) and ``hmcpso triangulate`` of that copy.

The figures are medians over the rounds: each command's wall and CPU seconds
(its own and its children's: workers, maps child, detector processes), and
where a tracker's time went, from its run.json and journal: the calibration,
the frames (the journal's search and map seconds), and the rest (start-up,
the background, the workers joining, the result files). ``poses_identical``
says whether the two trackers wrote the same poses, byte for byte
(docs/benchmarks.md).
"""

from __future__ import annotations

import json
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import click

from hmcpso_dist.bench.report import emit

__all__ = ["command"]


def _timed(args: list[str], what: str) -> tuple[float, float]:
    """Run ``args`` to its end; its wall seconds and CPU seconds (its children's included)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.monotonic()
    done = subprocess.run(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                          text=True, check=False)
    wall = time.monotonic() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise click.ClickException(f"{what} exited with status {done.returncode}: {last}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _split(out: Path, wall: float) -> dict[str, float]:
    """Where a tracker's ``wall`` seconds went: its calibration (run.json), its frames (the journal's
    search and map seconds) and the rest."""
    from hmcpso_dist.results.folder import JOURNAL, read_journal

    run = json.loads((out / "run.json").read_text(encoding="utf-8"))
    calibration = float((run.get("calibration") or {}).get("wall_s") or 0.0)
    frames = sum(record.wall_s + record.maps_s for record in read_journal(out / JOURNAL))
    return {"calibration_s": calibration, "frames_s": frames, "rest_s": wall - calibration - frames}


def _scratch_copy(capture: Path, folder: Path) -> Path:
    """A copy of ``capture`` for the detector to write into: capture.toml and calibration copied,
    the footage linked, no pose/, pose-sync/ or masks/ (the detector's own output is what is triangulated)."""
    folder.mkdir(parents=True)
    for entry in capture.iterdir():
        if entry.name in ("pose", "pose-sync", "masks"):
            continue
        target = folder / entry.name
        if entry.name in ("videos", "images") or entry.is_symlink():
            target.symlink_to(entry.resolve(), target_is_directory=entry.is_dir())
        elif entry.is_dir():
            shutil.copytree(entry, target)
        else:
            shutil.copy2(entry, target)
    return folder


def _detector_installed() -> bool:
    from hmcpso_dist.evidence.detector import DetectorMissing, require_mediapipe

    try:
        require_mediapipe()
    except DetectorMissing:
        return False
    return True


@click.command("run")
@click.argument("capture", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--rounds", type=click.IntRange(min=1), default=1, show_default=True,
              help="Interleaved repetitions of every command (medians are reported).")
@click.option("--seed", type=click.IntRange(min=0), default=1, show_default=True)
@click.option("--local", default="auto", show_default=True, help="hmcpso-master's --local (a count or auto).")
@click.option("--frames", "frames_text", default=None, metavar="A:B", help="Both trackers' --frames [all].")
@click.option("--iterations", type=click.IntRange(min=2), default=None, help="Both trackers' --iterations [theirs].")
@click.option("--calibrate/--no-calibrate", "calibrate", default=None,
              help="Both trackers' --calibrate / --no-calibrate [theirs].")
@click.option("--detect/--no-detect", "detect", default=None,
              help="Also time hmcpso detect + hmcpso triangulate on a scratch copy "
                   "[default: when the detect extra is installed].")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def command(capture: Path, rounds: int, seed: int, local: str, frames_text: str | None, iterations: int | None,
            calibrate: bool | None, detect: bool | None, as_json: bool) -> None:
    """Whole runs of CAPTURE, command start to result: hmcpso track, hmcpso-master --local auto and
    (with --detect) hmcpso detect + triangulate, interleaved; where each tracker's time went."""
    detect = _detector_installed() if detect is None else detect
    if detect and not _detector_installed():
        raise click.ClickException('--detect needs the detector: pip install "hmcpso-dist[detect]"')
    capture = capture.resolve()
    hmcpso = [sys.executable, "-m", "hmcpso_dist.cli"]
    master = [sys.executable, "-m", "master.cli"]
    common = ["--seed", str(seed)]
    if frames_text is not None:
        common += ["--frames", frames_text]
    if iterations is not None:
        common += ["--iterations", str(iterations)]
    if calibrate is not None:
        common.append("--calibrate" if calibrate else "--no-calibrate")
    samples: dict[str, list[float]] = {}

    def add(key: str, value: float) -> None:
        samples.setdefault(key, []).append(float(value))

    identical = []
    with tempfile.TemporaryDirectory(prefix="hmcpso-bench-run-") as tmp:
        tmp = Path(tmp)
        for r in range(rounds):
            outs = {}
            for side, args in (("track", [*hmcpso, "track"]),
                               ("master", [*master, "--local", local, "--bind", "tcp://127.0.0.1:0"])):
                out = outs[side] = tmp / f"{side}{r}"
                wall, cpu = _timed([*args, str(capture), "--out", str(out), *common], side)
                add(f"whole_run_s_{side}", wall)
                add(f"cpu_s_{side}", cpu)
                for key, value in _split(out, wall).items():
                    add(f"{key}_{side}", value)
            identical.append((outs["track"] / "poses.csv").read_bytes() == (outs["master"] / "poses.csv").read_bytes())
            if detect:
                copy = _scratch_copy(capture, tmp / f"detected{r}")
                wall, cpu = _timed([*hmcpso, "detect", str(copy)], "hmcpso detect")
                add("detect_s", wall)
                add("cpu_s_detect", cpu)
                wall, cpu = _timed([*hmcpso, "triangulate", str(copy), "--out", str(tmp / f"triangulated{r}")],
                                   "hmcpso triangulate")
                add("triangulate_s", wall)
                add("cpu_s_triangulate", cpu)
    figures: dict[str, float] = {key: statistics.median(values) for key, values in samples.items()}
    if detect:
        alternative = figures["detect_s"] + figures["triangulate_s"]
        figures["master_to_detect_triangulate"] = figures["whole_run_s_master"] / alternative
        figures["track_to_detect_triangulate"] = figures["whole_run_s_track"] / alternative
    figures["master_speedup"] = figures["whole_run_s_track"] / figures["whole_run_s_master"]
    figures["poses_identical"] = int(all(identical))
    figures["rounds"] = rounds
    emit(figures, as_json, f"whole runs, {capture.name}, seed {seed}, hmcpso track vs hmcpso-master --local {local}"
                           + (" vs hmcpso detect + triangulate" if detect else ""),
         units={key: "s" if key.endswith("_s") or "_s_" in key else "" for key in figures})
