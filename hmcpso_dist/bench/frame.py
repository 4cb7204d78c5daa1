"""`hmcpso bench frame`: the paper configuration's time per frame, one process against `--local 3`.

Both runs track the same synthetic capture (``synth.make_capture``, 4 cameras of
656 x 490 by default) with the paper's H-MCPSO settings (3 x 5 + 5 particles, 6
stages of 30 iterations: 3600 evaluations a frame), side by side in one
invocation on this machine:

* in one process: ``trackers.loop.track`` with the default ``LocalRunner``;
* distributed: ``hmcpso-master --local 3`` (run as ``python -m master.cli``, a
  separate program: this package never imports the runtime).

The time per frame is taken from the journal, whose records are written as
frames finish: the median interval between consecutive records after the
first frame's, so it covers everything a frame costs (maps, search, journal) and
leaves out the first frame's automatic initialisation. The distributed run's
split of a frame's time (evaluation, barrier wait, master work) comes from its
run.json; the workers' resident memory is sampled from ``/proc/PID/status``
(VmRSS) while they hold a frame's maps, and the CPU seconds a frame costs (all
processes together, ``/proc/PID/stat``) show what a speed-up is bounded by on a
machine whose cores are shared with other work.
"""

from __future__ import annotations

import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import click

from hmcpso_dist.bench.report import emit


def parse_size(size: str) -> tuple[int, int]:
    """``(width, height)`` of a ``WxH`` option value; a click error otherwise."""
    try:
        width, height = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"{size!r}: expected WxH, e.g. 656x490", param_hint="--size") from None
    if width < 1 or height < 1:
        raise click.BadParameter(f"{size!r}: width and height must be positive", param_hint="--size")
    return width, height


def _frame_interval(out: Path) -> float:
    """Median seconds between consecutive journal records after the first (frame 0's initialisation).

    The median, not the mean: on this shared virtual machine single frames now
    and then take 2-3 times as long (0.12 s typical, 0.2-0.45 s spikes, the
    same frame search repeated in one process), and a mean over a few frames
    follows the spikes, not the code.
    """
    stamps = sorted(p.stat().st_mtime_ns for p in (out / "journal").glob("frame_*.json"))
    if len(stamps) < 2:
        raise click.ClickException(f"{out}: fewer than two frames journaled")
    return statistics.median(b - a for a, b in zip(stamps, stamps[1:])) / 1e9


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (0 when it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as handle:
            fields = handle.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def rss_mb(pid: int) -> float | None:
    """Resident memory of process ``pid`` in MB (``/proc/PID/status``), None when it is gone."""
    try:
        with open(f"/proc/{pid}/status") as handle:
            for line in handle:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def run_in_process(capture: Path, out: Path, seed: int, iterations: int) -> tuple[float, float]:
    """``(frame_s, CPU s per frame)`` of ``track`` in this process."""
    from hmcpso_dist.capture import Capture
    from hmcpso_dist.trackers.config import TrackerConfig
    from hmcpso_dist.trackers.loop import track

    cpu = []
    with Capture.open(capture) as cap:
        track(cap, TrackerConfig(seed=seed, iterations=iterations), out, force=True,
              progress=lambda record, done, total: cpu.append(time.process_time()))
    return _frame_interval(out), (cpu[-1] - cpu[0]) / (len(cpu) - 1)


def run_distributed(capture: Path, out: Path, seed: int, iterations: int,
                    local: int, report_every: int | None = None) -> tuple[float, float, float, dict]:
    """``(frame_s, CPU s per frame of the master and workers together, peak worker RSS MB, run.json)``
    of ``hmcpso-master --local N``."""
    args = [sys.executable, "-m", "master.cli", str(capture), "--out", str(out), "--force", "--local", str(local),
            "--bind", "tcp://127.0.0.1:0", "--seed", str(seed), "--iterations", str(iterations),
            "--no-calibrate"]  # the same body as the in-process side: the runtime is what is timed
    if report_every is not None:
        args += ["--report-every", str(report_every)]
    process = subprocess.Popen(args, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
                               text=True, errors="replace")
    pids: list[int] = []
    lines: list[str] = []

    def read() -> None:
        for line in process.stderr:
            lines.append(line)
            match = re.search(r"started local worker local-\d+ \(pid (\d+)\)", line)
            if match:
                pids.append(int(match.group(1)))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    peak = 0.0
    journaled, cpu_marks, last_rss = 0, [], 0.0
    deadline = time.monotonic() + 1800
    while process.poll() is None and time.monotonic() < deadline:
        done = len(list((out / "journal").glob("frame_*.json"))) if (out / "journal").is_dir() else 0
        if done > journaled:  # a frame finished: note the CPU spent by all processes so far
            journaled = done
            cpu_marks.append(sum(_cpu_s(pid) for pid in [process.pid, *pids]))
        if time.monotonic() - last_rss > 0.05:
            last_rss = time.monotonic()
            for pid in list(pids):
                rss = rss_mb(pid)
                if rss is not None:
                    peak = max(peak, rss)
        time.sleep(0.005)
    if process.poll() is None:
        process.kill()
    process.wait()
    reader.join(timeout=5)
    if process.returncode != 0:
        tail = "".join(lines[-20:])
        raise click.ClickException(f"hmcpso-master --local {local} failed ({process.returncode}):\n{tail}")
    info = json.loads((out / "run.json").read_text())
    cpu = (cpu_marks[-1] - cpu_marks[0]) / (len(cpu_marks) - 1) if len(cpu_marks) > 1 else float("nan")
    return _frame_interval(out), cpu, peak, info


@click.command("frame")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object of the figures.")
@click.option("--frames", "n_frames", type=click.IntRange(min=2), default=5, show_default=True,
              help="Frames of the synthetic capture (the first, with its initialisation, is not timed).")
@click.option("--cameras", type=click.IntRange(min=1), default=4, show_default=True)
@click.option("--size", default="656x490", show_default=True, metavar="WxH", help="Image size, px.")
@click.option("--iterations", type=click.IntRange(min=2), default=30, show_default=True,
              help="Iterations per stage (30 in the paper).")
@click.option("--local", "local", type=click.IntRange(min=1), default=3, show_default=True,
              help="Workers of the distributed run.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--capture", "capture_path", type=click.Path(file_okay=False, exists=True), default=None,
              help="Use this capture instead of making a synthetic one.")
@click.option("--report-every", type=click.IntRange(min=1), default=None, metavar="N",
              help="Passed to hmcpso-master: iterations a worker runs between two reports [its default].")
def command(as_json, n_frames, cameras, size, iterations, local, seed, capture_path, report_every):
    """Time per frame in one process and with --local N workers, side by side; worker memory."""
    try:
        width, height = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"{size!r}: expected WxH, e.g. 656x490", param_hint="--size") from None
    with tempfile.TemporaryDirectory(prefix="hmcpso-bench-frame-") as tmp:
        tmp = Path(tmp)
        if capture_path is None:
            from hmcpso_dist.synth import make_capture

            capture = make_capture(tmp / "capture", motion="walk", n_frames=n_frames, seed=seed, n_cameras=cameras,
                                   size=(width, height), write_masks=False)
        else:
            capture = Path(capture_path)
        inprocess, cpu_inprocess = run_in_process(capture, tmp / "inprocess", seed, iterations)
        distributed, cpu_local, rss, info = run_distributed(capture, tmp / "local", seed, iterations, local,
                                                            report_every)
        same = (tmp / "inprocess" / "poses.csv").read_bytes() == (tmp / "local" / "poses.csv").read_bytes()
    later = info.get("distributed", {}).get("timing_mean_later_frames", {})  # frame 0 is the initialisation
    figures = {
        "frame_s_inprocess": inprocess,
        f"frame_s_local{local}": distributed,
        f"speedup_local{local}": inprocess / distributed,
        "worker_rss_mb": rss,
        "cpu_s_per_frame_inprocess": cpu_inprocess,
        f"cpu_s_per_frame_local{local}": cpu_local,
    }
    if later:
        for key in ("eval_s", "barrier_wait_s", "master_work_s", "worker_eval_s"):
            figures[f"frame_{key}_local{local}"] = later[key]
    figures["poses_identical"] = int(same)
    emit(figures, as_json, f"frame time, H-MCPSO {iterations} iterations, {cameras} x {width}x{height}, "
                           f"{n_frames} frames, in one process vs --local {local}",
         units={k: ("s" if k.startswith(("frame_", "cpu_")) else "MB" if k.endswith("_mb") else "") for k in figures})
