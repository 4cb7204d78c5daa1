"""What the master checks of a well-formed report before it believes it: pure decisions, no socket.

The protocol's validation (:func:`hmcpso_dist.wire.validate`) checks a
report's shape: dtypes, shapes, the ids.
:func:`report_rejection` then checks it against the stage, and says why it is
refused, by kind:

* ``sender``: the sender does not own the sub-swarm it reports;
* ``schema``: a trail whose costs and positions differ in length, an
  evaluation count that is not the trail's iterations times the particles,
  positions or velocities that are not finite, NaN or -inf costs, a trail
  that does not end at the state's best;
* ``stale``: not the next iterations of that sub-swarm (a repeat, a gap,
  past the stage);
* ``fault``: a well-formed report that lies (:func:`report_fault`).

The runner drops the first three (counted by kind) and acts on a fault. The
rules that catch the lies that are cheap to catch:

* every position (the particles', the personal bests', the trail's) lies
  within the stage's bounds, and every velocity within ``+-vmax``: an honest
  sub-swarm is confined to them by construction (``Bounds.confine``);
* every cost is finite and within the fitness's range ``[0, WORST_COST]``
  (:mod:`hmcpso_dist.likelihood.fitness`: valid poses cost [0, 2], unscorable ones 4.0),
  so a cost of -1 never wins;
* a reported best re-evaluated by the master costs the same, bit for bit
  (:func:`same_cost`): the run is deterministic, so an honest worker's cost
  of a position is the master's. The runner does this where it is cheap: each
  stage's winner, and the sub-swarm bests that become p^S_g of the
  reports its spot check draws (:mod:`master.reevaluation`).

:func:`report_fault` returns what is wrong (or None); the runner acts (the
worker loses its sub-swarms and the stage starts again without it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from numba import njit

from hmcpso_dist.likelihood.reference import WORST_COST
from hmcpso_dist.optim.bounds import Bounds
from hmcpso_dist.optim.swarm import lowest_cost_index
from hmcpso_dist.wire import Message
from hmcpso_dist.wire.run_messages import TRAIL_COSTS, TRAIL_POSITIONS

#: The costs a fitness can give (lower is better): [0, 2] for a scored pose, WORST_COST for the rest.
COST_RANGE = (0.0, float(WORST_COST))


#: Kinds of :func:`report_rejection`: the runner drops a report of the first three, and declares
#: its sender faulty for the last.
REJECTION_KINDS = ("sender", "schema", "stale", "fault")


def report_rejection(plan, message: Message, sender: bytes, owners: Mapping[int, bytes | None],
                     reported: Sequence[int]) -> tuple[str, str] | None:
    """Why a validated ``report`` is refused in the running stage, or None when it is taken.

    Parameters
    ----------
    plan : StagePlan
        The running stage: ``n_subswarms``, ``iterations``, ``subswarm_particles``, ``bounds``.
    message : Message
        The report, validated against :func:`hmcpso_dist.wire.run_messages.report_spec` (state
        ``(n, d)`` / ``(n,)``, trail costs ``(m,)`` and positions ``(m', d)``).
    sender : bytes
        The identity of the worker that sent it.
    owners : mapping of int -> bytes or None
        Sub-swarm -> its owner this frame (None: the master).
    reported : sequence of int
        Per sub-swarm, the last iteration the master holds (-1: none; ``StageBarrier.reported``).

    Returns
    -------
    (str, str) or None
        ``(kind, detail)``: a kind of :data:`REJECTION_KINDS` and a one-line reason.
    """
    s, t = message.swarm, message.iteration
    if s is None or not 0 <= s < plan.n_subswarms or owners.get(s) != sender:
        return "sender", f"report of sub-swarm {s}, which it does not own"
    trail_costs, trail_positions = message.arrays[TRAIL_COSTS], message.arrays[TRAIL_POSITIONS]
    covered = trail_costs.shape[0]
    if covered < 1 or trail_positions.shape[0] != covered:
        return "schema", f"report with a trail of {covered} costs and {trail_positions.shape[0]} positions"
    first, last = t - covered + 1, plan.iterations - 1
    if first != reported[s] + 1 or t > last:
        return "stale", f"report of sub-swarm {s} iterations {first}..{t}, expected {reported[s] + 1}..{last}"
    if message.meta["n_evals"] != covered * plan.subswarm_particles:
        return "schema", (f"report with n_evals {message.meta['n_evals']}, "
                          f"expected {covered * plan.subswarm_particles}")
    arrays = message.arrays
    costs = arrays["pbest_costs"]
    lower, upper, vmax = plan.bounds.lower, plan.bounds.upper, plan.bounds.vmax
    if _values_pass(arrays["positions"], arrays["velocities"], arrays["pbest_positions"], costs, trail_costs,
                    trail_positions, lower, upper, vmax, COST_RANGE[0], COST_RANGE[1]):
        return None  # the honest report's path: every rule below in one compiled pass
    for name in ("positions", "velocities", "pbest_positions", TRAIL_POSITIONS):
        if not np.isfinite(arrays[name]).all():
            return "schema", f"report with non-finite {name}"
    # one reduction each: a NaN (min is NaN) or a -inf fails it
    if not costs.min() > -np.inf or not trail_costs.min() > -np.inf:
        return "schema", "report with NaN or -inf costs"
    if trail_costs[-1] != costs[int(lowest_cost_index(costs))]:
        return "schema", "report whose trail does not end at its state's best"
    fault = report_fault(plan.bounds, message.arrays)
    if fault is not None:
        return "fault", f"report of sub-swarm {s} iteration {t}: {fault}"
    return None


@njit(cache=True, nogil=True)
def _values_pass(positions, velocities, pbest_positions, pbest_costs, trail_costs, trail_positions, lower, upper,
                 vmax, lo, hi) -> bool:  # pragma: no cover - compiled
    """Whether a report passes every value rule of :func:`report_rejection` after its ids and lengths
    (finite costs within ``[lo, hi]``, the trail ending at the state's best, positions within
    ``[lower, upper]``, velocities within ``vmax``), in one pass: the master takes every report in,
    and the rules one numpy reduction each cost it 20 us a report. False sends the report through
    the rules one by one, which say what is wrong."""
    best = 0
    for i in range(pbest_costs.shape[0]):
        c = pbest_costs[i]
        if not (lo <= c <= hi):  # NaN, -inf and out-of-range alike
            return False
        if c < pbest_costs[best]:  # the lowest index among equal costs: lowest_cost_index
            best = i
    for i in range(trail_costs.shape[0]):
        if not (lo <= trail_costs[i] <= hi):
            return False
    if trail_costs[trail_costs.shape[0] - 1] != pbest_costs[best]:
        return False
    for array in (positions, pbest_positions, trail_positions):
        for i in range(array.shape[0]):
            for j in range(array.shape[1]):
                x = array[i, j]
                if not (math.isfinite(x) and lower[j] <= x <= upper[j]):
                    return False
    for i in range(velocities.shape[0]):
        for j in range(velocities.shape[1]):
            v = velocities[i, j]
            if not (math.isfinite(v) and abs(v) <= vmax[j]):
                return False
    return True


def report_fault(bounds: Bounds, arrays: Mapping[str, np.ndarray], cost_range: tuple[float, float] = COST_RANGE
                 ) -> str | None:
    """What is wrong with a validated report's values, or None.

    Parameters
    ----------
    bounds : Bounds
        The stage's bounds, ``d`` dimensions.
    arrays : mapping
        The report's arrays: ``positions``, ``velocities``, ``pbest_positions`` ``(n, d)``,
        ``pbest_costs`` ``(n,)``, the trail's costs ``(m,)`` and positions ``(m, d)``
        (shapes and dtypes already validated).
    cost_range : (float, float)
        Smallest and largest cost the fitness can give.

    Returns
    -------
    str or None
        A one-line reason, e.g. ``"pbest_costs: -1.0 outside [0.0, 4.0]"``.
    """
    lo, hi = cost_range
    for name in ("pbest_costs", TRAIL_COSTS):
        costs = arrays[name]
        if costs.size and not (costs.min() >= lo and costs.max() <= hi):  # NaN fails both
            bad = costs[~((costs >= lo) & (costs <= hi))][0]
            return f"{name}: {float(bad)!r} outside [{lo}, {hi}]"
    for name in ("positions", "pbest_positions", TRAIL_POSITIONS):
        positions = arrays[name]
        outside = (positions < bounds.lower) | (positions > bounds.upper)
        if outside.any():
            row, dim = (int(i[0]) for i in np.nonzero(outside))
            return (f"{name}[{row}, {dim}] = {float(positions[row, dim])!r} outside the stage's bounds "
                    f"[{float(bounds.lower[dim])!r}, {float(bounds.upper[dim])!r}]")
    velocities = arrays["velocities"]
    if (np.abs(velocities) > bounds.vmax).any():
        return "velocities beyond the stage's vmax"
    return None


def same_cost(reported: float, recomputed: float) -> bool:
    """Bit-for-bit equality of two float64 costs (``0.0`` and ``-0.0`` differ, as they would on disk)."""
    return np.float64(reported).tobytes() == np.float64(recomputed).tobytes()
