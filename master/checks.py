"""What the master checks of a well-formed report before it believes it: pure decisions, no socket.

The protocol's validation (:func:`hmcpso_dist.protocol.validate`) checks a
report's shape: dtypes, shapes, finite positions, the ids. A report can pass all
of that and still lie. The rules here catch the lies that are cheap to catch:

* every position (the particles', the personal bests', the trail's) lies
  within the stage's bounds, and every velocity within ``+-vmax``: an honest
  sub-swarm is confined to them by construction (``Bounds.confine``);
* every cost is finite and within the fitness's range ``[0, WORST_COST]``
  (:mod:`hmcpso_dist.fitness`: valid poses cost [0, 2], unscorable ones 4.0),
  so a cost of -1 never wins;
* a reported best re-evaluated by the master costs the same, bit for bit
  (:func:`same_cost`): the run is deterministic, so an honest worker's cost
  of a position is the master's. The runner does this where it is cheap: each
  stage's final bests and every sub-swarm best that becomes p^S_g.

:func:`report_fault` returns what is wrong (or None); the runner acts (the
worker loses its sub-swarms and the stage starts again without it).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from hmcpso_dist.fitness import WORST_COST
from hmcpso_dist.protocol import TRAIL_COSTS, TRAIL_POSITIONS
from hmcpso_dist.swarm import Bounds

#: The costs a fitness can give (lower is better): [0, 2] for a scored pose, WORST_COST for the rest.
COST_RANGE = (0.0, float(WORST_COST))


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
