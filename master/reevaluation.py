"""The master's re-evaluation of the bests workers report: a lie in a well-formed report is a fault.

A well-formed report can still lie. The runner checks its values
(:func:`master.checks.report_fault`, through ``report_rejection``: positions
within the stage's bounds, costs within the fitness's range), and
:class:`BestReevaluator` re-evaluates reported bests with the master's own
fitness, requiring the same cost bit for bit (:func:`master.checks.same_cost`;
the run is deterministic). A mismatch is a *fault* of its sender: the runner
drops the worker and the stage starts again from its plan without it (the
last verified state), so the outcome is the fault-free one.

What is re-evaluated (docs/protocol.md, "What the master checks"):

* always, the stage's winner (:meth:`BestReevaluator.verify_final`): the
  stage's outcome is the best of the sub-swarms' final bests and of the
  master's own swarm, whose costs the master computed, so when the best is a
  worker's it is re-evaluated, and no pose a stage hands on carries a false
  cost. A final best that does not win is not: whatever it claims, the
  outcome does not read it (a cost claimed too low would have made it the
  winner, and so been checked; one claimed too high only loses its sub-swarm
  the stage, which is steering, as below);
* the sub-swarm bests that become p^S_g, of the reports the *spot check*
  draws (:class:`SpotSample`): a fraction ``q`` of them (``--spot-check``), each
  report drawn or not by a keyed hash of the run's seed and the report's ids,
  whatever the order or the time reports arrive in. Any lie but a final best
  matters only when p^S_g reads it, and is caught when its report was drawn:
  a forger whose lies sit in ``n`` reports escapes with ``(1 - q) ** n``. What
  an escaped lie can do is steer the master's swarm (eq 3-5 read p^S_g), never
  change the cost of a pose the run writes. ``q = 1`` re-evaluates every p^S_g.

Re-evaluating costs the master about one evaluation in 60 of a frame's (62 of
3,600 at the paper's sizes: one p^S_g an iteration at most, 7 to 10 a stage
measured, and the winner), so the default draws every report
(:data:`DEFAULT_SPOT_CHECK`). It is left out altogether where no stranger can
join: ``hmcpso-master --local`` with the run's own CURVE
keys, whose allow-list holds only the key of the workers it started
(``reevaluate=False``; run.json says ``reevaluated_reports``). Every other
check of a report still runs there.
"""

from __future__ import annotations

import hashlib
import secrets
from collections import Counter
from collections.abc import Callable, Sequence

import numpy as np

from hmcpso_dist.optim.swarm import evaluate, lowest_cost_index, sanitize_costs
from master.checks import same_cost
from master.stage_state import ReportedState, StageState

#: ``--spot-check`` default: every report's p^S_g bests re-evaluated. A sample buys little: a stage
#: re-evaluates at most one p^S_g an iteration (measured: 7 to 10 a stage of 30 iterations) beside the
#: stage's winner, which is re-evaluated whatever the sample, and the master's intake of the reports
#: costs more; at 32 workers the model puts weak efficiency 1 to 2 points higher with 5 % of the
#: reports drawn than with all (docs/scaling.md, "The master's own swarm beside its intake"), while at
#: 5 % a forger lying in one report that p^S_g reads would escape with 95 %. A smaller fraction is for
#: a master whose own evaluations are its bottleneck.
DEFAULT_SPOT_CHECK = 1.0

_DRAW_BYTES = 8  # a draw is a 64-bit fraction of the keyed hash


class SpotSample:
    """Which reports the master draws for re-evaluation: a keyed hash of the report's ids.

    A report is drawn when ``blake2b(key; "seed:frame:stage:swarm:iteration")``, read as a 64-bit
    fraction, is below ``fraction``: the same ids and key give the same answer in any order, at any
    time, on any machine. The key is the master's and never leaves it: the seed travels to every
    worker (the welcome), so a sample of the seed alone would tell a forger which reports go
    unchecked.

    Parameters
    ----------
    fraction : float
        ``q`` in [0, 1]; 1 draws every report, 0 none.
    seed : int
        The run's seed.
    key : bytes, optional
        1 to 64 bytes; default a fresh random 16 (``secrets``). Give the key of an earlier run
        (run.json ``distributed.spot_check.key``) to draw the same reports again.
    """

    def __init__(self, fraction: float, seed: int, key: bytes | None = None):
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"spot-check fraction {fraction!r} outside [0, 1]")
        key = secrets.token_bytes(16) if key is None else bytes(key)
        if not 1 <= len(key) <= hashlib.blake2b.MAX_KEY_SIZE:
            raise ValueError(f"spot-check key of {len(key)} bytes: expected 1 to {hashlib.blake2b.MAX_KEY_SIZE}")
        self.fraction = float(fraction)
        self.seed = int(seed)
        self.key = key
        self._threshold = int(self.fraction * 2 ** (8 * _DRAW_BYTES))  # drawn: hash < threshold

    def draws(self, frame: int, stage: int, swarm: int, iteration: int) -> bool:
        """Whether the report of ``swarm`` ending at ``iteration`` of ``frame``'s ``stage`` is drawn."""
        if self.fraction >= 1.0:
            return True
        ids = f"{self.seed}:{frame}:{stage}:{swarm}:{iteration}".encode()
        digest = hashlib.blake2b(ids, key=self.key, digest_size=_DRAW_BYTES).digest()
        return int.from_bytes(digest, "little") < self._threshold


class BestReevaluator:
    """Re-evaluates reported bests with the stage's fitness (see the module docstring).

    Parameters
    ----------
    reevaluate : bool
        False: every worker that can join is one this master started; nothing is re-evaluated.
    checks : Counter
        The runner's report checks, counted here: ``reevaluated``, ``mismatches``.
    on_fault : callable(bytes, str)
        Called with the sender and what it lied about, at the first mismatch.
    sample : SpotSample, optional
        Which reports' p^S_g bests are re-evaluated; default every report's.
    """

    def __init__(self, reevaluate: bool, checks: Counter, on_fault: Callable[[bytes, str], None],
                 sample: SpotSample | None = None):
        self.reevaluate = reevaluate
        self.checks = checks
        self.on_fault = on_fault
        self.sample = sample
        self.reports = 0  # reports seen by the spot check
        self.drawn = 0  # of which drawn

    def draws(self, frame: int, stage: int, swarm: int, iteration: int) -> bool:
        """Whether a worker's report (its ids) is drawn: its bests that become p^S_g are re-evaluated."""
        if not self.reevaluate:
            return False
        drawn = self.sample is None or self.sample.draws(frame, stage, swarm, iteration)
        self.reports += 1
        self.drawn += drawn
        return drawn

    def record(self) -> dict | None:
        """run.json's ``spot_check``: the fraction, the key (hex), the reports seen and drawn; None
        when nothing is re-evaluated."""
        if not self.reevaluate:
            return None
        return {"fraction": 1.0 if self.sample is None else self.sample.fraction,
                "key": None if self.sample is None else self.sample.key.hex(),
                "reports": self.reports, "drawn": self.drawn}

    def verify_bests(self, stage: StageState,
                     bests: Sequence[tuple[int, float, np.ndarray, bytes | None]]) -> bool:
        """Re-evaluate reported bests ``[(swarm, cost, position (d,), by)]`` in one batch (those
        not verified already); the first mismatch is its sender's fault, and the answer False."""
        if not self.reevaluate:
            return True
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
            self.on_fault(by, f"reported cost {key[0]!r} for the best of sub-swarm {swarm}, which costs "
                              f"{float(again)!r} (re-evaluated by the master)")
            return False
        return True

    def verify_final(self, stage: StageState) -> bool:
        """Re-evaluate the stage's winner when a worker reported it, drawn or not: the final best
        that ``outcome_of`` reads (the best of the sub-swarms' final states, in id order, then the
        master's own swarm, ties to the lowest id); False after a fault.

        One re-evaluation a stage at most, whatever the sub-swarms (it was one a sub-swarm: every
        final best): the others' final bests change no pose the run writes."""
        states = list(stage.states)
        if stage.master_state is not None:
            states.append(stage.master_state)
        if not states or any(s is None for s in states):
            return True  # nothing reported yet: no outcome to check
        winner = int(lowest_cost_index(sanitize_costs([s.best_cost for s in states])))
        reported = states[winner]
        if not isinstance(reported, ReportedState) or reported.by is None:
            return True  # the master computed it
        return self.verify_bests(stage, [(winner, reported.best_cost, reported.best_position, reported.by)])
