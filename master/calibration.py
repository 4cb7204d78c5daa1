"""The body calibration over the workers: its candidates and key-frame searches as tasks.

``hmcpso-master`` calibrates as ``hmcpso track`` does (:func:`hmcpso_dist.bodyfit.shape_fit.fit_shape`),
with two parts handed to the workers (docs/body.md, "Calibration over the workers"):

* the follow pass (steps 1-2) is tracked by the :class:`~master.runner.DistributedRunner`
  like any frames, with the starting body;
* the shape step's candidates and the pose step's key-frame searches (step 3) are
  :mod:`hmcpso_dist.wire.calibration_messages` tasks: :class:`WorkerCalibration` is
  ``fit_shape``'s ``work``. Every worker is first sent the calibration's fixed part
  and the key frames' maps, once; then one task per candidate shape, or per key
  frame, goes to each worker in turn (:data:`IN_FLIGHT` at a time), and the master computes pieces itself
  where it has a core of its own (``--local auto`` on few cores) or no worker is
  left. A piece's numbers depend only on its inputs
  (:mod:`hmcpso_dist.bodyfit.calibration_work`), so the body is ``hmcpso track``'s to the
  last bit whoever computes what, and whatever is lost on the way.

Failures: a task whose worker is lost (closed, timed out, stalled for
``stall_timeout``, said bye) goes back in the queue; so does every task of a
worker whose result is malformed or false. What the master checks of a
result, with workers it did not start (``reevaluate``): the lowest cost of a
batch that would become its region's best so far is scored again here and
must be the same bit for bit, so the shape a region ends on carries a true
cost (a lie elsewhere can only steer the region's swarm, as in a stage:
docs/protocol.md, "Calibration tasks"); a key frame's searched pose is scored
again and must carry the cost reported. A false result is a fault: the worker
is lost and told why.
"""

from __future__ import annotations

import logging
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hmcpso_dist import wire
from hmcpso_dist.bodyfit.calibration_work import InProcessWork, SilhouetteCost, candidate_cost
from hmcpso_dist.wire import Expectations, Message, calibration_messages
from hmcpso_dist.wire.map_codec import encode_frame_maps
from master.checks import same_cost
from master.pool import BASE_SPECS, POLL_MS

log = logging.getLogger("hmcpso.master")

__all__ = ["WorkerCalibration"]

#: Tasks a worker holds at once: the next is there when it finishes one, so it does not wait
#: for the master (which may be computing a piece of its own) between two.
IN_FLIGHT = 2


@dataclass
class _Piece:
    """One task's worth of work: its kind, what to send, how to compute it here."""

    kind: str  # "score" | "search"
    index: int  # its place in the batch
    size: int  # candidates (score: 1) or pose DOFs (search): the result's shape
    message: Callable[[int], Message]  # task id -> the task
    here: Callable[[], tuple]  # the result, computed by the master itself


@dataclass
class _Sent:
    """A task out with a worker."""

    piece: _Piece
    owner: bytes
    sent_at: float


@dataclass
class _Batch:
    """The pieces of one call of ``score`` or ``search`` and what came back."""

    pieces: list
    results: list
    done_by: list = field(default_factory=list)  # owner per piece (None: the master)


class WorkerCalibration:
    """``fit_shape``'s ``work`` over a runner's workers (module docstring).

    Parameters
    ----------
    runner : master.runner.DistributedRunner
        Its pool, server, run id, map codec, ``reevaluate``, ``master_subswarms`` and ``stall_timeout``.
    context : CalibrationContext
    keys : KeyFrames
        The follow pass's key frames (their capture indices and maps).
    rounds : RoundFitnesses
        The master's own fitnesses over them (its pieces and its checks).
    """

    def __init__(self, runner, context, keys, rounds):
        self.runner, self.pool, self.server = runner, runner.pool, runner.server
        self.context, self.frames, self.rounds = context, list(keys.frames), rounds
        self.run_id = runner.run_id
        self._task_id = 0
        self._prepared: set[bytes] = set()  # workers sent the fixed part and the key frames
        self._sent: dict[int, _Sent] = {}  # task id -> where it is
        self._batch: _Batch | None = None
        self._queue: deque = deque()
        self._region_best: tuple[bytes, float] | None = None  # (the region's inputs, its best cost so far)
        self._encoded = [encode_frame_maps(maps, runner.map_codec) for maps in keys.maps]
        self._here = InProcessWork(context, self.frames, rounds, threads=1)  # the pieces the master computes
        self.counts = {"tasks": 0, "by_master": 0, "reevaluated": 0, "requeued": 0}
        self.pool.on_result = self._on_result

    # ------------------------------------------------------------------ fit_shape's work

    def score(self, batch) -> tuple[np.ndarray, int]:
        """The candidates' costs ``(n,)`` and evaluations, one task per candidate."""
        pieces = []
        for row in range(len(batch.positions)):
            one = batch.part([row])
            pieces.append(_Piece("score", row, 1, lambda task, one=one: calibration_messages.score_task(
                self.run_id, task, one), lambda row=row: self._score_here(batch, row)))
        results = self._run(pieces, lambda got: self._check_scores(batch, got))
        return np.array([r[0][0] for r in results]), sum(r[1] for r in results)

    def search(self, round_shape: np.ndarray, key_poses: np.ndarray) -> tuple[np.ndarray, int]:
        """Every key frame searched with the round's body, one task per key frame."""
        d = key_poses.shape[1]
        pieces = [_Piece("search", j, d,
                         lambda task, j=j: calibration_messages.search_task(self.run_id, task, j, round_shape,
                                                                            key_poses[j]),
                         lambda j=j: self._here.search_key(round_shape, j, key_poses[j]))
                  for j in range(len(self.frames))]
        results = self._run(pieces, lambda got: self._check_searches(round_shape, got))
        return np.array([r[0] for r in results]), sum(r[2] for r in results)

    def close(self) -> None:
        """Stop taking results (what is still out is dropped as stale when it comes); the counts go into
        the runner's checks (run.json's ``distributed.checks``: ``calibration_tasks``, ...)."""
        self.pool.on_result = None
        for name in ("tasks", "by_master", "requeued"):
            self.runner.checks[f"calibration_{name}"] += self.counts[name]
        log.info("calibration over the workers: %d tasks, %d computed by the master, %d re-evaluated, %d requeued",
                 self.counts["tasks"], self.counts["by_master"], self.counts["reevaluated"], self.counts["requeued"])

    # ------------------------------------------------------------------ pieces computed here

    def _score_here(self, batch, row: int) -> tuple[np.ndarray, int]:
        _, fitnesses = self.rounds.of(batch.round_shape)
        cost, evaluations = candidate_cost(self.context, fitnesses, batch, row)
        return np.array([cost]), evaluations

    # ------------------------------------------------------------------ the queue

    def _run(self, pieces: list[_Piece], check) -> list:
        """Every piece computed (by a worker, else here), checked by ``check(batch)``, which returns
        the pieces to compute again (their workers having been found false)."""
        self._batch = batch = _Batch(pieces, [None] * len(pieces), [None] * len(pieces))
        self._queue = deque(pieces)
        try:
            while True:
                self._work_off()
                again = check(batch)
                if not again:
                    return batch.results
                for piece in again:
                    batch.results[piece.index] = None
                    self._queue.append(piece)
                self.counts["requeued"] += len(again)
        finally:
            self._batch = None
            self._sent.clear()

    def _work_off(self) -> None:
        """Hand out the queue to idle workers, compute here what the master should, until every piece is in."""
        batch = self._batch
        master_helps = self.runner.master_subswarms > 0
        stall_check = time.monotonic()
        while any(result is None for result in batch.results):
            self.pool.handle_traffic(0)
            self._requeue_lost()
            held = Counter(sent.owner for sent in self._sent.values())
            for info in self.pool.workers:
                while self._queue and held[info.identity] < IN_FLIGHT and info.identity in self.pool.registry:
                    self._send(info, self._queue.popleft())
                    held[info.identity] += 1
            if self._queue and (master_helps or not self.pool.workers):
                piece = self._queue.popleft()
                batch.results[piece.index] = piece.here()
                batch.done_by[piece.index] = None
                self.counts["by_master"] += 1
                continue
            if any(result is None for result in batch.results):
                self.pool.handle_traffic(POLL_MS)
                now = time.monotonic()
                if now - stall_check > 0.1:
                    stall_check = now
                    self.pool.check_stalls({sent.owner for sent in self._sent.values()}, self.runner.stall_timeout)

    def _send(self, info, piece: _Piece) -> None:
        if info.identity not in self._prepared and not self._prepare(info):
            self._queue.appendleft(piece)
            return
        self._task_id += 1
        if self.server.send(info.identity, wire.encode(piece.message(self._task_id))):
            self._sent[self._task_id] = _Sent(piece, info.identity, time.monotonic())
            self.counts["tasks"] += 1
        else:
            self._queue.appendleft(piece)
            self.pool.lose(info, "could not be sent a calibration task", "send")

    def _prepare(self, info) -> bool:
        """Send a worker the calibration's fixed part and the key frames; False when it could not be sent."""
        context = self.context
        self._task_id += 1
        messages = [calibration_messages.calibration_task(self.run_id, self._task_id, context.start.to_dict(),
                                                          context.fixed, context.settings.to_dict())]
        for j, (frame, (description, arrays)) in enumerate(zip(self.frames, self._encoded)):
            self._task_id += 1
            messages.append(calibration_messages.key_frame_task(self.run_id, self._task_id, j, frame, description,
                                                                arrays))
        for message in messages:
            if not self.server.send(info.identity, wire.encode(message), copy=False):
                self.pool.lose(info, "could not be sent the calibration's key frames", "send")
                return False
        self._prepared.add(info.identity)
        return True

    def _requeue_lost(self) -> None:
        """Tasks whose worker is no longer in the pool go back in the queue."""
        gone = [task for task, sent in self._sent.items() if self.pool.registry.get(sent.owner) is None]
        for task in gone:
            sent = self._sent.pop(task)
            self._prepared.discard(sent.owner)
            self._queue.appendleft(sent.piece)
            self.counts["requeued"] += 1

    # ------------------------------------------------------------------ results

    def _on_result(self, info, message: Message, now: float) -> None:
        """A joined worker's ``result``: taken when it answers a task out with it and fits that task."""
        sent = self._sent.get(message.task) if message.task is not None else None
        if sent is None or sent.owner != info.identity:
            self.server.drop("stale", info.identity, f"result of task {message.task} it does not owe")
            return
        spec = calibration_messages.result_spec(sent.piece.kind, sent.piece.size)
        if not self.server.accepts(message, Expectations({**BASE_SPECS, "result": spec}, ids={"run": self.run_id}),
                                   info.identity):
            self._lose(info, "its calibration result did not fit its task", "schema")
            return
        evaluations = message.meta["evaluations"]
        if evaluations < 0:
            self._lose(info, "a calibration result with negative evaluations", "schema")
            return
        del self._sent[message.task]
        self.pool.registry.seen(info.identity, now)
        piece = sent.piece
        if piece.kind == "score":
            result = (np.array(message.arrays["costs"]), evaluations)
        else:
            result = (np.array(message.arrays["pose"]), float(message.arrays["cost"][0]), evaluations)
        self._batch.results[piece.index] = result
        self._batch.done_by[piece.index] = info.identity

    def _lose(self, info, reason: str, kind: str) -> None:
        """Lose a worker whose result was wrong; its tasks go back in the queue (``_requeue_lost``)."""
        self.pool.lose(info, reason, kind, bye=f"declared lost: {reason}")

    # ------------------------------------------------------------------ checks

    def _check_scores(self, batch, got: _Batch) -> list[_Piece]:
        """Of the workers' costs, the one that would become the region's best is scored again
        (``reevaluate`` only); a false one loses its worker and its pieces are computed again."""
        costs = np.array([r[0][0] for r in got.results])
        key = b"".join(np.ascontiguousarray(a).tobytes() for a in (batch.round_shape, batch.shape, batch.shape_dims,
                                                                    batch.key_poses))
        best = self._region_best[1] if self._region_best is not None and self._region_best[0] == key else np.inf
        row = int(np.argmin(costs))
        owner = got.done_by[row]
        if self.runner.reevaluate and owner is not None and costs[row] < best:
            self.counts["reevaluated"] += 1
            self.runner.checks["calibration_reevaluated"] += 1
            true = self._score_here(batch, row)[0][0]
            if not same_cost(costs[row], true):
                return self._fault(owner, got, f"candidate cost {costs[row]!r}, re-evaluated {true!r}")
        self._region_best = (key, float(min(best, costs[row])))
        return []

    def _check_searches(self, round_shape, got: _Batch) -> list[_Piece]:
        """Each worker's searched pose scored again (``reevaluate`` only): its cost must be the one reported."""
        if not self.runner.reevaluate:
            return []
        _, fitnesses = self.rounds.of(round_shape)
        for j, (pose, cost, _) in enumerate(got.results):
            owner = got.done_by[j]
            if owner is None:
                continue
            self.counts["reevaluated"] += 1
            self.runner.checks["calibration_reevaluated"] += 1
            true = float(SilhouetteCost(fitnesses[j])(pose[None])[0])
            if not same_cost(cost, true):
                return self._fault(owner, got, f"key frame {j}: pose cost {cost!r}, re-evaluated {true!r}")
        return []

    def _fault(self, owner: bytes, got: _Batch, detail: str) -> list[_Piece]:
        """A false result: its worker is lost (kind ``fault``) and every piece it computed is done again."""
        self.runner.checks["faults"] += 1
        info = self.pool.registry.get(owner)
        if info is not None:
            self._lose(info, f"fault: {detail}", "fault")
        self._prepared.discard(owner)
        return [piece for piece, who in zip(got.pieces, got.done_by) if who == owner]
