"""The barrier of one stage as pure bookkeeping: which reports are in, what the master may compute.

Within a stage a sub-swarm's iteration ``t + 1`` reads only its own state
(eq 1-2), and the master's iteration ``t`` reads the sub-swarms' states after
``t`` (eq 3-5, p^S_g). So every iteration of the sub-swarms is released with
the ``stage`` message itself: a worker runs its sub-swarms' iterations back to
back and reports every few of them (:mod:`master.runner`), with no message
from the master in between. The master takes each sub-swarm's reports in
order, computes its own iteration ``t`` once every sub-swarm has reported
``t``, and keeps the latest reported state of each for a take-over.
:class:`StageBarrier` keeps the counters that say what has arrived and when
the master's next iteration may run; :mod:`master.runner` does the sending
and the computing.

Iteration 0 is the initialisation: the master's own iteration 0 needs
nothing from the sub-swarms. The poses are those of the step-by-step
exchange first designed (docs/architecture.md), bit for bit; only the messages are fewer.
"""

from __future__ import annotations


class StageBarrier:
    """Counters of one stage's barrier.

    Parameters
    ----------
    n_subswarms : int
        Sub-swarms ``0 .. n_subswarms - 1``.
    iterations : int
        Iterations of the stage, the initialisation (0) included.
    has_master : bool
        Whether the master swarm runs too (False for PSO/HPSO plans).

    Attributes
    ----------
    reported : list of int
        Per sub-swarm, the last iteration whose state the master holds (-1: none yet).
    released : int
        The highest iteration the sub-swarms were told to run: the stage's last
        (the ``stage`` message releases them all).
    master_done : int
        The master swarm's last computed iteration (-1: none yet).
    """

    def __init__(self, n_subswarms: int, iterations: int, has_master: bool):
        if n_subswarms < 1 or iterations < 1:
            raise ValueError("a barrier needs at least one sub-swarm and one iteration")
        self.n_subswarms = n_subswarms
        self.iterations = iterations
        self.has_master = has_master
        self.reported = [-1] * n_subswarms
        self.released = iterations - 1
        self.master_done = -1 if has_master else iterations - 1

    def expects(self, swarm: int, iteration: int, last: int | None = None) -> bool:
        """True when a report of ``swarm`` covering iterations ``iteration .. last`` (default:
        ``iteration`` alone) is the next one wanted from it."""
        last = iteration if last is None else last
        return (0 <= swarm < self.n_subswarms and iteration == self.reported[swarm] + 1
                and iteration <= last <= self.released)

    def record(self, swarm: int, iteration: int, last: int | None = None) -> None:
        """The state of ``swarm`` after ``last`` (default ``iteration``) and its bests after
        ``iteration .. last`` have arrived (checked with :meth:`expects`)."""
        if not self.expects(swarm, iteration, last):
            raise ValueError(f"report of swarm {swarm} at iterations {iteration}..{last} is not expected "
                             f"(reported {self.reported[swarm] if 0 <= swarm < self.n_subswarms else '-'}, "
                             f"released {self.released})")
        self.reported[swarm] = iteration if last is None else last

    def complete(self, iteration: int) -> bool:
        """Every sub-swarm has reported ``iteration``."""
        return min(self.reported) >= iteration

    def master_due(self) -> int | None:
        """The master's next iteration when it can be computed now, else None.

        Iteration 0 any time; ``t >= 1`` once every sub-swarm reported ``t``.
        """
        t = self.master_done + 1
        if t >= self.iterations:
            return None
        return t if t == 0 or self.complete(t) else None

    def master_due_through(self) -> int | None:
        """The last of the master's iterations that can be computed now, from :meth:`master_due`
        on (0 for the initialisation alone; else every sub-swarm has reported it), or None."""
        t = self.master_due()
        if t is None or t == 0:
            return t
        return min(min(self.reported), self.iterations - 1)

    def master_computed(self, iteration: int, last: int | None = None) -> None:
        """The master has computed ``iteration .. last`` (default: ``iteration`` alone)."""
        last = iteration if last is None else last
        if iteration != self.master_done + 1 or not iteration <= last < self.iterations:
            raise ValueError(f"master iterations {iteration}..{last} out of order (done {self.master_done})")
        self.master_done = last

    def owes(self, swarm: int) -> bool:
        """``swarm`` has been released an iteration it has not reported yet."""
        return self.reported[swarm] < self.released

    @property
    def done(self) -> bool:
        """Every swarm, the master included, has its final iteration."""
        return self.complete(self.iterations - 1) and self.master_done == self.iterations - 1
