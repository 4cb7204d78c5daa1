"""The distributed stage runner: the same interface as ``trackers.loop.LocalRunner``, over workers.

``track()`` drives :class:`DistributedRunner` unchanged:

* ``begin_frame(frame, maps, fitness)`` decides who owns which sub-swarm this
  frame (:func:`master.registry.assign_frame`) and sends every live worker the
  frame's maps once: each view's non-zero box, compressed unless the workers
  are this master's own (:mod:`hmcpso_dist.wire.map_codec`), encoded once for all;
* ``run_stage(plan)`` runs one stage: one ``stage`` message (``StagePlan.pack()``) to
  each owner, naming its sub-swarms, then the owners' reports as they stream
  in. The master computes its own iterations up to ``t`` (one span,
  ``advance_master_span``, with p^S_g of the sub-swarms after each) as soon as
  every sub-swarm has reported ``t`` (:mod:`master.barrier`), while the
  workers go on. The outcome is
  ``outcome_of(plan, [sub-swarm states..., master state])``: the numbers are
  those of ``run_stage`` in one process, bit for bit;
* ``end_frame(frame)`` returns the workers used, the failures seen and the
  frame's split of time and bytes (``trackers.stages.FrameEnd``).

The messages themselves are built and specified in
:mod:`hmcpso_dist.wire.run_messages`; what the master holds of a running stage is
:mod:`master.stage_state`'s, the iterations it computes itself
:mod:`master.own_iterations`', its timings :mod:`master.timings`'.

Streaming (a departure from the first design's step-by-step barrier on the wire, not
from its results): the ``stage`` message releases every iteration of the stage
at once. Within a stage a sub-swarm's update ``t + 1`` uses only its own state
(eq 1-2), so each worker runs its iterations back to back and reports without
waiting for the master. A report covers the iterations since the worker's
last one (``report_every`` of them, default :data:`DEFAULT_REPORT_EVERY`; the
stage's last iteration always ends one): the full state after the last, plus
the *trail* of the sub-swarm's best cost and position after each iteration
covered, which is all the master's eq 3-5 read of a sub-swarm. The master
takes the reports in order, computes its own iteration ``t`` as soon as every
sub-swarm's trail reaches ``t``, and keeps the latest full state of each for a
take-over (which then recomputes at most ``report_every`` iterations: the same
numbers, since an iteration is a pure function of its state and ids). Fewer,
larger messages: one report every ten iterations (the default) instead of
every one cuts a frame's reports from 540 to 72 at the paper's sizes (3
sub-swarms, 6 stages, 4 reports each with the initialisation's).

Failures (docs/architecture.md, "Failure handling"): every report carries the full sub-swarm state, and the
master keeps the latest one. When a worker is lost (its connection closed or
timed out, or it owes a report and has been silent for ``stall_timeout``), each
of its sub-swarms continues from its last reported state on a standby, else on
the least loaded survivor, else in the master itself
(:func:`master.registry.takeover_owner`); the new owner gets one ``stage``
message carrying that state and its iteration, and streams on from the next
one (from 0 when nothing was reported yet). A sub-swarm's iteration is a pure
function of its state and its ids, so the poses do not change.

Every message from a worker is validated (:func:`hmcpso_dist.wire.validate`
against the stage's shapes and ids), then checked by
:func:`master.checks.report_rejection`: the sender owns the swarm, the
iterations are the next ones, the trail and the evaluation count agree with
the state. Anything else is counted by kind (``MasterServer.drops``) and
dropped.

A well-formed report can still lie: the master re-evaluates every stage's
winner and a spot-checked sample of the other bests it reads
(:mod:`master.reevaluation`), and a lie is a *fault*: the worker is dropped
and the stage starts again from its plan without it.
"""

from __future__ import annotations

import logging
import os
import secrets
import time
from collections import Counter
from collections.abc import Callable

from hmcpso_dist import wire
from hmcpso_dist.trackers.stages import FrameEnd, StageOutcome, StagePlan, outcome_of, stage_fitness
from hmcpso_dist.wire import Expectations, Message, run_messages
from hmcpso_dist.wire.map_codec import DEFAULT_MAP_CODEC, MAP_CODECS, encode_frame_maps
from hmcpso_dist.wire.run_messages import TRAIL_COSTS, TRAIL_POSITIONS
from master.barrier import StageBarrier
from master.checks import report_rejection
from master.failures import BoundedList
from master.own_iterations import OwnIterations
from master.pool import BASE_SPECS, POLL_MS, WorkerPool
from master.reevaluation import BestReevaluator, SpotSample
from master.registry import WorkerInfo, assign_frame, takeover_owner
from master.server import MasterServer
from master.stage_state import ReportedState, StageState, TrailBest
from master.timings import FrameTimings, RunnerStats

#: ``report_every`` default. Each report costs both ends Python and ZeroMQ time; with the
#: master's swarm computed in spans, 10 (4 reports a sub-swarm and stage, with the
#: initialisation's) cost less CPU than 5 on 2 cores and no frame time (docs/benchmarks.md).
DEFAULT_REPORT_EVERY = 10

log = logging.getLogger("hmcpso.master")

FRAME_FAILURES_KEPT = 10  # failures kept in one frame's record (the rest are counted)
#: A worker sent frames it has not answered (nothing from it since) this many times is lost:
#: a peer that never reads would otherwise hold every frame's maps in its send queue.
UNANSWERED_FRAMES = 3


def _new_run_id() -> str:
    return f"{os.getpid():x}-{secrets.token_hex(4)}"


class DistributedRunner:
    """Runs stages across sub-swarm workers (see the module docstring).

    Parameters
    ----------
    server : MasterServer
    config : TrackerConfig
    cameras : sequence of Camera
        The capture's cameras, sent to every worker in its ``welcome``.
    model_name : str
        One of ``hmcpso_dist.body.layouts.MODELS`` (``"34dof"``, ``"31dof"``, ``"36dof"``).
    body : BodySpec
        The subject's body (calibrated or given), sent to every worker in its
        ``welcome`` with every dimension, so the workers' model is the master's.
    expect_workers : int
        Workers to wait for before the first frame (``--expect-workers``, ``--local``).
    join_timeout : float
        Seconds to wait for them.
    stall_timeout : float
        A worker that owes a report and has sent nothing for this long is lost.
    report_every : int
        Iterations a worker runs between two reports (the last one of
        a stage is always reported). Fewer messages cost the master and the
        workers less; a take-over recomputes at most this many iterations. The
        poses do not depend on it.
    run_json : dict, optional
        Its ``"distributed"`` entry is set to :meth:`run_record` after every frame (pass the
        ``run_record`` given to ``track()``, which writes it into run.json at the end).
    reevaluate : bool
        Re-evaluate the reported bests the master's swarm and the outcome read
        (False only when every worker that can join is one this master started).
    spot_check : float
        With ``reevaluate``, the fraction of reports whose bests that become p^S_g are re-evaluated
        (:class:`master.reevaluation.SpotSample`); every stage's winner always is. 1: all.
    spot_check_key : bytes, optional
        The spot check's key (default: a fresh one); the same key and seed draw the same reports.
    master_subswarms : int
        Sub-swarms the master runs itself every frame, the last ones (``--local auto`` on
        fewer cores than swarms: the master's process has a core of its own to fill).
    map_codec : {"up-zlib", "raw"}
        How each view's box of the maps travels (:mod:`hmcpso_dist.wire.map_codec`).
    """

    def __init__(self, server: MasterServer, config, cameras, model_name: str, body, *,
                 expect_workers: int = 0, join_timeout: float = 60.0, stall_timeout: float = 60.0,
                 report_every: int = DEFAULT_REPORT_EVERY, run_json: dict | None = None, reevaluate: bool = True,
                 spot_check: float = 1.0, spot_check_key: bytes | None = None, master_subswarms: int = 0,
                 map_codec: str = DEFAULT_MAP_CODEC):
        if report_every < 1:
            raise ValueError("report_every must be >= 1")
        self.report_every = int(report_every)
        self.reevaluate = reevaluate
        if map_codec not in MAP_CODECS:
            raise ValueError(f"map codec {map_codec!r}: expected one of {', '.join(MAP_CODECS)}")
        self.map_codec = map_codec
        if not 0 <= master_subswarms < max(1, config.stage_subswarms):
            raise ValueError(f"master_subswarms {master_subswarms} must leave the workers a sub-swarm")
        self.master_subswarms = int(master_subswarms)
        self.server = server
        self.run_json = run_json
        self.config = config
        self.seed = config.seed
        self.n_subswarms = config.stage_subswarms
        self.expect_workers = expect_workers
        self.join_timeout = join_timeout
        #: The run's own --local workers' LocalWorkers.restart_exited, set by whoever starts them: while
        #: the master waits for the join it restarts a worker that exited and says how many are given up.
        self.local_workers_given_up: Callable[[], int] | None = None
        #: The frame source's own wire form of a frame's maps (``ProcessFrameSource.encoded``: the maps
        #: child packs them in ``map_codec``), set by whoever makes the source; None: packed here.
        self.encoded_maps: Callable[[object], tuple[dict, dict] | None] | None = None
        self.stall_timeout = stall_timeout
        self.cameras, self.model_name = cameras, model_name
        self.run_id = _new_run_id()
        self.pool = WorkerPool(server, self.run_id, self._welcome_config(config, body), self._on_report,
                               self._on_lost)
        self.owners: dict[int, bytes | None] = {}
        self.frame: int | None = None
        self.fitness = None
        self.stage: StageState | None = None
        self.stats = RunnerStats()
        self.timings = FrameTimings(self.stats)
        self.frame_failures = BoundedList(FRAME_FAILURES_KEPT)
        self.frame_workers: set[str] = set()
        self.frame_worker_eval_s: Counter = Counter()  # worker name -> its reported evaluation seconds
        self.frame_map_bytes: dict[str, int] = {}  # worker name -> bytes of the frame message sent
        #: Report checks: best costs re-evaluated, mismatches, faults, stages started again.
        self.checks: Counter = Counter()
        self.reevaluator = BestReevaluator(reevaluate, self.checks, self._fault,
                                           SpotSample(spot_check, self.seed, spot_check_key))
        self._frame_reevaluated = 0  # checks["reevaluated"] at the frame's start
        self.own_iterations = OwnIterations(self.seed, self.report_every, self.stats, self.reevaluator,
                                            self.server.wake)
        self._waited_for_workers = False

    def _welcome_config(self, config, body) -> dict:
        return run_messages.welcome_config(config.to_dict(), self.model_name,
                                           type(body).from_model(body.model(self.model_name)).to_dict(), self.cameras,
                                           self.server.heartbeat_timeout)

    def use_body(self, body, config) -> None:
        """Track on with ``body`` and ``config`` from the next frame (the calibration's follow pass
        tracks with the starting body and the silhouettes alone; the run then tracks with the
        calibrated body): a new run id, and every worker welcomed again. The frame timings start
        afresh, so the run's record describes the track; its checks and failures go on counting.

        ``config`` must keep the seed and the sub-swarms (the stage layout the runner was made for).
        """
        if config.seed != self.seed or config.stage_subswarms != self.n_subswarms:
            raise ValueError("use_body keeps the runner's seed and sub-swarms")
        self.config = config
        self.run_id = _new_run_id()
        self.frame = self.fitness = None
        self.stats = RunnerStats()
        self.timings = FrameTimings(self.stats)
        self.own_iterations.close()
        self.own_iterations = OwnIterations(self.seed, self.report_every, self.stats, self.reevaluator,
                                            self.server.wake)
        self.pool.rewelcome(self.run_id, self._welcome_config(config, body))

    # ------------------------------------------------------------------ interface of LocalRunner

    @property
    def description(self) -> str:
        return f"distributed ({self.n_subswarms} sub-swarms over workers, protocol {wire.PROTOCOL_VERSION})"

    def begin_frame(self, frame: int, maps, pose_fitness) -> None:
        """Assign this frame's sub-swarms and send every live worker the frame's maps once."""
        self.pool.handle_traffic(0)
        if not self._waited_for_workers:
            self._waited_for_workers = True
            self.pool.wait_for(self.expect_workers, self.join_timeout, self.local_workers_given_up)
        self.pool.started = True
        self.frame = frame
        self.fitness = pose_fitness
        self.frame_failures = BoundedList(FRAME_FAILURES_KEPT)
        self.frame_workers = set()
        self.frame_worker_eval_s = Counter()
        self.frame_map_bytes = {}
        self._frame_reevaluated = self.checks["reevaluated"]
        self.timings.begin_frame()
        self._send_frame(frame, maps)
        workers = [w for w in self.pool.workers if w.ready_frame == frame]
        kept = self.master_subswarms if workers else 0
        owners = assign_frame(self.n_subswarms - kept, self.owners, workers)
        owners.update({s: None for s in range(self.n_subswarms - kept, self.n_subswarms)})
        if owners != self.owners:
            log.info("frame %d: %s", frame, self._describe(owners))
        self.owners = owners
        for info in self.pool.workers:
            info.swarms = {s for s, owner in owners.items() if owner == info.identity}

    def _send_frame(self, frame: int, maps) -> None:
        """Send every live worker ``frame``'s maps, encoded once; lose those that answered none of
        the last :data:`UNANSWERED_FRAMES` or cannot be sent it."""
        for info in self.pool.workers:
            info.swarms = set()
        if not self.pool.workers:
            return
        # The maps child's own encoding when it made these maps (master.prefetch), else packed here.
        encoded = self.encoded_maps(maps) if self.encoded_maps is not None else None
        description, arrays = encoded if encoded is not None else encode_frame_maps(maps, self.map_codec)
        frames = wire.encode(run_messages.frame_message(self.run_id, frame, description, arrays))
        message_bytes = sum(memoryview(part).nbytes for part in frames)
        now = time.monotonic()
        for info in self.pool.workers:
            if info.frame_sent_at is not None and info.last_seen < info.frame_sent_at:
                info.unanswered_frames += 1
                if info.unanswered_frames >= UNANSWERED_FRAMES:
                    self.pool.lose(info, f"sent nothing since its last {UNANSWERED_FRAMES} frames", "stalled")
                    continue
            else:
                info.unanswered_frames = 0
            info.frame_sent_at = now
            info.ready_after_s = None
            if self.server.send(info.identity, frames, copy=False):  # zero-copy: one encoding for all
                info.ready_frame = frame
                self.frame_map_bytes[info.name] = message_bytes
            else:
                self.pool.lose(info, "could not be sent the frame")

    def run_stage(self, plan: StagePlan) -> StageOutcome:
        """Run one stage over the workers; the same outcome as ``trackers.stages.run_stage(plan, seed, fitness)``."""
        if plan.frame != self.frame:
            raise ValueError(f"stage of frame {plan.frame} while frame {self.frame} is loaded")
        for s in range(plan.n_subswarms):  # a plan may have more sub-swarms than the frame's assignment
            if s not in self.owners:
                self._assign_owner(s, takeover_owner(self.pool.workers, self.frame))
        while True:
            stage = self._start(plan)
            self._drive(stage)
            if not stage.restart and self._verify_final(stage):
                break
            # a fault: the worker is gone and its sub-swarms have new owners; every sub-swarm
            # starts again from the plan (the last verified state), so the outcome is the fault-free one
            self.checks["restarted_stages"] += 1
            self.pool.failures.record("restart", f"frame {plan.frame} stage {plan.stage} ({plan.label}): "
                                                 "starting the stage again without the faulty worker(s)")
        states = [s.state() if isinstance(s, ReportedState) else s for s in stage.states]
        if plan.has_master:
            states.append(stage.master_state)
        self.stage = None
        self.stats.stages += 1
        self.stats.barriers += plan.iterations
        for s, owner in self.owners.items():
            self.frame_workers.add(self.pool.name(owner) if owner is not None else "master")
        return outcome_of(plan, states, stage.evaluations)

    def _drive(self, stage: StageState) -> None:
        """Run the stage's barrier until it is done or a fault calls for a restart."""
        barrier, own = stage.barrier, self.own_iterations
        stall_check = time.monotonic()
        try:
            while not barrier.done and not stage.restart:
                worked = own.collect(stage)
                due = None if own.busy else barrier.master_due()
                if due is not None:  # the master's next span starts in its thread; the loop goes on
                    # (in the loop where the master runs a sub-swarm too: the cores are full)
                    in_thread = all(owner is not None for owner in self.owners.values())
                    own.master_span(stage, due, barrier.master_due_through(), self.fitness, in_thread)
                    worked = True
                if own.advance_unowned(stage, self.owners, self.fitness):
                    worked = True
                if worked:
                    self._traffic(0)
                    continue
                self._traffic(POLL_MS)  # a span done wakes it (MasterServer.wake)
                now = time.monotonic()
                if now - stall_check > 0.1:
                    stall_check = now
                    self._check_stalls(stage)
        finally:
            own.collect(stage, wait=True)  # a fault, or an error: the span under way ends before the stage

    def _traffic(self, timeout_ms: float) -> None:
        """Handle the workers' traffic: the seconds blocked waiting for it are the barrier's wait, the
        rest (receiving, decoding and checking reports) the master's work, which grows with the reports.

        Blocked while its own swarm's span runs, the master is not waiting but computing (the poll
        ends when the span does, ``MasterServer.wake``): those seconds are its work, and the span's
        own are not counted again. ``intake_cpu_s`` is this thread's CPU here, the intake alone."""
        own_span = self.own_iterations.busy
        started, cpu, blocked = time.perf_counter(), time.thread_time(), self.server.poll_blocked_s
        self.pool.handle_traffic(timeout_ms)
        waited = 0.0 if own_span else self.server.poll_blocked_s - blocked
        self.stats.intake_cpu_s += time.thread_time() - cpu
        self.stats.wait_s += waited
        self.stats.master_s += time.perf_counter() - started - waited

    def _verify_final(self, stage: StageState) -> bool:
        """The stage's winner re-evaluated (:meth:`BestReevaluator.verify_final`), timed as the master's work."""
        started = time.perf_counter()
        verified = self.reevaluator.verify_final(stage)
        self.stats.master_s += time.perf_counter() - started
        return verified

    def _fault(self, identity: bytes, detail: str) -> None:
        """A worker's report is false: it is lost (kind ``fault``) and the stage starts again without it."""
        self.checks["faults"] += 1
        if self.stage is not None:
            self.stage.restart = True
        info = self.pool.registry.get(identity)
        if info is not None:
            self.pool.lose(info, f"fault: {detail}", "fault", bye="declared lost: its report was false")

    def end_frame(self, frame: int) -> FrameEnd:
        """The workers used, the failures seen and the frame's split of time and bytes."""
        self.pool.handle_traffic(0)
        ready = [w.ready_after_s for w in self.pool.workers if w.ready_frame == frame and w.ready_after_s is not None]
        self.stats.ready_s += max(ready, default=0.0)
        spent = self.timings.end_frame()
        if self.run_json is not None:
            self.run_json["distributed"] = self.run_record()
        runtime = {
            "barrier_wait_s": spent["barrier_wait_s"],
            "master_work_s": spent["master_work_s"],
            "master_intake_cpu_s": spent["master_intake_cpu_s"],
            "worker_ready_s": spent["worker_ready_s"],
            "master_eval_s": spent["eval_s"] - spent["worker_eval_s"],
            "worker_eval_s": dict(sorted(self.frame_worker_eval_s.items())),
            "map_bytes": dict(sorted(self.frame_map_bytes.items())),
            "reevaluations": self.checks["reevaluated"] - self._frame_reevaluated,
        }
        return FrameEnd(sorted(self.frame_workers), self.frame_failures.as_list(), runtime)

    # ------------------------------------------------------------------ status

    def status(self) -> str:
        """One line for the progress display."""
        n = len(self.pool)
        owning = {o for o in self.owners.values() if o is not None}
        line = f"workers {n} alive ({sum(1 for w in self.pool.workers if w.identity not in owning)} standby)"
        if self.pool.lost:
            line += f", {self.pool.lost} lost"
        dropped = sum(self.server.drops.values())
        if dropped:
            line += f", {dropped} msgs dropped"
        return line

    def run_record(self) -> dict:
        """What run.json records of the distributed run (its ``"distributed"`` entry)."""
        return {
            "run_id": self.run_id,
            "protocol": wire.PROTOCOL_VERSION,
            "workers_joined": self.pool.joined,
            "workers_lost": self.pool.lost,
            "workers_rejected": self.pool.rejected,
            "failures": self.pool.failures.summary()["first"],
            "failure_counts": self.pool.failures.summary()["counts"],
            "dropped_messages": self.server.drop_summary(),
            "failed_sends": self.server.send_failure_summary(),
            "checks": dict(sorted(self.checks.items())),
            "reevaluated_reports": self.reevaluate,
            "spot_check": self.reevaluator.record(),
            "master_subswarms": self.master_subswarms,
            "map_codec": self.map_codec,
            **self.timings.record(),
        }

    def close(self, reason: str = "run finished") -> None:
        """Tell every worker the run is over (they exit), and end the master swarm's thread."""
        self.own_iterations.close()
        self.pool.close(reason)

    # ------------------------------------------------------------------ workers

    def _describe(self, owners) -> str:
        parts = [f"sub-swarm {s} on {self.pool.name(owners[s])}" for s in sorted(owners)]
        standby = [w.name for w in self.pool.workers if w.identity not in set(owners.values())]
        if standby:  # a few names: the pool may hold hundreds
            parts.append(f"standby {', '.join(standby[:5])}" + (f" and {len(standby) - 5} more"
                                                                 if len(standby) > 5 else ""))
        return "; ".join(parts)

    def _on_lost(self, info: WorkerInfo, reason: str, kind: str = "lost") -> None:
        """A worker left the pool: hand its sub-swarms on, from their last reported states
        (or, after a fault, let the stage start again without it: see :meth:`run_stage`)."""
        where = f"frame {self.frame}"
        if self.stage is not None:
            plan = self.stage.plan
            where += f" stage {plan.stage} ({plan.label}) iteration {self.stage.barrier.released}"
        orphans = sorted(s for s, owner in self.owners.items() if owner == info.identity)
        silent = time.monotonic() - info.last_seen
        text = f"worker {info.name} lost at {where}: {reason} (silent {silent:.2f} s)"
        if not orphans:
            self.frame_failures.append(self.pool.failures.record(kind, f"{text} (it owned no sub-swarm)"))
            return
        moves = []
        for s in orphans:
            new = takeover_owner(self.pool.workers, self.frame) if self.frame is not None else None
            self._assign_owner(s, new)
            moves.append((s, new))
            if self.stage is not None and not self.stage.restart:
                self._resume_on(s, new)
        detail = ", ".join(f"sub-swarm {s} -> {self.pool.name(new)}" for s, new in moves)
        self.frame_failures.append(self.pool.failures.record(kind, f"{text}; {detail}"))

    def _assign_owner(self, swarm: int, owner: bytes | None) -> None:
        """``swarm`` is ``owner``'s from now on (None: the master's)."""
        self.owners[swarm] = owner
        if owner is not None:
            self.pool.registry.get(owner).swarms.add(swarm)

    def _lose_unsendable(self, identity: bytes, reason: str) -> None:
        """Lose the worker ``identity`` (if still in the pool) that could not be sent a message."""
        info = self.pool.registry.get(identity)
        if info is not None:
            self.pool.lose(info, reason, "send")

    def _check_stalls(self, stage: StageState) -> None:
        owing = {self.owners[s] for s in range(stage.plan.n_subswarms)
                 if self.owners.get(s) is not None and stage.barrier.owes(s)}
        self.pool.check_stalls(owing, self.stall_timeout)

    # ------------------------------------------------------------------ the stage

    def _start(self, plan: StagePlan) -> StageState:
        specs = {**BASE_SPECS, "report": run_messages.report_spec(plan.subswarm_particles, plan.dimensions)}
        expectations = Expectations(specs, ids={"run": self.run_id, "frame": plan.frame, "stage": plan.stage})
        barrier = StageBarrier(plan.n_subswarms, plan.iterations, plan.has_master)
        fitness = stage_fitness(plan, self._timed_fitness)
        stage = StageState(plan, barrier, expectations, fitness, [None] * plan.n_subswarms)
        self.stage = stage
        by_owner: dict[bytes, list[int]] = {}
        for s in range(plan.n_subswarms):
            owner = self.owners.get(s)
            if owner is not None:
                by_owner.setdefault(owner, []).append(s)
        failed = []
        for owner, swarms in by_owner.items():
            message = run_messages.stage_message(self.run_id, plan, swarms, self._report_every(plan))
            if not self.server.send(owner, message):
                failed.append(owner)
        for owner in failed:
            self._lose_unsendable(owner, "could not be sent the stage")
        return stage

    def _report_every(self, plan: StagePlan) -> int:
        return min(self.report_every, plan.iterations)  # a worker refuses more than the stage has

    def _resume_on(self, swarm: int, owner: bytes | None) -> None:
        """Continue ``swarm`` of the running stage on ``owner`` from its last reported state: one
        ``stage`` message, after which the new owner streams on (from 0 when none was reported)."""
        stage = self.stage
        if owner is None:
            return  # OwnIterations.advance_unowned catches it up
        reported = stage.barrier.reported[swarm]
        state = stage.states[swarm].arrays if reported >= 0 else None
        message = run_messages.stage_message(self.run_id, stage.plan, [swarm], self._report_every(stage.plan),
                                             resume=(reported, state))
        if not self.server.send(owner, message):
            self._lose_unsendable(owner, "could not be sent a sub-swarm to continue")

    def _on_report(self, info: WorkerInfo, message: Message, now: float) -> None:
        """A joined worker's ``report``: validated and checked against the running stage, then held
        (a fault ends the stage; anything else wrong is dropped and counted)."""
        stage = self.stage
        identity = info.identity
        if stage is None:
            self.server.drop("stale", identity, f"report of frame {message.frame} stage {message.stage} "
                                                "outside a stage")
            return
        if not self.server.accepts(message, stage.expectations, identity):
            return
        plan = stage.plan
        rejection = report_rejection(plan, message, identity, self.owners, stage.barrier.reported)
        if rejection is not None:
            kind, detail = rejection
            if kind == "fault":
                self._fault(identity, detail)
            else:
                self.server.drop(kind, identity, detail)
            return
        s, t = message.swarm, message.iteration
        trail_costs, trail_positions = message.arrays[TRAIL_COSTS], message.arrays[TRAIL_POSITIONS]
        covered = trail_costs.shape[0]
        first = t - covered + 1
        self.pool.registry.seen(identity, now)
        eval_s = message.meta.get("eval_s")
        if isinstance(eval_s, float) and 0 <= eval_s < 1e6:
            self.stats.worker_eval_s += eval_s
            self.frame_worker_eval_s[self.pool.name(identity)] += eval_s
        drawn = self.reevaluator.draws(plan.frame, plan.stage, s, t)
        stage.hold_state(s, ReportedState(message.arrays, t, identity),
                         [TrailBest(float(c), p, identity, drawn) for c, p in zip(trail_costs, trail_positions)])
        stage.barrier.record(s, first, t)
        stage.evaluations += covered * plan.subswarm_particles

    def _timed_fitness(self, poses):
        started = time.perf_counter()
        costs = self.fitness(poses)
        self.stats.eval_s += time.perf_counter() - started
        return costs
