"""`hmcpso bench frame`: time and CPU per frame, one process against `--local N`, interleaved.

Both sides track the same capture (``synth.make_capture``, 4 cameras of
656 x 490 by default; ``--size 1088x1920`` for the real recordings' size, or
``--capture PATH``) with the paper's H-MCPSO settings (3 x 5 + 5 particles, 6
stages of 30 iterations: 3600 evaluations a frame) on this machine:

* in one process: ``trackers.loop.track`` with a ``LocalRunner`` whose fitness
  is timed (the evaluation seconds of the split);
* distributed: ``hmcpso-master --local N`` (run as ``python -m master.cli``, a
  separate program with its own workers, as a user runs it), once for each N
  of ``--local 2,3``.

``--rounds R`` repeats the whole comparison R times in one invocation, the
sides interleaved (in-process, local N..., in-process, local N...), so a
change in the machine's load (its cores are shared with other work) falls on
both sides alike. Every figure of a round is a median over the frames after
frame 0 (which runs the automatic initialisation and, in fresh processes, the
numba compilation); the printed figure is the median over rounds of those, and
a ratio is the median of the per-round ratios (each distributed run against
the in-process run of its own round).

How to read the figures (``_inprocess`` / ``_localN``):

* ``frame_s_*``: seconds per frame: the median interval between consecutive
  journal records (written as frames finish), so it covers everything a frame
  costs (maps, search, journal);
* ``frame0_s_*``: from the side's start to frame 0's journal record: what a
  user waits for the first frame (in process: opening the capture, learning
  the background where there are no plates, frame 0's maps and its
  automatic initialisation; distributed: the same, plus starting the
  processes, the workers' join and numba loading its cached functions in
  each of them, or compiling them where the on-disk cache lacks them);
* ``speedup_localN``: ``frame_s_inprocess / frame_s_localN``, round by round;
* ``cpu_s_per_frame_*``: CPU seconds (user + system) a frame costs, every
  process of the side together (``/proc/PID/stat``: the master and all its
  descendants, i.e. the workers and the child that builds the maps);
  ``cpu_ratio_localN``: distributed over in-process, round by round: the
  runtime's CPU overhead, what bounds a speed-up on cores shared with other work.
  It is sampled when each journal record appears;
* ``frame_s_*`` and ``cpu_s_per_frame_*`` are steps between consecutive
  records after frame 0's, the last step left out when there are two or more:
  the master's prefetch builds frame k + 1's maps during frame k, so each
  step holds one frame's maps but the last (nothing left to prefetch), which
  would read low; the in-process side is treated alike;
* the split of a frame: ``frame_maps_s_*`` (the journal's ``maps_s``: the maps
  built on the frame's path; distributed, where a child process builds frame
  k + 1's maps during frame k, only the time the master waited for them), ``frame_search_s_*`` (the journal's ``wall_s``),
  ``frame_eval_s_*`` (fitness seconds: in process the stages' time, whose
  spans run the swarm updates and the fitness in one compiled loop;
  distributed, the master's and the workers' spans and evaluations summed,
  from run.json's ``timing_mean_later_frames``, a mean over the frames after
  frame 0), ``frame_worker_eval_s_localN``, ``frame_barrier_wait_s_localN``
  (the master blocked waiting for reports) and ``frame_master_work_s_*`` (in
  process: the search less its stages, i.e. the schedules' bookkeeping;
  distributed: the master's own swarm, the reports and checks: the seconds it
  was busy, its swarm's thread beside its loop), ``frame_master_intake_cpu_s_localN``
  (the CPU seconds of the master's loop taking reports in) and ``frame_worker_ready_s_localN``
  (from the master sending a frame's maps to the last worker's heartbeat that it has loaded them:
  the transfer, the worker's decoding and its fitness set-up, which the frame's first stage waits
  behind);
* ``worker_rss_mb_localN``: peak resident memory of one worker
  (``/proc/PID/status`` VmRSS, sampled while it holds a frame's maps);
* ``poses_identical_localN``: 1 when every round's poses.csv is byte for byte
  the in-process one of its round (``poses_identical``: all of them).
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
from hmcpso_dist.imaging.map_scales import DEFAULT_MAP_SCALE, MAP_SCALES


def parse_size(size: str) -> tuple[int, int]:
    """``(width, height)`` of a ``WxH`` option value; a click error otherwise."""
    try:
        width, height = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"{size!r}: expected WxH, e.g. 656x490", param_hint="--size") from None
    if width < 1 or height < 1:
        raise click.BadParameter(f"{size!r}: width and height must be positive", param_hint="--size")
    return width, height


def parse_locals(text: str) -> list[int | str]:
    """Worker counts of ``--local 2,3,auto`` (distinct, in the order given; ``auto`` is passed on to
    hmcpso-master, which picks the count for this machine); a click error otherwise."""
    counts: list[int | str] = []
    for value in text.split(","):
        value = value.strip().lower()
        if value == "auto":
            counts.append(value)
            continue
        try:
            count = int(value)
        except ValueError:
            raise click.BadParameter(f"{text!r}: expected N, auto or a list, e.g. 2,3", param_hint="--local") from None
        if count < 1:
            raise click.BadParameter(f"{text!r}: worker counts must be at least 1", param_hint="--local")
        counts.append(count)
    return list(dict.fromkeys(counts))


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
    return _median_step(stamps) / 1e9


def _journal(out: Path) -> list[dict]:
    """The journal's records in frame order."""
    records = [json.loads(p.read_text()) for p in (out / "journal").glob("frame_*.json")]
    return sorted(records, key=lambda record: record["frame"])


def journal_figures(out: Path, started_ns: int) -> dict[str, float]:
    """``frame_s``, ``frame0_s`` and the medians after frame 0 of ``maps_s`` and ``wall_s`` (``search_s``).

    ``started_ns``: when the side started (``time.time_ns()``); frame 0 counts from there to its
    journal record, so that every side pays for what comes before its first frame."""
    records = _journal(out)
    later = records[1:]
    first = (out / "journal" / f"frame_{records[0]['frame']:06d}.json").stat().st_mtime_ns
    return {"frame_s": _frame_interval(out),
            "frame0_s": (first - started_ns) / 1e9,
            "maps_s": statistics.median(r["maps_s"] for r in later),
            "search_s": statistics.median(r["wall_s"] for r in later)}


def _stat(pid: int) -> list[str] | None:
    """The fields of ``/proc/PID/stat`` after the command name (None when the process is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def _cpu_s(pid: int, reaped: bool = False) -> float:
    """User + system CPU seconds of a process so far (0 when it is gone); ``reaped``: with those
    of its children that have exited and been waited for."""
    fields = _stat(pid)
    if fields is None:
        return 0.0
    used = int(fields[11]) + int(fields[12]) + ((int(fields[13]) + int(fields[14])) if reaped else 0)
    return used / os.sysconf("SC_CLK_TCK")


def tree_cpu_s(root: int) -> float:
    """CPU seconds of ``root`` and every live descendant (the master, its workers, its maps child),
    plus what its exited children left (``cutime``, ``cstime``)."""
    parents = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            fields = _stat(int(entry))
            if fields is not None:
                parents[int(entry)] = int(fields[1])
    tree, grew = {root}, True
    while grew:
        more = {pid for pid, ppid in parents.items() if ppid in tree} - tree
        tree |= more
        grew = bool(more)
    # a live descendant's own time, not its reaped children's: those are counted where they ran
    # until they exit, then in their parent's cutime (the root's own, or a dead one's: rare)
    return _cpu_s(root, reaped=True) + sum(_cpu_s(pid) for pid in tree - {root})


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


def _median_step(marks: list[float]) -> float:
    """Median difference of consecutive ``marks`` (one per frame, frame 0's first), the last difference
    left out when there are two or more (no prefetch during the last frame: module docstring); NaN
    when there are none."""
    steps = [b - a for a, b in zip(marks, marks[1:])]
    if len(steps) >= 2:
        steps = steps[:-1]
    return statistics.median(steps) if steps else float("nan")


def run_in_process(capture: Path, out: Path, seed: int, iterations: int, frames: range | None,
                   map_scale: str = DEFAULT_MAP_SCALE) -> dict[str, float]:
    """Figures of ``track`` in this process: :func:`journal_figures`, ``cpu_s``, ``eval_s``, ``master_work_s``.

    Tracked as ``hmcpso-master`` tracks it in :func:`run_distributed` (the commands' settings: the
    capture's stated body, ``--evidence auto`` with the capture's keypoints, following the body), so
    that the two sides' poses compare."""
    from hmcpso_dist.bodyfit.shape_fit import start_body
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.commands.track import COMMAND_EVIDENCE
    from hmcpso_dist.evidence.subject_keypoints import open_subject_keypoints
    from hmcpso_dist.trackers.config import TrackerConfig
    from hmcpso_dist.trackers.loop import LocalRunner, track

    class TimedRunner(LocalRunner):
        """``LocalRunner`` with its stages timed. A stage's spans evaluate the fitness inside one
        compiled loop (``trackers.stages``), so the stage time stands for the evaluation time; a
        wrapper around the fitness would hide the compiled fitness and time the slow path instead."""

        def __init__(self, seed: int):
            super().__init__(seed)
            self.frame_eval_s: list[float] = []

        def begin_frame(self, frame, maps, pose_fitness) -> None:
            super().begin_frame(frame, maps, pose_fitness)
            self.frame_eval_s.append(0.0)

        def run_stage(self, plan):
            started = time.perf_counter()
            outcome = super().run_stage(plan)
            self.frame_eval_s[-1] += time.perf_counter() - started
            return outcome

    cpu = []
    runner = TimedRunner(seed)
    started_ns = time.time_ns()
    with Capture.open(capture) as cap:
        config = TrackerConfig(seed=seed, iterations=iterations, evidence=COMMAND_EVIDENCE, map_scale=map_scale)
        track(cap, config, out, frames=frames, runner=runner, force=True, body=start_body(cap),
              keypoints=open_subject_keypoints(cap, config.evidence),
              progress=lambda record, done, total: cpu.append(time.process_time()))
    figures = journal_figures(out, started_ns)
    figures["cpu_s"] = _median_step(cpu)
    figures["eval_s"] = statistics.median(runner.frame_eval_s[1:])
    figures["master_work_s"] = figures["search_s"] - figures["eval_s"]  # the schedules' own bookkeeping
    return figures


def run_distributed(capture: Path, out: Path, seed: int, iterations: int, local: int | str,
                    report_every: int | None = None, frames: range | None = None,
                    map_scale: str = DEFAULT_MAP_SCALE) -> dict[str, float]:
    """Figures of ``hmcpso-master --local N``: :func:`journal_figures`, ``cpu_s`` (master and workers
    together), ``rss_mb`` (peak of one worker), the split of run.json's ``timing_mean_later_frames``."""
    args = [sys.executable, "-m", "master.cli", str(capture), "--out", str(out), "--force", "--local", str(local),
            "--bind", "tcp://127.0.0.1:0", "--seed", str(seed), "--iterations", str(iterations),
            "--no-calibrate", "--map-scale", map_scale]  # the same body as the in-process side: the runtime is timed
    if report_every is not None:
        args += ["--report-every", str(report_every)]
    if frames is not None:
        args += ["--frames", f"{frames.start}:{frames.stop}"]
    started_ns = time.time_ns()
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
    deadline = time.monotonic() + 3600
    while process.poll() is None and time.monotonic() < deadline:
        done = len(list((out / "journal").glob("frame_*.json"))) if (out / "journal").is_dir() else 0
        if done > journaled:  # a frame finished: note the CPU spent by all processes so far
            journaled = done
            cpu_marks.append(tree_cpu_s(process.pid))
        if time.monotonic() - last_rss > 0.05:
            last_rss = time.monotonic()
            for pid in list(pids):
                rss = rss_mb(pid)
                if rss is not None:
                    peak = max(peak, rss)
        # 10 ms: a frame is 0.1 s or more, and this loop shares the cores it measures
        time.sleep(0.01)
    if process.poll() is None:
        process.kill()
    process.wait()
    reader.join(timeout=5)
    if process.returncode != 0:
        tail = "".join(lines[-20:])
        raise click.ClickException(f"hmcpso-master --local {local} failed ({process.returncode}):\n{tail}")
    info = json.loads((out / "run.json").read_text())
    figures = journal_figures(out, started_ns)
    figures["cpu_s"] = _median_step(cpu_marks)
    figures["rss_mb"] = peak
    later = info.get("distributed", {}).get("timing_mean_later_frames", {})  # frame 0 apart
    for key in ("eval_s", "worker_eval_s", "barrier_wait_s", "master_work_s", "master_intake_cpu_s",
                "worker_ready_s"):
        if key in later:
            figures[key] = later[key]
    return figures


#: Per-side figures of one round, printed as ``<prefix>_<side>`` (medians over rounds).
SIDE_KEYS = {"frame_s": "frame_s", "frame0_s": "frame0_s", "cpu_s": "cpu_s_per_frame", "maps_s": "frame_maps_s",
             "search_s": "frame_search_s", "eval_s": "frame_eval_s", "worker_eval_s": "frame_worker_eval_s",
             "barrier_wait_s": "frame_barrier_wait_s", "master_work_s": "frame_master_work_s",
             "master_intake_cpu_s": "frame_master_intake_cpu_s", "worker_ready_s": "frame_worker_ready_s"}


def summarise(rounds: list[dict], counts: list[int]) -> dict[str, float]:
    """The printed figures from each round's ``{"inprocess": figures, N: figures, ...}`` (module docstring)."""

    def over_rounds(values) -> float:
        return statistics.median(values)

    figures: dict[str, float] = {}
    for side in ["inprocess", *counts]:
        tag = "inprocess" if side == "inprocess" else f"local{side}"
        for key, name in SIDE_KEYS.items():
            values = [r[side][key] for r in rounds if key in r[side]]
            if values:
                figures[f"{name}_{tag}"] = over_rounds(values)
    for n in counts:
        figures[f"speedup_local{n}"] = over_rounds([r["inprocess"]["frame_s"] / r[n]["frame_s"] for r in rounds])
        figures[f"cpu_ratio_local{n}"] = over_rounds([r[n]["cpu_s"] / r["inprocess"]["cpu_s"] for r in rounds])
        figures[f"worker_rss_mb_local{n}"] = max(r[n]["rss_mb"] for r in rounds)
        figures[f"poses_identical_local{n}"] = int(all(r[n]["identical"] for r in rounds))
    figures["worker_rss_mb"] = max(figures[f"worker_rss_mb_local{n}"] for n in counts)
    figures["poses_identical"] = min(figures[f"poses_identical_local{n}"] for n in counts)
    return figures


@click.command("frame")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object of the figures.")
@click.option("--frames", "n_frames", type=click.IntRange(min=2), default=8, show_default=True,
              help="Frames tracked (the first, with its initialisation, is timed apart as frame0_s).")
@click.option("--cameras", type=click.IntRange(min=1), default=4, show_default=True)
@click.option("--size", default="656x490", show_default=True, metavar="WxH", help="Image size, px.")
@click.option("--iterations", type=click.IntRange(min=2), default=30, show_default=True,
              help="Iterations per stage (30 in the paper).")
@click.option("--local", "local_text", default="3", show_default=True, metavar="N[,M...]",
              help="Workers of the distributed run (a count or auto); several (2,3,auto) run one each, every round.")
@click.option("--rounds", type=click.IntRange(min=1), default=3, show_default=True,
              help="Interleaved repetitions of the whole comparison (in-process, local N..., in-process, ...).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--capture", "capture_path", type=click.Path(file_okay=False, exists=True), default=None,
              help="Track this capture's first --frames frames instead of a synthetic one.")
@click.option("--report-every", type=click.IntRange(min=1), default=None, metavar="N",
              help="Passed to hmcpso-master: iterations a worker runs between two reports [its default].")
@click.option("--map-scale", type=click.Choice(list(MAP_SCALES)), default=DEFAULT_MAP_SCALE, show_default=True,
              help="The maps' working resolution on both sides (hmcpso track --map-scale).")
def command(as_json, n_frames, cameras, size, iterations, local_text, rounds, seed, capture_path, report_every,
            map_scale):
    """Time and CPU per frame in one process and with --local N workers, interleaved; the split; memory."""
    width, height = parse_size(size)
    counts = parse_locals(local_text)
    with tempfile.TemporaryDirectory(prefix="hmcpso-bench-frame-") as tmp:
        tmp = Path(tmp)
        if capture_path is None:
            from hmcpso_dist.synth.writer import make_capture

            capture = make_capture(tmp / "capture", motion="walk", n_frames=n_frames, seed=seed, n_cameras=cameras,
                                   size=(width, height), write_masks=False)
            frames = None
            title = f"{cameras} x {width}x{height} synthetic, {n_frames} frames"
        else:
            from hmcpso_dist.capture.reader import Capture

            capture = Path(capture_path)
            with Capture.open(capture) as cap:
                frames = range(cap.start, min(cap.stop, cap.start + n_frames))
                sizes = sorted({f"{c.size[0]}x{c.size[1]}" for c in cap.cameras})
                title = f"{capture.name}: {len(cap.cameras)} x {','.join(sizes)}, frames {frames.start}:{frames.stop}"
            if len(frames) < 2:
                raise click.ClickException(f"{capture}: fewer than two frames to track")
        results = []
        for r in range(rounds):
            here = tmp / f"round{r}"
            got = {"inprocess": run_in_process(capture, here / "inprocess", seed, iterations, frames, map_scale)}
            poses = (here / "inprocess" / "poses.csv").read_bytes()
            for n in counts:
                got[n] = run_distributed(capture, here / f"local{n}", seed, iterations, n, report_every, frames,
                                         map_scale)
                got[n]["identical"] = (here / f"local{n}" / "poses.csv").read_bytes() == poses
            results.append(got)
    figures = summarise(results, counts)
    figures["rounds"] = rounds
    locals_shown = ",".join(str(n) for n in counts)
    emit(figures, as_json, f"frame time, H-MCPSO {iterations} iterations, {title}, maps at the {map_scale} scale, "
                           f"{rounds} interleaved round(s), "
                           f"in one process vs --local {locals_shown}",
         units={k: ("s" if k.startswith(("frame", "cpu_s")) else "MB" if "_mb" in k else "") for k in figures})
