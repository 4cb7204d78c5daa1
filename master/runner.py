"""The distributed stage runner: the same interface as ``trackers.loop.LocalRunner``, over workers.

``track()`` drives :class:`DistributedRunner` unchanged:

* ``begin_frame(frame, maps, fitness)`` decides who owns which sub-swarm this
  frame (:func:`master.registry.assign_frame`) and sends every live worker the
  frame's maps once, zero-copy (``FrameMaps.to_buffers()``);
* ``run(plan)`` runs one stage: one ``stage`` message (``StagePlan.pack()``) to
  each owner, naming its sub-swarms, then the owners' reports as they stream
  in. The master computes its own iterations up to ``t`` (one span,
  ``advance_master_span``, with p^S_g of the sub-swarms after each) as soon as
  every sub-swarm has reported ``t`` (:mod:`master.barrier`), while the
  workers go on. The outcome is
  ``outcome_of(plan, [sub-swarm states..., master state])``: the numbers are
  those of ``run_stage`` in one process, bit for bit;
* ``end_frame(frame)`` returns the workers used and the failures seen.

The messages themselves are built and specified in
:mod:`hmcpso_dist.run_messages`.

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

Every message from a worker is validated (:func:`hmcpso_dist.protocol.validate`
against the stage's shapes and ids), then checked by
:func:`master.checks.report_rejection`: the sender owns the swarm, the
iterations are the next ones, the trail and the evaluation count agree with
the state. Anything else is counted by kind (``MasterServer.drops``) and
dropped.

A well-formed report can still lie. The master checks its values
(:func:`master.checks.report_fault`, through ``report_rejection``: positions
within the stage's bounds, costs within the fitness's range) and
re-evaluates, with its own fitness, each sub-swarm best that becomes p^S_g and
every sub-swarm's final best, requiring the same cost bit for bit (the run is
deterministic). A lie is a *fault*: the worker is dropped and the stage
starts again from its plan without it (the last verified state), so the
outcome is the fault-free one. The re-evaluation costs the master about one
evaluation in ten of the frame's (the bests change most iterations), so it is
left out where no stranger can join: ``hmcpso-master --local`` with the run's
own CURVE keys, whose allow-list holds only the key of the workers it started
(``reevaluate=False``; run.json says ``reevaluated_reports``). Every other
check of a report still runs there.
"""

from __future__ import annotations

import logging
import os
import secrets
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from hmcpso_dist import protocol, run_messages
from hmcpso_dist.protocol import Expectations, Message
from hmcpso_dist.run_messages import TRAIL_COSTS, TRAIL_POSITIONS
from hmcpso_dist.swarm import STATE_FIELDS, SwarmState, best_of_states, evaluate, sanitize_costs
from hmcpso_dist.trackers.stages import (
    StageOutcome,
    StagePlan,
    advance_master_span,
    advance_subswarm_span,
    init_state,
    outcome_of,
    stage_fitness,
)
from master.barrier import StageBarrier
from master.checks import report_rejection, same_cost
from master.failures import BoundedList
from master.pool import BASE_SPECS, POLL_MS, WorkerPool
from master.registry import WorkerInfo, assign_frame, takeover_owner
from master.server import MasterServer

#: ``report_every`` default. Each report costs both ends about a millisecond of Python and of
#: ZeroMQ; with the master's swarm computed in spans, 10 (4 reports a sub-swarm and stage, with
#: the initialisation's) cost less CPU than 5 on 2 cores and no frame time (docs/benchmarks.md).
DEFAULT_REPORT_EVERY = 10

log = logging.getLogger("hmcpso.master")

FRAME_FAILURES_KEPT = 10  # failures kept in one frame's record (the rest are counted)
#: A worker sent frames it has not answered (nothing from it since) this many times is lost:
#: a peer that never reads would otherwise hold every frame's maps in its send queue.
UNANSWERED_FRAMES = 3


def subswarm_count(config) -> int:
    """Sub-swarms of a run: ``config.subswarms`` for H-MCPSO and MCPSO, one for PSO and HPSO."""
    return config.subswarms if config.algorithm in ("hmcpso", "mcpso") else 1


class _Reported:
    """A sub-swarm state as reported: the validated arrays, with what ``best_of_states`` reads."""

    __slots__ = ("arrays", "iteration", "by")

    def __init__(self, arrays: dict[str, np.ndarray], iteration: int, by: bytes | None = None):
        self.arrays = arrays
        self.iteration = iteration
        self.by = by  # the reporting worker; None: computed by the master itself (trusted)

    @property
    def best_cost(self) -> float:
        costs = self.arrays["pbest_costs"]
        return float(costs[int(costs.argmin())])  # = np.argmin: ties to the lowest index

    @property
    def best_position(self) -> np.ndarray:
        return self.arrays["pbest_positions"][int(self.arrays["pbest_costs"].argmin())]

    def state(self) -> SwarmState:
        return SwarmState.unpack({name: self.arrays[name] for name in STATE_FIELDS})


class _Best:
    """One entry of a report's trail: a sub-swarm's best after one iteration (what
    ``best_of_states`` reads)."""

    __slots__ = ("best_cost", "best_position", "by")

    def __init__(self, best_cost: float, best_position: np.ndarray, by: bytes | None = None):
        self.best_cost = best_cost
        self.best_position = best_position
        self.by = by


def _as_reported(state: SwarmState, iteration: int) -> _Reported:
    return _Reported(state.pack(), iteration)


@dataclass
class _Stage:
    plan: StagePlan
    barrier: StageBarrier
    expectations: Expectations
    fitness: object
    states: list
    master_state: SwarmState | None = None
    evaluations: int = 0
    # the sub-swarms' reports of each iteration the master has yet to compute
    # (``states`` holds only the latest, which may be further along): t -> [per sub-swarm]
    pending: dict = field(default_factory=dict)
    # a worker's report was found false: the stage starts again from its plan without it
    restart: bool = False
    # swarm -> (cost, position bytes) of its best last re-evaluated by the master
    verified: dict = field(default_factory=dict)

    def keep(self, swarm: int, reported: _Reported, trail: list | None = None) -> None:
        """Hold ``reported`` as the latest state of ``swarm`` and, for the master's step, the
        sub-swarm's bests by iteration: ``trail`` lists them for the iterations up to
        ``reported.iteration`` (default: that iteration's alone, read from the state)."""
        self.states[swarm] = reported
        if not self.plan.has_master:
            return
        trail = trail or [reported]
        first = reported.iteration - len(trail) + 1
        for t, best in enumerate(trail, start=first):
            if t > self.barrier.master_done:
                self.pending.setdefault(t, [None] * self.plan.n_subswarms)[swarm] = best


@dataclass
class RunnerStats:
    """Seconds spent by the master, summed over the run (the frame benchmark's split)."""

    wait_s: float = 0.0  # blocked at the barrier, waiting for reports
    master_s: float = 0.0  # the master's own swarm steps and any sub-swarm it runs itself
    eval_s: float = 0.0  # of master_s: the fitness evaluations
    worker_eval_s: float = 0.0  # the workers' evaluations, as they report them
    stages: int = 0
    barriers: int = 0
    counts: Counter = field(default_factory=Counter)


class DistributedRunner:
    """Runs stages across sub-swarm workers (see the module docstring).

    Parameters
    ----------
    server : MasterServer
    config : TrackerConfig
    cameras : sequence of Camera
        The capture's cameras, sent to every worker in its ``welcome``.
    model_name : str
        ``"34dof"`` or ``"31dof"``.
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
    info : dict, optional
        Updated in place with :meth:`run_info` after every frame (pass the
        ``run_info`` given to ``track()``, which writes it into run.json at the end).
    reevaluate : bool
        Re-evaluate the reported bests the master's swarm and the outcome read
        (False only when every worker that can join is one this master started).
    master_subswarms : int
        Sub-swarms the master runs itself every frame, the last ones (``--local auto`` on
        fewer cores than swarms: the master's process has a core of its own to fill).
    """

    def __init__(self, server: MasterServer, config, cameras, model_name: str, body, *,
                 expect_workers: int = 0, join_timeout: float = 60.0, stall_timeout: float = 60.0,
                 report_every: int = DEFAULT_REPORT_EVERY, info: dict | None = None, reevaluate: bool = True,
                 master_subswarms: int = 0):
        if report_every < 1:
            raise ValueError("report_every must be >= 1")
        self.report_every = int(report_every)
        self.reevaluate = reevaluate
        if not 0 <= master_subswarms < max(1, subswarm_count(config)):
            raise ValueError(f"master_subswarms {master_subswarms} must leave the workers a sub-swarm")
        self.master_subswarms = int(master_subswarms)
        self.server = server
        self.info = info
        self.config = config
        self.seed = config.seed
        self.n_subswarms = subswarm_count(config)
        self.expect_workers = expect_workers
        self.join_timeout = join_timeout
        self.stall_timeout = stall_timeout
        self.run_id = f"{os.getpid():x}-{secrets.token_hex(4)}"
        welcome_config = {
            "tracker": config.to_dict(),
            "model": model_name,
            "body": type(body).from_model(body.model(model_name)).to_dict(),
            "cameras": run_messages.encode_cameras(cameras),
            "heartbeat_timeout": server.heartbeat_timeout,
        }
        self.pool = WorkerPool(server, self.run_id, welcome_config, self._report, self._on_lost)
        self.owners: dict[int, bytes | None] = {}
        self.frame: int | None = None
        self.fitness = None
        self.stage: _Stage | None = None
        self.stats = RunnerStats()
        self.frame_failures = BoundedList(FRAME_FAILURES_KEPT)
        self.frame_workers: set[str] = set()
        self.frames_timed = 0
        self.first_frame_timing: dict[str, float] | None = None
        self.later_frames_timing: dict[str, float] = {}
        self._frame_start: dict[str, float] | None = None
        #: Report checks: best costs re-evaluated, mismatches, faults, stages started again.
        self.checks: Counter = Counter()
        self._waited_for_workers = False

    # ------------------------------------------------------------------ interface of LocalRunner

    @property
    def description(self) -> str:
        return f"distributed ({self.n_subswarms} sub-swarms over workers, protocol {protocol.PROTOCOL_VERSION})"

    def begin_frame(self, frame: int, maps, pose_fitness) -> None:
        """Assign this frame's sub-swarms and send every live worker the frame's maps once."""
        self.pool.service(0)
        if not self._waited_for_workers:
            self._waited_for_workers = True
            self.pool.wait_for(self.expect_workers, self.join_timeout)
        self.pool.started = True
        self.frame = frame
        self.fitness = pose_fitness
        self.frame_failures = BoundedList(FRAME_FAILURES_KEPT)
        self.frame_workers = set()
        self._frame_start = self._timing()
        description, arrays = maps.to_buffers()
        for info in self.pool.workers:
            info.swarms = set()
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
            frames = protocol.encode(run_messages.frame_message(self.run_id, frame, description, arrays))
            if self.server.send(info.identity, frames, copy=False):  # zero-copy: the maps' own buffers
                info.ready_frame = frame
            else:
                self.pool.lose(info, "could not be sent the frame")
        workers = [w for w in self.pool.workers if w.ready_frame == frame]
        kept = self.master_subswarms if workers else 0
        owners = assign_frame(self.n_subswarms - kept, self.owners, workers)
        owners.update({s: None for s in range(self.n_subswarms - kept, self.n_subswarms)})
        if owners != self.owners:
            log.info("frame %d: %s", frame, self._describe(owners))
        self.owners = owners
        for info in self.pool.workers:
            info.swarms = {s for s, owner in owners.items() if owner == info.identity}

    def run(self, plan: StagePlan) -> StageOutcome:
        """Run one stage over the workers; the same outcome as ``run_stage(plan, seed, fitness)``."""
        if plan.frame != self.frame:
            raise ValueError(f"stage of frame {plan.frame} while frame {self.frame} is loaded")
        for s in range(plan.n_subswarms):  # a plan may have more sub-swarms than the frame's assignment
            if s not in self.owners:
                self._give(s, takeover_owner(self.pool.workers, self.frame))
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
        states = [s.state() if isinstance(s, _Reported) else s for s in stage.states]
        if plan.has_master:
            states.append(stage.master_state)
        self.stage = None
        self.stats.stages += 1
        self.stats.barriers += plan.iterations
        for s, owner in self.owners.items():
            self.frame_workers.add(self.pool.name(owner) if owner is not None else "master")
        return outcome_of(plan, states, stage.evaluations)

    def _drive(self, stage: _Stage) -> None:
        """Run the stage's barrier until it is done or a fault calls for a restart."""
        barrier = stage.barrier
        stall_check = time.monotonic()
        while not barrier.done and not stage.restart:
            worked = False
            due = barrier.master_due()
            if due is not None:
                self._master_span(stage, due, barrier.master_due_through())
                worked = True
            if self._run_local(stage):
                worked = True
            if worked:
                self.pool.service(0)
                continue
            started = time.perf_counter()
            self.pool.service(POLL_MS)
            self.stats.wait_s += time.perf_counter() - started
            now = time.monotonic()
            if now - stall_check > 0.1:
                stall_check = now
                self._check_stalls(stage)

    # ------------------------------------------------------------------ checking what workers say

    def _verify(self, stage: _Stage, swarm: int, cost: float, position: np.ndarray, by: bytes | None) -> bool:
        """Re-evaluate a reported best with the master's fitness; a mismatch is ``by``'s fault."""
        return self._verify_all(stage, [(swarm, cost, position, by)])

    def _verify_all(self, stage: _Stage, bests) -> bool:
        """Re-evaluate reported bests ``[(swarm, cost, position, by)]`` in one batch (those not
        verified already); the first mismatch is its sender's fault, and the answer False."""
        if not self.reevaluate:
            return True  # every worker is this master's own (see the module docstring)
        todo, seen = [], set()
        for swarm, cost, position, by in bests:
            if by is None:
                continue  # the master computed it
            key = (float(cost), position.tobytes())
            if stage.verified.get(swarm) == key or (swarm, key) in seen:
                continue
            seen.add((swarm, key))
            todo.append((swarm, key, position, by))
        if not todo:
            return True
        self.checks["reevaluated"] += len(todo)
        recomputed = evaluate(stage.fitness, np.stack([position for _, _, position, _ in todo]))  # sanitised
        for (swarm, key, _, by), again in zip(todo, recomputed):
            if same_cost(key[0], float(again)):
                stage.verified[swarm] = key
                continue
            self.checks["mismatches"] += 1
            self._fault(by, f"reported cost {key[0]!r} for the best of sub-swarm {swarm}, which costs "
                            f"{float(again)!r} (re-evaluated by the master)")
            return False
        return True

    def _verify_final(self, stage: _Stage) -> bool:
        """Re-evaluate every sub-swarm's final best (what the stage's outcome reads); False after a fault."""
        for s, reported in enumerate(stage.states):
            if isinstance(reported, _Reported) and reported.by is not None:
                if not self._verify(stage, s, reported.best_cost, reported.best_position, reported.by):
                    return False
        return True

    def _fault(self, identity: bytes, detail: str) -> None:
        """A worker's report is false: it is lost (kind ``fault``) and the stage starts again without it."""
        self.checks["faults"] += 1
        if self.stage is not None:
            self.stage.restart = True
        info = self.pool.registry.get(identity)
        if info is not None:
            self.pool.lose(info, f"fault: {detail}", "fault")
            self.server.send(identity, run_messages.bye("declared lost: its report was false"))

    def end_frame(self, frame: int) -> tuple[list[str], list[str]]:
        """``(workers used, failures seen)`` during the frame."""
        self.pool.service(0)
        now = self._timing()
        start = self._frame_start or {k: 0.0 for k in now}
        spent = {k: now[k] - start[k] for k in now}
        self.frames_timed += 1
        if self.first_frame_timing is None:
            self.first_frame_timing = spent
        else:  # sums, not a list: run.json's size stays flat with the frame count
            for k, v in spent.items():
                self.later_frames_timing[k] = self.later_frames_timing.get(k, 0.0) + v
        if self.info is not None:
            self.info["distributed"] = self.run_info()
        return sorted(self.frame_workers), self.frame_failures.as_list()

    def _timing(self) -> dict[str, float]:
        st = self.stats
        return {"eval_s": st.eval_s + st.worker_eval_s, "worker_eval_s": st.worker_eval_s,
                "barrier_wait_s": st.wait_s, "master_work_s": st.master_s}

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

    def run_info(self) -> dict:
        """What run.json should record of the distributed run."""
        return {
            "run_id": self.run_id,
            "protocol": protocol.PROTOCOL_VERSION,
            "workers_joined": self.pool.joined,
            "workers_lost": self.pool.lost,
            "workers_rejected": self.pool.rejected,
            "failures": self.pool.failures.summary()["first"],
            "failure_counts": self.pool.failures.summary()["counts"],
            "dropped_messages": self.server.drop_summary(),
            "failed_sends": self.server.send_failure_summary(),
            "checks": dict(sorted(self.checks.items())),
            "reevaluated_reports": self.reevaluate,
            "master_subswarms": self.master_subswarms,
            "timing_s": {"barrier_wait": self.stats.wait_s, "master_work": self.stats.master_s,
                         "master_eval": self.stats.eval_s, "worker_eval": self.stats.worker_eval_s},
            # frame 0 (the initialisation, numba compilation) apart; the others as a mean
            "timing_first_frame": dict(self.first_frame_timing or {}),
            "timing_mean_later_frames": {k: v / max(1, self.frames_timed - 1)
                                         for k, v in self.later_frames_timing.items()},
        }

    def close(self, reason: str = "run finished") -> None:
        """Tell every worker the run is over (they exit)."""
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
        (or, after a fault, let the stage start again without it: see :meth:`run`)."""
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
            self._give(s, new)
            moves.append((s, new))
            if self.stage is not None and not self.stage.restart:
                self._resume_on(s, new)
        detail = ", ".join(f"sub-swarm {s} -> {self.pool.name(new)}" for s, new in moves)
        self.frame_failures.append(self.pool.failures.record(kind, f"{text}; {detail}"))

    def _give(self, swarm: int, owner: bytes | None) -> None:
        self.owners[swarm] = owner
        if owner is not None:
            self.pool.registry.get(owner).swarms.add(swarm)

    def _lose(self, identity: bytes, reason: str, kind: str = "send") -> None:
        info = self.pool.registry.get(identity)
        if info is not None:
            self.pool.lose(info, reason, kind)

    def _check_stalls(self, stage: _Stage) -> None:
        owing = {self.owners[s] for s in range(stage.plan.n_subswarms)
                 if self.owners.get(s) is not None and stage.barrier.owes(s)}
        self.pool.check_stalls(owing, self.stall_timeout)

    # ------------------------------------------------------------------ the stage

    def _start(self, plan: StagePlan) -> _Stage:
        specs = {**BASE_SPECS, "report": run_messages.report_spec(plan.subswarm_particles, plan.dimensions)}
        expectations = Expectations(specs, ids={"run": self.run_id, "frame": plan.frame, "stage": plan.stage})
        barrier = StageBarrier(plan.n_subswarms, plan.iterations, plan.has_master)
        fitness = stage_fitness(plan, self._timed_fitness)
        stage = _Stage(plan, barrier, expectations, fitness, [None] * plan.n_subswarms)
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
            self._lose(owner, "could not be sent the stage")
        return stage

    def _report_every(self, plan: StagePlan) -> int:
        return min(self.report_every, plan.iterations)  # a worker refuses more than the stage has

    def _resume_on(self, swarm: int, owner: bytes | None) -> None:
        """Continue ``swarm`` of the running stage on ``owner`` from its last reported state: one
        ``stage`` message, after which the new owner streams on (from 0 when none was reported)."""
        stage = self.stage
        if owner is None:
            return  # _run_local catches it up
        reported = stage.barrier.reported[swarm]
        state = stage.states[swarm].arrays if reported >= 0 else None
        message = run_messages.stage_message(self.run_id, stage.plan, [swarm], self._report_every(stage.plan),
                                             resume=(reported, state))
        if not self.server.send(owner, message):
            self._lose(owner, "could not be sent a sub-swarm to continue")

    def _report(self, info: WorkerInfo, message: Message, now: float) -> None:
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
        stage.keep(s, _Reported(message.arrays, t, identity),
                   [_Best(float(c), p, identity) for c, p in zip(trail_costs, trail_positions)])
        stage.barrier.record(s, first, t)
        stage.evaluations += covered * plan.subswarm_particles

    def _master_span(self, stage: _Stage, first: int, last: int) -> None:
        """The master's iterations ``first .. last``: its initialisation, or one span (eq 3-5) from
        p^S_g after each of them, once the bests that make p^S_g are verified."""
        started = time.perf_counter()
        plan = stage.plan
        if first == 0:
            stage.master_state, n = init_state(plan, plan.master_id, self.seed, stage.fitness)
            stage.evaluations += n
            stage.barrier.master_computed(0)
            self.stats.master_s += time.perf_counter() - started
            return
        reports = [stage.pending.pop(t) for t in range(first, last + 1)]  # the sub-swarms' bests after t
        costs = np.empty(len(reports))
        positions = np.empty((len(reports), plan.dimensions))
        winners = []
        for k, bests in enumerate(reports):
            costs[k], positions[k] = best_of_states(bests)
            winner = int(np.argmin(sanitize_costs([b.best_cost for b in bests])))  # = best_of_states's pick
            winners.append((winner, costs[k], positions[k], bests[winner].by))
        if not self._verify_all(stage, winners):
            for t, bests in zip(range(first, last + 1), reports):
                stage.pending[t] = bests  # not consumed: the stage starts again
            self.stats.master_s += time.perf_counter() - started
            return
        evaluating = time.perf_counter()
        span = advance_master_span(plan, stage.master_state, first, costs, positions, self.seed, self.fitness)
        self.stats.eval_s += time.perf_counter() - evaluating  # a span is the fitness, nearly all of it
        stage.master_state = span.state
        stage.evaluations += span.evaluations
        stage.barrier.master_computed(first, last)
        self.stats.master_s += time.perf_counter() - started

    def _run_local(self, stage: _Stage) -> bool:
        """One report interval of each sub-swarm the master runs itself (kept, or left without a
        worker), so that its own swarm and the messages are served in between."""
        barrier, plan = stage.barrier, stage.plan
        worked = False
        for s in range(plan.n_subswarms):
            if self.owners.get(s) is not None or not barrier.owes(s):
                continue
            started = time.perf_counter()
            if barrier.reported[s] < 0:
                state, n = init_state(plan, s, self.seed, stage.fitness)
                stage.keep(s, _as_reported(state, 0))
                barrier.record(s, 0)
                stage.evaluations += n
            else:
                first = barrier.reported[s] + 1
                last = min(first + self.report_every - 1, barrier.released)
                span = advance_subswarm_span(plan, s, stage.states[s].state(), first, last, self.seed, self.fitness)
                stage.keep(s, _as_reported(span.state, last),
                           [_Best(float(c), p) for c, p in zip(span.best_costs, span.best_positions)])
                barrier.record(s, first, last)
                stage.evaluations += span.evaluations
            self.stats.master_s += time.perf_counter() - started
            worked = True
        return worked

    def _timed_fitness(self, poses: np.ndarray) -> np.ndarray:
        started = time.perf_counter()
        costs = self.fitness(poses)
        self.stats.eval_s += time.perf_counter() - started
        return costs
