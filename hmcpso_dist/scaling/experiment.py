"""The scaling runs: one capture tracked by ``hmcpso-master`` and N ``hmcpso-worker`` processes per point.

A point is a mode, a worker count and a delay. Strong scaling keeps the paper's
3 x 5 + 5 particles (3 sub-swarms of 5 and the master's 5) whatever the worker
count, so workers beyond 3 stand by; weak scaling gives every worker one
sub-swarm of 5 (``--subswarms N --particles 5 (N + 1)``).

Each worker runs in its own network namespace (``scaling.netns``) and reaches
the master through the relay (``scaling.relay``), which adds the point's
delay and counts each link's bytes; without root both stay on loopback
(``fallback`` in the results says so). The programs are the real ones, run as
a user runs them (``python -m master.cli``, ``ip netns exec NS python -m
workers.cli``), with CURVE keys. Per frame the results hold the journal's
search and maps seconds, the master's split (the wait for the slowest sub-swarm,
its own work, each worker's evaluation seconds and the maps' bytes sent to
each), the bytes each link carried and the CPU seconds of
every process and the time it waited for a core (``scaling.sched``, sampled as each journal
record appears); per
run, the medians of the master's split over the frames after frame 0, each
process's CPU share and, where the capture has ground truth, the eq-15 error.
"""

from __future__ import annotations

import json
import os
import re
import statistics
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.scaling.netns import Links, NetnsUnavailable, unavailable_reason
from hmcpso_dist.scaling.probe import EchoServer
from hmcpso_dist.scaling.relay import Relay
from hmcpso_dist.scaling.sched import SchedClock, children

SUBSWARM_PARTICLES = 5  # the paper's swarm size (3 x 5 + 5)
STRONG_SUBSWARMS = 3
STAGES = 6  # the regular frame's hierarchy stages (trackers.schedules)
RUN_TIMEOUT_S = 3600.0


@dataclass(frozen=True)
class Point:
    """One run of the grid."""

    mode: str  # "strong" or "weak"
    workers: int
    delay_s: float

    @property
    def subswarms(self) -> int:
        return STRONG_SUBSWARMS if self.mode == "strong" else self.workers

    @property
    def particles(self) -> int:
        return SUBSWARM_PARTICLES * (self.subswarms + 1)

    @property
    def name(self) -> str:
        return f"{self.mode}-w{self.workers}-d{self.delay_s * 1e3:g}ms"


@dataclass(frozen=True)
class Settings:
    """What every point of an experiment shares."""

    frames: int
    iterations: int
    seed: int = 0
    rate_bit_s: float | None = None
    report_every: int = 10
    #: The subject's BODY.toml (``hmcpso body``), calibrated once for every point; None: the
    #: average body (``--no-calibrate``).
    body: Path | None = None


def grid(modes, workers, delays_s) -> list[Point]:
    """Every mode x worker count x delay, in that order."""
    return [Point(m, w, d) for m in modes for w in workers for d in delays_s]


def quick_grid() -> list[Point]:
    """The ``--quick`` points: the fit point (strong, 1 worker, no delay) and two the model predicts."""
    return [Point("strong", 1, 0.0), Point("strong", 2, 0.0), Point("weak", 2, 1e-3)]


class _Launched:
    """A program started with its output in a log file."""

    def __init__(self, args, log: Path):
        self.log = log
        self.handle = open(log, "wb")
        self.popen = subprocess.Popen(args, stdout=self.handle, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def stop(self) -> None:
        if self.popen.poll() is None:
            self.popen.terminate()
            try:
                self.popen.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        self.handle.close()


def measure_round_trip(delay_s: float, links: Links | None, count: int = 50) -> dict:
    """The round trip from worker 0's side through a relay of ``delay_s`` to an echo server, and the
    same through an undelayed relay: the difference is what the delay really adds.

    Returns
    -------
    dict
        ``requested_s``, ``median_s`` (median of ``count`` ping-pongs, delayed), ``base_median_s``
        (undelayed) and ``added_s``, seconds.
    """
    echo = EchoServer()
    try:
        figures = {}
        for key, delay in (("base", 0.0), ("delayed", delay_s)):
            address = links.root_address(0) if links else "127.0.0.1"
            with Relay([address], ("127.0.0.1", echo.port), delay) as relay:
                prefix = links.exec_prefix(0) if links else ()
                out = subprocess.run([*prefix, sys.executable, "-m", "hmcpso_dist.scaling.probe", address,
                                      str(relay.ports[0]), str(count)], capture_output=True, text=True, timeout=60)
                if out.returncode != 0:
                    raise HmcpsoError(f"round-trip probe through {address}: {out.stderr.strip()[-300:]}")
                figures[key] = json.loads(out.stdout)
    finally:
        echo.close()
    return {"requested_s": delay_s, "median_s": figures["delayed"]["median_s"],
            "base_median_s": figures["base"]["median_s"],
            "added_s": figures["delayed"]["median_s"] - figures["base"]["median_s"]}


def _wait_for(process: _Launched, pattern: str, timeout: float) -> re.Match:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        match = re.search(pattern, process.text())
        if match:
            return match
        if process.popen.poll() is not None:
            break
        time.sleep(0.05)
    state = f"exited {process.popen.returncode}" if process.popen.poll() is not None else f"silent for {timeout:g} s"
    raise HmcpsoError(f"hmcpso-master {state} before it listened; see {process.log}")


def run_point(capture: Path, frames: range, out: Path, keys: Path, point: Point, settings: Settings,
              links: Links | None) -> dict:
    """Track ``frames`` of ``capture`` at ``point`` with ``hmcpso-master`` and its workers.

    Parameters
    ----------
    capture : Path
    frames : range
        Frame indices tracked.
    out : Path
        The experiment's folder: the run goes to ``out / point.name``, the logs to ``out / "logs"``.
    keys : Path
        CURVE keys of ``hmcpso keys generate`` with a worker key ``w<i>`` per worker.
    point : Point
    settings : Settings
    links : Links or None
        The worker namespaces (worker i in ``links.namespace(i)``); None: loopback.

    Returns
    -------
    dict
        The point (mode, workers, delay_s, subswarms, particles, name); ``frames``, one dict per frame
        (search, maps and wall seconds, bytes up and down per worker, CPU and core-wait seconds per
        process); medians over the frames after frame 0 (``frame_s``, bytes per worker, CPU); the
        master's split (``split_later_frames``); each process's CPU share; ``accuracy`` (eq 15,
        None without ground truth).
    """
    result = out / point.name
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    master = _Launched([sys.executable, "-m", "master.cli", str(capture), "--out", str(result), "--force",
                        "--expect-workers", str(point.workers), "--bind", "tcp://127.0.0.1:0", "--keys", str(keys),
                        "--seed", str(settings.seed), "--iterations", str(settings.iterations),
                        "--subswarms", str(point.subswarms), "--particles", str(point.particles),
                        "--report-every", str(settings.report_every), "--frames", f"{frames.start}:{frames.stop}",
                        # every report re-evaluated, as measured; the model scales that part by the spot check's q
                        "--spot-check", "1",
                        *(["--body", str(settings.body)] if settings.body else ["--no-calibrate"])],
                       logs / f"{point.name}-master.log")
    workers: list[_Launched] = []
    relay = None
    try:
        port = int(_wait_for(master, r"listening on tcp://127\.0\.0\.1:(\d+)", 120).group(1))
        addresses = [links.root_address(i) if links else "127.0.0.1" for i in range(point.workers)]
        relay = Relay(addresses, ("127.0.0.1", port), point.delay_s)
        for i in range(point.workers):
            prefix = links.exec_prefix(i) if links else ()
            workers.append(_Launched([*prefix, sys.executable, "-m", "workers.cli", "--master",
                                      f"tcp://{addresses[i]}:{relay.ports[i]}", "--name", f"w{i}", "--keys",
                                      str(keys), "--key-name", f"w{i}"], logs / f"{point.name}-w{i}.log"))
        samples = _follow(master, workers, result / "journal")
        edges = sorted(p.stat().st_mtime_ns / 1e9 for p in (result / "journal").glob("frame_*.json"))
        link_bytes = relay.between(edges)
    finally:
        for process in [master, *workers]:
            process.stop()
        if relay is not None:
            relay.close()
    if master.popen.returncode != 0:
        raise HmcpsoError(f"hmcpso-master failed at {point.name} (exit {master.popen.returncode}); "
                          f"see {master.log}")
    return _figures(capture, result, point, samples, link_bytes)


def _follow(master: _Launched, workers: list[_Launched], journal: Path) -> list[dict]:
    """One sample per journal record as it appears (CPU and core wait so far per process); the first
    sample is taken when the workers start."""
    worker_pids = [w.popen.pid for w in workers]
    clock = SchedClock()
    maps_pids: set[int] = set()  # the maps child (and any other child), read on after it has exited

    def sample() -> dict:
        master_cpu, master_wait = clock.read(master.popen.pid)
        maps_pids.update(children(master.popen.pid))
        maps = [clock.read(pid) for pid in sorted(maps_pids)]
        per_worker = [clock.read(pid) for pid in worker_pids]
        return {"t": time.monotonic(), "master_cpu_s": master_cpu,
                "master_runq_s": master_wait, "maps_cpu_s": sum(c for c, _ in maps),
                "maps_runq_s": sum(w for _, w in maps), "worker_cpu_s": [c for c, _ in per_worker],
                "worker_runq_s": [w for _, w in per_worker]}

    samples = [sample()]
    seen = 0
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while master.popen.poll() is None and time.monotonic() < deadline:
        done = len(list(journal.glob("frame_*.json"))) if journal.is_dir() else 0
        if done > seen:
            seen = done
            samples.append(sample())
        time.sleep(0.01)  # a frame is tens of milliseconds at least; this loop shares the cores
    if master.popen.poll() is None:
        raise HmcpsoError(f"hmcpso-master did not finish within {RUN_TIMEOUT_S:.0f} s; see {master.log}")
    done = len(list(journal.glob("frame_*.json"))) if journal.is_dir() else 0
    if done > seen:  # the master wrote its last records and exited between two looks: its last figures
        samples.append(sample())
    return samples


def _figures(capture: Path, result: Path, point: Point, samples: list[dict],
             link_bytes: list[list[tuple[int, int]]]) -> dict:
    """The point's figures; ``link_bytes``: per link, ``(up, down)`` per frame (``Relay.between``)."""
    records = sorted((json.loads(p.read_text()) for p in (result / "journal").glob("frame_*.json")),
                     key=lambda r: r["frame"])
    frames = []
    names = [f"w{i}" for i in range(point.workers)]
    for k, record in enumerate(records):
        before, after = samples[min(k, len(samples) - 1)], samples[min(k + 1, len(samples) - 1)]
        runtime = record["runtime"]  # the master's split of the frame (docs/formats.md, journal)
        frames.append({
            "frame": record["frame"], "search_s": record["wall_s"], "maps_s": record["maps_s"],
            "wall_s": record["wall_s"] + record["maps_s"], "evaluations": record["evaluations"],
            "initialised": record["initialised"],
            "bytes_up": [link[k][0] for link in link_bytes],
            "bytes_down": [link[k][1] for link in link_bytes],
            # a standby owns no sub-swarm, so reports no evaluations
            "worker_eval_s": [runtime["worker_eval_s"].get(n, 0.0) for n in names],
            "map_bytes": [runtime["map_bytes"].get(n, 0) for n in names],
            "barrier_wait_s": runtime["barrier_wait_s"],
            "master_work_s": runtime["master_work_s"],
            "master_intake_cpu_s": runtime.get("master_intake_cpu_s", float("nan")),
            "reevaluations": runtime.get("reevaluations", 0),
            **{key: after[key] - before[key] for key in ("master_cpu_s", "master_runq_s", "maps_cpu_s",
                                                          "maps_runq_s")},
            **{key: [a - b for a, b in zip(after[key], before[key])] for key in ("worker_cpu_s", "worker_runq_s")},
        })
    later = [f for f in frames if not f["initialised"]] or frames[1:]
    cpu_share = _cpu_share(samples)
    figures = {
        **asdict(point), "name": point.name, "subswarms": point.subswarms, "particles": point.particles,
        "frames": frames,
        "frame_s": statistics.median(f["wall_s"] for f in later) if later else float("nan"),
        "evaluations_per_frame": statistics.median(f["evaluations"] for f in later) if later else 0,
        "bytes_up_per_worker_frame": _median_per_worker(later, "bytes_up"),
        "bytes_down_per_worker_frame": _median_per_worker(later, "bytes_down"),
        "worker_cpu_s_per_frame": _median_per_worker(later, "worker_cpu_s"),
        "worker_eval_s_per_frame": _median_per_worker(later, "worker_eval_s"),
        "map_bytes_per_worker_frame": _median_per_worker(later, "map_bytes"),
        "barrier_wait_s_per_frame": statistics.median(f["barrier_wait_s"] for f in later) if later else float("nan"),
        "master_work_s_per_frame": statistics.median(f["master_work_s"] for f in later) if later else float("nan"),
        "reevaluations_per_frame": statistics.median(f["reevaluations"] for f in later) if later else float("nan"),
        "worker_runq_s_per_frame": _median_per_worker(later, "worker_runq_s"),
        "master_runq_s_per_frame": statistics.median(f["master_runq_s"] for f in later) if later else float("nan"),
        "maps_cpu_s_per_frame": statistics.median(f["maps_cpu_s"] for f in later) if later else float("nan"),
        "cpu_share_after_frame0": cpu_share,
        "split_later_frames": _split(later),
        "poses_csv": str(result / "poses.csv"),
    }
    figures["accuracy"] = _accuracy(capture, result)
    return figures


def _split(later: list[dict]) -> dict:
    """The master's split of a frame: medians over the frames after frame 0 of the journal's per-frame
    figures (the workers' evaluation seconds summed over the workers)."""
    if not later:
        return {}
    return {"worker_eval_s": statistics.median(sum(f["worker_eval_s"]) for f in later),
            "master_work_s": statistics.median(f["master_work_s"] for f in later),
            "master_intake_cpu_s": statistics.median(f["master_intake_cpu_s"] for f in later),
            "barrier_wait_s": statistics.median(f["barrier_wait_s"] for f in later)}


def _cpu_share(samples: list[dict]) -> dict:
    """Each process's CPU seconds over the wall seconds from frame 0's record to the last: the share of
    a core it got (NaN with fewer than two records)."""
    if len(samples) < 3:
        return {"master": float("nan"), "maps": float("nan"), "workers": []}
    first, last = samples[1], samples[-1]
    span = last["t"] - first["t"]
    return {"master": (last["master_cpu_s"] - first["master_cpu_s"]) / span,
            "maps": (last["maps_cpu_s"] - first["maps_cpu_s"]) / span,
            "workers": [(a - b) / span for a, b in zip(last["worker_cpu_s"], first["worker_cpu_s"])]}


def _median_per_worker(frames: list[dict], key: str) -> list[float]:
    if not frames:
        return []
    return [statistics.median(f[key][i] for f in frames) for i in range(len(frames[0][key]))]


def _accuracy(capture: Path, result: Path) -> dict | None:
    """Eq-15 error of the run against the capture's ground truth (None without ground truth)."""
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.evaluation.metrics import error_table

    with Capture.open(capture) as cap:
        truth = cap.truth_trc
    if truth is None:
        return None
    table = error_table(result / "joints.trc", truth)
    return {"mean_mm": table.mean_mm, "std_mm": table.std_mm, "per_frame_mm": table.frame_mean_mm.tolist()}


def run_scaling(capture: Path, out: Path, points: list[Point], settings: Settings, progress=print) -> dict:
    """Run every point (namespaces where they can be made, loopback otherwise); the results as a dict.

    Parameters
    ----------
    capture : Path
        The capture folder (ground truth, where it has one, gives the accuracy).
    out : Path
        Folder for the runs, logs and keys.
    points : list of Point
    settings : Settings
    progress : callable
        Called with one line per event (the fallback to loopback among them).

    Returns
    -------
    dict
        ``network`` (namespaces or loopback, and why), ``round_trips`` per delay, ``settings`` and
        ``points`` (one dict per point: see :func:`run_point`).
    """
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.commands.keys import generate_keys

    with Capture.open(capture) as cap:
        frames = range(cap.start, min(cap.stop, cap.start + settings.frames))
    if len(frames) < 2:
        raise HmcpsoError(f"{capture}: fewer than two frames to track")
    out.mkdir(parents=True, exist_ok=True)
    most = max(p.workers for p in points)
    keys = out / "keys"
    generate_keys(keys, [f"w{i}" for i in range(most)], force=True)
    reason = unavailable_reason()
    links = None
    if reason is None:
        try:
            links = Links(most, settings.rate_bit_s).build()
        except NetnsUnavailable as exc:
            reason = str(exc)
    network = {"namespaces": links is not None, "fallback": None}
    if links is None:
        network["fallback"] = (f"loopback: {reason}; workers share the master's network stack"
                               + ("; no rate limit (tc on loopback would slow everything)"
                                  if settings.rate_bit_s else ""))
        progress(f"scaling: namespaces unavailable, falling back to {network['fallback']}")
    try:
        round_trips = {}
        for delay in sorted({p.delay_s for p in points}):
            round_trips[f"{delay:g}"] = measure_round_trip(delay, links)
            progress(f"scaling: round trip {delay * 1e3:g} ms requested, "
                     f"{round_trips[f'{delay:g}']['added_s'] * 1e3:.3f} ms added (measured)")
        done = []
        for point in points:
            started = time.monotonic()
            done.append(run_point(capture, frames, out, keys, point, settings, links))
            progress(f"scaling: {point.name} {done[-1]['frame_s']:.3f} s/frame "
                     f"({time.monotonic() - started:.0f} s)")
    finally:
        if links is not None:
            links.close()
    return {"network": network, "round_trips": round_trips, "cores": len(os.sched_getaffinity(0)),
            "settings": {**asdict(settings), "body": str(settings.body) if settings.body else None},
            "capture": str(capture), "frames": [frames.start, frames.stop],
            "stages": STAGES, "points": done}
