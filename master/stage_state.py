"""What the master holds of the stage it is running: the sub-swarms' latest states and their bests.

Pure data, no socket. A report brings a sub-swarm's full state after its last
iteration (kept for a take-over, docs/architecture.md "Failure handling") and
the *trail*, its best after each iteration covered; the master's own step
(eq 3-5) reads only the trails, iteration by iteration, so
:meth:`StageState.hold_state` files each trail entry under its iteration until
the master has computed it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hmcpso_dist.optim.swarm import STATE_FIELDS, SwarmState, lowest_cost_index
from hmcpso_dist.trackers.stages import StagePlan
from hmcpso_dist.wire import Expectations
from master.barrier import StageBarrier


class ReportedState:
    """A sub-swarm state as reported: the validated arrays, with what ``best_of_states`` reads.

    Parameters
    ----------
    arrays : dict of str -> numpy.ndarray
        :data:`hmcpso_dist.optim.swarm.STATE_FIELDS`: ``positions`` ``(n, d)``, ``pbest_costs`` ``(n,)`` ...
    iteration : int
        The iteration the state is after.
    by : bytes, optional
        The reporting worker; None: computed by the master itself (trusted).
    """

    __slots__ = ("arrays", "iteration", "by")

    def __init__(self, arrays: dict[str, np.ndarray], iteration: int, by: bytes | None = None):
        self.arrays = arrays
        self.iteration = iteration
        self.by = by

    @classmethod
    def computed(cls, state: SwarmState, iteration: int) -> ReportedState:
        """A state the master computed itself."""
        return cls(state.pack(), iteration)

    @property
    def best_cost(self) -> float:
        costs = self.arrays["pbest_costs"]
        return float(costs[int(lowest_cost_index(costs))])

    @property
    def best_position(self) -> np.ndarray:
        return self.arrays["pbest_positions"][int(lowest_cost_index(self.arrays["pbest_costs"]))]

    def state(self) -> SwarmState:
        return SwarmState.unpack({name: self.arrays[name] for name in STATE_FIELDS})


class TrailBest:
    """One entry of a report's trail: a sub-swarm's best after one iteration (what
    ``best_of_states`` reads), who reported it (None: the master), and whether its report was
    drawn by the spot check (:mod:`master.reevaluation`: re-evaluated if it becomes p^S_g)."""

    __slots__ = ("best_cost", "best_position", "by", "drawn")

    def __init__(self, best_cost: float, best_position: np.ndarray, by: bytes | None = None, drawn: bool = True):
        self.best_cost = best_cost
        self.best_position = best_position
        self.by = by
        self.drawn = drawn


@dataclass
class StageState:
    """One stage as the master runs it: the plan, its barrier, what it accepts, what has come in.

    Attributes
    ----------
    plan : StagePlan
    barrier : StageBarrier
    expectations : Expectations
        What a report must be in this stage (ids, shapes).
    fitness : callable
        Stage positions ``(n, d)`` -> costs ``(n,)``, timed (``stage_fitness``).
    states : list of ReportedState or None
        Per sub-swarm, the latest state (None before its first report).
    master_state : SwarmState or None
        The master swarm after its last computed iteration.
    evaluations : int
        Fitness evaluations of the stage so far, every swarm's.
    pending : dict of int -> list of TrailBest or None
        The sub-swarms' bests of each iteration the master has yet to compute, per
        sub-swarm (``states`` holds only the latest, which may be further along).
    restart : bool
        A worker's report was found false: the stage starts again from its plan without it.
    verified : dict of int -> (float, bytes)
        Per sub-swarm, ``(cost, position bytes)`` of its best the master last re-evaluated.
    """

    plan: StagePlan
    barrier: StageBarrier
    expectations: Expectations
    fitness: object
    states: list
    master_state: SwarmState | None = None
    evaluations: int = 0
    pending: dict = field(default_factory=dict)
    restart: bool = False
    verified: dict = field(default_factory=dict)

    def hold_state(self, swarm: int, reported: ReportedState, trail: list | None = None) -> None:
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
