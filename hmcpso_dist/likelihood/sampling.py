"""Where on each projected body part the fitness looks (docs/method.md §2, §5 "Sampling").

Every part is drawn in a camera as the quadrilateral of its cone's outline
(§2): with ``s``, ``e`` the ends of the part's axis and ``d`` the unit direction
perpendicular to the axis and to the ray from the camera centre to the axis
midpoint, the corners are ::

    q0 = P(s + w_s d)   q1 = P(e + w_e d)   q2 = P(e - w_e d)   q3 = P(s - w_s d)

where ``P`` is the camera projection and ``w_s``, ``w_e`` the apparent half-widths
of the proximal and distal elliptical sections in direction ``d`` (the support
function of the ellipse, ``sqrt((a d.e_a)^2 + (b d.e_b)^2)``). The quad is convex
(the projective image of a planar trapezoid in front of the camera).

Samples are placed in the image, on that quad, at parameters fixed per part:

- edge samples (eq 10) on the two long sides ``q0 -> q1`` and ``q3 -> q2``, at
  ``t = k / (m - 1)``, ``k = 0 .. m - 1``, endpoints included;
- interior samples (eq 13) on a grid of cell centres ``(u, v)``, ``u`` along the
  axis and ``v`` across it: ``a = q3 + v (q0 - q3)``, ``b = q2 + v (q1 - q2)``,
  sample ``a + u (b - a)``.

The counts depend only on the part's size in metres and on ``density``, never on
the pose, so that every pose of a batch has arrays of the same shape. [PB]
spaces samples 5 px along the edges and 10 px across the interior, with at
least 4 intervals along an edge and 4 grid steps each way; at HumanEva's scale
(a subject 3.5-4 m from a 630 px focal length, ~170 px/m) those are 3 cm and
6 cm, the spacings used here at ``density = 1``; ``density`` divides them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "EDGE_SPACING_M", "GRID_SPACING_M", "MIN_EDGE_INTERVALS", "MIN_GRID_STEPS", "MIN_DEPTH_M", "PARALLEL_TOL",
    "COVER_TOL_PX", "SamplePlan",
]

#: Edge sample spacing along a long side at density 1, metres (~5 px at HumanEva scale, [PB]).
EDGE_SPACING_M = 0.03
#: Interior grid spacing at density 1, metres (~10 px at HumanEva scale, [PB]).
GRID_SPACING_M = 0.06
#: At least this many intervals along each long side ([PB]: 4).
MIN_EDGE_INTERVALS = 4
#: At least this many grid steps along and across a part ([PB]: 4).
MIN_GRID_STEPS = 4


@dataclass(frozen=True, eq=False)
class SamplePlan:
    """The fixed per-part sample parameters of one body model at one density.

    Attributes
    ----------
    density : float
        Samples per nominal spacing (1: [PB]'s 5 px / 10 px at HumanEva scale).
    edge_counts : np.ndarray, (n_parts,) int64
        Samples per long side of each part (each part has two sides).
    edge_offsets : np.ndarray, (n_parts + 1,) int64
        Part ``j``'s edge parameters are ``edge_t[edge_offsets[j]:edge_offsets[j + 1]]``.
    edge_t : np.ndarray, (sum(edge_counts),) float64
        Position along a side, 0 at the proximal corner, 1 at the distal one.
    grid_counts : np.ndarray, (n_parts, 2) int64
        Grid steps (along the axis, across it) of each part.
    grid_offsets : np.ndarray, (n_parts + 1,) int64
        Part ``j``'s interior samples are ``grid_uv[grid_offsets[j]:grid_offsets[j + 1]]``.
    grid_uv : np.ndarray, (sum of grid sizes, 2) float64
        ``(u, v)`` cell centres in (0, 1): ``u`` along the axis, ``v`` across it;
        part ``j``'s grid is every ``u`` of ``grid_u`` with every ``v`` of ``grid_v``,
        ``u`` outer.
    grid_u, grid_v : np.ndarray, (sum of grid_counts[:, 0],), (sum of grid_counts[:, 1],) float64
        The same grids as one axis each: part ``j``'s ``u`` values are
        ``grid_u[grid_u_offsets[j]:grid_u_offsets[j + 1]]`` (likewise ``v``).
    grid_u_offsets, grid_v_offsets : np.ndarray, (n_parts + 1,) int64
    """

    density: float
    edge_counts: np.ndarray
    edge_offsets: np.ndarray
    edge_t: np.ndarray
    grid_counts: np.ndarray
    grid_offsets: np.ndarray
    grid_uv: np.ndarray
    grid_u: np.ndarray
    grid_v: np.ndarray
    grid_u_offsets: np.ndarray
    grid_v_offsets: np.ndarray

    @classmethod
    def for_model(cls, model, density: float = 1.0) -> SamplePlan:
        """The plan for ``model``'s parts (``model.part_lengths``, ``model.part_radii``).

        Parameters
        ----------
        model : BodyModel
            Supplies ``part_lengths`` (n_parts,) m and ``part_radii`` (n_parts, 2, 2) m.
        density : float
            > 0; spacings are ``EDGE_SPACING_M / density`` and ``GRID_SPACING_M / density``.

        Returns
        -------
        SamplePlan
        """
        density = float(density)
        if not (math.isfinite(density) and 0.05 <= density <= 20.0):
            raise ValueError(f"density must be a number in [0.05, 20], got {density!r}")
        lengths = np.asarray(model.part_lengths, dtype=np.float64)
        radii = np.asarray(model.part_radii, dtype=np.float64)
        widths = 2.0 * radii.max(axis=(1, 2))  # the widest a part can look, m
        edge_spacing, grid_spacing = EDGE_SPACING_M / density, GRID_SPACING_M / density
        edge_counts = np.array(
            [max(MIN_EDGE_INTERVALS, math.ceil(L / edge_spacing - 1e-9)) + 1 for L in lengths], dtype=np.int64
        )
        def steps(size: float) -> int:
            return max(MIN_GRID_STEPS, math.ceil(size / grid_spacing - 1e-9))

        grid_counts = np.array([[steps(L), steps(W)] for L, W in zip(lengths, widths)], dtype=np.int64)
        edge_t = np.concatenate([np.linspace(0.0, 1.0, int(m)) for m in edge_counts])
        grids, us, vs = [], [], []
        for n_u, n_v in grid_counts:
            u = (np.arange(n_u) + 0.5) / n_u
            v = (np.arange(n_v) + 0.5) / n_v
            grids.append(np.stack(np.meshgrid(u, v, indexing="ij"), axis=-1).reshape(-1, 2))
            us.append(u)
            vs.append(v)
        grid_uv = np.concatenate(grids)
        plan = cls(
            density=density,
            edge_counts=edge_counts,
            edge_offsets=np.concatenate([[0], np.cumsum(edge_counts)]).astype(np.int64),
            edge_t=edge_t,
            grid_counts=grid_counts,
            grid_offsets=np.concatenate([[0], np.cumsum(grid_counts.prod(axis=1))]).astype(np.int64),
            grid_uv=np.ascontiguousarray(grid_uv),
            grid_u=np.concatenate(us),
            grid_v=np.concatenate(vs),
            grid_u_offsets=np.concatenate([[0], np.cumsum(grid_counts[:, 0])]).astype(np.int64),
            grid_v_offsets=np.concatenate([[0], np.cumsum(grid_counts[:, 1])]).astype(np.int64),
        )
        for array in (plan.edge_counts, plan.edge_offsets, plan.edge_t, plan.grid_counts, plan.grid_offsets,
                      plan.grid_uv, plan.grid_u, plan.grid_v, plan.grid_u_offsets, plan.grid_v_offsets):
            array.setflags(write=False)
        return plan

    @property
    def n_parts(self) -> int:
        """Number of body parts."""
        return int(self.edge_counts.size)

    @property
    def edges_per_camera(self) -> int:
        """Edge samples of one pose in one camera (both sides of every part)."""
        return int(2 * self.edge_t.size)

    @property
    def interior_per_camera(self) -> int:
        """Interior samples of one pose in one camera."""
        return int(self.grid_uv.shape[0])

    def edge_part_index(self) -> np.ndarray:
        """(sum(edge_counts),) int64: the part each entry of ``edge_t`` belongs to."""
        return np.repeat(np.arange(self.n_parts), self.edge_counts)

    def grid_part_index(self) -> np.ndarray:
        """(n interior,) int64: the part each row of ``grid_uv`` belongs to."""
        return np.repeat(np.arange(self.n_parts), self.grid_counts.prod(axis=1))


#: A corner nearer than this to a camera's image plane (or behind it), metres,
#: drops the whole part from that camera: its quad would be unbounded or flipped.
MIN_DEPTH_M = 0.05
#: ``|axis x ray| <= PARALLEL_TOL |axis| |ray|``: the camera looks along the part's
#: axis and the outline direction is undefined; the section axis a is used instead.
PARALLEL_TOL = 1e-9
#: BiS: an observed foreground pixel counts as covered by a part when its centre
#: lies within this distance (px) outside the part's quad (each edge line moved
#: out by it, the quad's v range grown by it). A pixel is a unit square, and the
#: silhouettes mark pixels the person overlaps: on the true pose of a synthetic
#: capture 6.3 % of the foreground pixels (656 x 490) lie outside every quad, 2.3 %
#: farther than 0.5 px.
COVER_TOL_PX = 0.5
