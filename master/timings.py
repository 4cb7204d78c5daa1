"""Where the master's time goes, summed over the run and split by frame, for run.json.

The frame benchmark (docs/benchmarks.md) reads the split: the master blocked
waiting for reports, its own work, the fitness evaluations of the master and
of the workers. Frame 0 (the initialisation, numba compilation) is kept
apart; the later frames are summed, so run.json's size stays flat with the
frame count.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field


@dataclass
class RunnerStats:
    """Seconds spent by the master, summed over the run (the frame benchmark's split)."""

    wait_s: float = 0.0  # blocked at the barrier, waiting for reports, with no span of its own swarm under way
    master_s: float = 0.0  # its own swarm, any sub-swarm it runs itself, report intake and re-evaluations
    eval_s: float = 0.0  # the fitness evaluations of master_s (its swarm's spans run in a thread, within it)
    intake_cpu_s: float = 0.0  # CPU of the loop's thread taking reports in (thread_time: no wait for a core)
    worker_eval_s: float = 0.0  # the workers' evaluations, as they report them
    ready_s: float = 0.0  # from sending a frame to the last worker's word that it has loaded it (the master's clock)
    stages: int = 0
    barriers: int = 0
    counts: Counter = field(default_factory=Counter)


class FrameTimings:
    """The :class:`RunnerStats` seconds of each frame: the first apart, the later ones summed.

    Parameters
    ----------
    stats : RunnerStats
        The run's running sums, read at each frame's start and end.
    """

    def __init__(self, stats: RunnerStats):
        self.stats = stats
        self.frames_timed = 0
        self.first_frame: dict[str, float] | None = None
        self.later_frames: dict[str, float] = {}
        self._frame_start: dict[str, float] | None = None

    def now(self) -> dict[str, float]:
        """The sums so far: ``eval_s`` (master and workers), ``worker_eval_s``, ``barrier_wait_s``,
        ``master_work_s``, ``master_intake_cpu_s``, ``worker_ready_s``."""
        st = self.stats
        return {"eval_s": st.eval_s + st.worker_eval_s, "worker_eval_s": st.worker_eval_s,
                "barrier_wait_s": st.wait_s, "master_work_s": st.master_s, "master_intake_cpu_s": st.intake_cpu_s,
                "worker_ready_s": st.ready_s}

    def begin_frame(self) -> None:
        self._frame_start = self.now()

    def end_frame(self) -> dict[str, float]:
        """Add the frame's seconds, since :meth:`begin_frame`, and return them (keys of :meth:`now`)."""
        now = self.now()
        start = self._frame_start or {k: 0.0 for k in now}
        spent = {k: now[k] - start[k] for k in now}
        self.frames_timed += 1
        if self.first_frame is None:
            self.first_frame = spent
        else:
            for k, v in spent.items():
                self.later_frames[k] = self.later_frames.get(k, 0.0) + v
        return spent

    def record(self) -> dict:
        """run.json's ``timing_s`` (the run's sums), ``timing_first_frame`` and
        ``timing_mean_later_frames``."""
        st = self.stats
        return {
            "timing_s": {"barrier_wait": st.wait_s, "master_work": st.master_s,
                         "master_eval": st.eval_s, "worker_eval": st.worker_eval_s,
                         "master_intake_cpu": st.intake_cpu_s, "worker_ready": st.ready_s},
            "timing_first_frame": dict(self.first_frame or {}),
            "timing_mean_later_frames": {k: v / max(1, self.frames_timed - 1)
                                         for k, v in self.later_frames.items()},
        }
