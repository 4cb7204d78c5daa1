"""The fitness in pure numpy: the definition of the maths (docs/method.md §2, §5).

Vectorised over poses, cameras and samples together (a loop over the handful
of cameras only for the projection and the look-ups). It is the fallback when
numba is missing, and the tests prove the compiled kernel equal to it.

For ``n`` poses, per camera ``c``, part ``j``: the outline quad (see
``sampling``), dropped from camera ``c`` when a corner is within
``MIN_DEPTH_M`` of the image plane or behind it. Samples whose nearest pixel
``(floor(u + 0.5), floor(v + 0.5))`` falls outside the image are skipped.

- eq 10: ``f_e = sum (1 - E)^2 / N_e`` over the valid edge samples of all cameras;
- eq 13: ``f_s = sum (1 - S)^2 / N_s`` over the valid interior samples of all cameras;
- S+E (eq 9): ``f = f_e + f_s``;
- BiS (§5 PROPOSAL): per view ``a_c = sum (1 - S) / N_s,c`` over the model's
  interior samples (1 when the model has none in view ``c``) and ``b_c`` = the
  fraction of the observed foreground samples covered by no part quad (within
  ``COVER_TOL_PX``; 0 when the view has none); ``f_bs = (mean_c a_c + mean_c
  b_c) / 2``; BiS+E: ``f = f_e + f_bs``.

Map values are uint8 levels, ``E = level / 255``: the sums are kept as exact
integers of ``d = 255 - level`` (``(1 - E)^2 = d^2 / 255^2``) and divided at the
end, so the compiled kernel reproduces them bit for bit whatever its order.

A pose that is not finite, inter-penetrates (§1) or leaves no valid edge sample
(nor, for S+E, interior sample) costs :data:`WORST_COST`.
"""

from __future__ import annotations

import numpy as np

from hmcpso_dist.likelihood.inputs import FitnessMaps
from hmcpso_dist.likelihood.sampling import COVER_TOL_PX, MIN_DEPTH_M, PARALLEL_TOL, SamplePlan

__all__ = ["WORST_COST", "KINDS", "N_TERMS", "outline_quads", "score"]

#: The cost of a pose that cannot be scored: above any valid cost (each eq-9 term is in [0, 1]).
WORST_COST = 4.0
#: Fitness kinds: one-sided silhouette + edge (eq 9) and bidirectional silhouette + edge (§5).
KINDS = ("s_e", "bis_e")
#: Columns of the terms array: f_e, f_s, mean_c a_c, mean_c b_c.
N_TERMS = 4


def outline_quads(start: np.ndarray, end: np.ndarray, rotation: np.ndarray, radii: np.ndarray, cameras,
                  centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Projected outline quads of every part in every camera (§2).

    Parameters
    ----------
    start, end : np.ndarray, (n, n_parts, 3)
        Axis ends of each part, world metres.
    rotation : np.ndarray, (n, n_parts, 3, 3)
        Part frames (columns: section axis a, section axis b, axis).
    radii : np.ndarray, (n_parts, 2, 2)
        ``[part, proximal|distal, a|b]`` semi-axes, metres.
    cameras : sequence of Camera, length n_cams
    centres : np.ndarray, (n_cams, 3)
        Camera centres, world metres.

    Returns
    -------
    quads : np.ndarray, (n, n_cams, n_parts, 4, 2)
        Corners ``q0 .. q3`` in pixels (see ``sampling``).
    valid : np.ndarray, (n, n_cams, n_parts) bool
        Every corner finite and at least ``MIN_DEPTH_M`` in front of the camera.
    """
    axis = end - start  # (n, P, 3)
    mid = 0.5 * (start + end)
    ray = mid[:, None] - centres[None, :, None]  # (n, C, P, 3)
    ax = np.broadcast_to(axis[:, None], ray.shape)
    d = np.stack([ax[..., 1] * ray[..., 2] - ax[..., 2] * ray[..., 1],
                  ax[..., 2] * ray[..., 0] - ax[..., 0] * ray[..., 2],
                  ax[..., 0] * ray[..., 1] - ax[..., 1] * ray[..., 0]], axis=-1)
    nd = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2])
    na = np.sqrt(ax[..., 0] * ax[..., 0] + ax[..., 1] * ax[..., 1] + ax[..., 2] * ax[..., 2])
    nr = np.sqrt(ray[..., 0] * ray[..., 0] + ray[..., 1] * ray[..., 1] + ray[..., 2] * ray[..., 2])
    ea = np.broadcast_to(rotation[:, None, :, :, 0], ray.shape)
    eb = np.broadcast_to(rotation[:, None, :, :, 1], ray.shape)
    parallel = ~(nd > PARALLEL_TOL * na * nr)  # also catches NaN
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where(parallel[..., None], ea, d / np.where(parallel, 1.0, nd)[..., None])
    da = d[..., 0] * ea[..., 0] + d[..., 1] * ea[..., 1] + d[..., 2] * ea[..., 2]
    db = d[..., 0] * eb[..., 0] + d[..., 1] * eb[..., 1] + d[..., 2] * eb[..., 2]
    ra_s, rb_s, ra_e, rb_e = radii[:, 0, 0], radii[:, 0, 1], radii[:, 1, 0], radii[:, 1, 1]
    ws = np.sqrt((ra_s * da) * (ra_s * da) + (rb_s * db) * (rb_s * db))[..., None]
    we = np.sqrt((ra_e * da) * (ra_e * da) + (rb_e * db) * (rb_e * db))[..., None]
    s, e = start[:, None], end[:, None]
    corners = np.stack([s + ws * d, e + we * d, e - we * d, s - ws * d], axis=-2)  # (n, C, P, 4, 3)
    quads = np.empty(corners.shape[:-1] + (2,))
    depth = np.empty(corners.shape[:-1])
    with np.errstate(all="ignore"):
        for c, cam in enumerate(cameras):
            quads[:, c], depth[:, c] = cam.project(corners[:, c])
        valid = np.all(depth > MIN_DEPTH_M, axis=-1) & np.all(np.isfinite(quads), axis=(-1, -2))
    return quads, valid


def _lookup(buffer: np.ndarray, offset: int, width: int, height: int, u: np.ndarray, v: np.ndarray,
            ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-pixel errors ``255 - level`` (int64, 0 outside) of one camera's map, and the in-image mask."""
    with np.errstate(invalid="ignore"):
        fu, fv = np.floor(u + 0.5), np.floor(v + 0.5)
        inside = ok & (fu >= 0.0) & (fu <= width - 1.0) & (fv >= 0.0) & (fv <= height - 1.0)
    index = np.where(inside, fv * width + fu, 0.0).astype(np.int64) + offset
    return np.where(inside, 255 - buffer[index].astype(np.int64), 0), inside


def score(model, cameras, centres: np.ndarray, plan: SamplePlan, maps: FitnessMaps, poses: np.ndarray,
          kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Costs of many poses (lower is better).

    Parameters
    ----------
    model : BodyModel
    cameras : sequence of Camera, length n_cams
    centres : np.ndarray, (n_cams, 3)
        Their centres, world metres.
    plan : SamplePlan
    maps : FitnessMaps
        Maps of the same cameras, in the same order.
    poses : np.ndarray, (n, n_dof) float64
    kind : {"s_e", "bis_e"}

    Returns
    -------
    costs : np.ndarray, (n,) float64
        Finite; :data:`WORST_COST` for poses that cannot be scored.
    terms : np.ndarray, (n, N_TERMS) float64
        f_e, f_s, mean a_c, mean b_c (1.0 where not scored).
    valid : np.ndarray, (n,) bool
        False where the cost is :data:`WORST_COST` because the pose could not be scored.
    """
    n = poses.shape[0]
    costs = np.full(n, WORST_COST)
    terms = np.ones((n, N_TERMS))
    valid = np.zeros(n, dtype=bool)
    idx, start, end, rot = _scorable_kinematics(model, poses)
    if idx.size == 0:
        return costs, terms, valid
    quads, qvalid = outline_quads(start, end, rot, np.asarray(model.part_radii, dtype=np.float64), cameras, centres)
    sums = [_camera_sums(plan, maps, c, quads[:, c], qvalid[:, c], kind == "bis_e") for c in range(len(cameras))]
    e_sq, e_n, s_sq, s_lin, s_n, b = (np.stack(column, axis=1) for column in zip(*sums))
    scored, cost, pose_terms = _costs(e_sq, e_n, s_sq, s_lin, s_n, b, kind)
    where = idx[scored]
    costs[where] = cost[scored]
    terms[where] = pose_terms[scored]
    valid[where] = True
    return costs, terms, valid


def _scorable_kinematics(model, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The poses that can be scored (finite, with finite kinematics, not inter-penetrating, §1) and their parts.

    Returns
    -------
    idx : np.ndarray, (m,) int64
        Their rows in ``poses`` (n, n_dof).
    start, end : np.ndarray, (m, n_parts, 3), or None when no pose is finite
    rot : np.ndarray, (m, n_parts, 3, 3), or None when no pose is finite
    """
    idx = np.nonzero(np.all(np.isfinite(poses), axis=1))[0]
    if idx.size == 0:
        return idx, None, None, None
    with np.errstate(all="ignore"):
        kin = model.forward(poses[idx])
        fine = (np.all(np.isfinite(kin.part_start), axis=(1, 2)) & np.all(np.isfinite(kin.part_end), axis=(1, 2))
                & np.all(np.isfinite(kin.part_rotation), axis=(1, 2, 3)))
        fine &= ~model.penetrates(kinematics=kin)
    return idx[fine], kin.part_start[fine], kin.part_end[fine], kin.part_rotation[fine]


def _camera_sums(plan: SamplePlan, maps: FitnessMaps, c: int, q: np.ndarray, qvalid: np.ndarray,
                 bidirectional: bool) -> tuple[np.ndarray, ...]:
    """One camera's sums for ``m`` poses: its quads ``q`` (m, P, 4, 2), valid where ``qvalid`` (m, P).

    Integer sums of d = 255 - level and d^2 (the error 1 - value is d / 255): exact.

    Returns
    -------
    e_sq, e_n : np.ndarray, (m,) int64
        Eq 10: sum of d^2 over the edge samples in the image, and their number.
    s_sq, s_lin, s_n : np.ndarray, (m,) int64
        Eq 13: sums of d^2 and d over the interior samples in the image, and their number.
    b : np.ndarray, (m,) float64
        §5 BiS ``b_c``: the fraction of the observed foreground samples no quad
        covers (0 when not ``bidirectional`` or the view has none).
    """
    w, h = (int(x) for x in maps.sizes[c])
    off = int(maps.pixel_offsets[c])
    e_part, g_part = plan.edge_part_index(), plan.grid_part_index()
    t = plan.edge_t[:, None]
    u, v = plan.grid_uv[:, 0:1], plan.grid_uv[:, 1:2]
    qe = q[:, e_part]  # (m, Ne, 4, 2)
    okp = qvalid[:, e_part]
    e_sq = np.zeros(q.shape[0], dtype=np.int64)
    e_n = np.zeros(q.shape[0], dtype=np.int64)
    for lo, hi in ((0, 1), (3, 2)):  # the two long sides, proximal -> distal
        pts = qe[:, :, lo] + t * (qe[:, :, hi] - qe[:, :, lo])
        d, inside = _lookup(maps.edge, off, w, h, pts[..., 0], pts[..., 1], okp)
        e_sq += np.sum(d * d, axis=1)
        e_n += np.sum(inside, axis=1)
    qg = q[:, g_part]
    a_ = qg[:, :, 3] + v * (qg[:, :, 0] - qg[:, :, 3])
    b_ = qg[:, :, 2] + v * (qg[:, :, 1] - qg[:, :, 2])
    pts = a_ + u * (b_ - a_)
    d, inside = _lookup(maps.silhouette, off, w, h, pts[..., 0], pts[..., 1], qvalid[:, g_part])
    b = np.zeros(q.shape[0])
    fg = maps.fg_points[maps.fg_offsets[c] : maps.fg_offsets[c + 1]]  # (k, 2)
    if bidirectional and fg.shape[0]:
        b = np.sum(~_covered(q, qvalid, fg), axis=1) / fg.shape[0]
    return e_sq, e_n, np.sum(d * d, axis=1), np.sum(d, axis=1), np.sum(inside, axis=1), b


def _costs(e_sq, e_n, s_sq, s_lin, s_n, b, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq 9 (S+E) or §5 BiS+E costs from the per-camera sums, each (m, n_cams).

    Returns
    -------
    scored : np.ndarray, (m,) bool
        Some edge sample in view (and, for S+E, some interior sample).
    cost : np.ndarray, (m,) float64
    terms : np.ndarray, (m, N_TERMS) float64
        f_e, f_s (1.0 without interior samples), mean_c a_c, mean_c b_c.
    """
    n_cams = e_sq.shape[1]
    ne = e_n.sum(axis=1)
    ns = s_n.sum(axis=1)
    # Camera means summed camera by camera, in order, as the kernel does.
    bs_model = np.zeros(e_sq.shape[0])
    bs_obs = np.zeros(e_sq.shape[0])
    with np.errstate(invalid="ignore", divide="ignore"):
        f_e = e_sq.sum(axis=1) / (65025.0 * ne)
        f_s = s_sq.sum(axis=1) / (65025.0 * ns)
        for c in range(n_cams):
            bs_model += np.where(s_n[:, c] > 0, s_lin[:, c] / (255.0 * s_n[:, c]), 1.0)
            bs_obs += b[:, c]
    bs_model /= n_cams
    bs_obs /= n_cams
    if kind == "bis_e":
        scored = ne > 0
        cost = f_e + 0.5 * (bs_model + bs_obs)
    else:
        scored = (ne > 0) & (ns > 0)
        cost = f_e + f_s
    return scored, cost, np.stack([f_e, np.where(ns > 0, f_s, 1.0), bs_model, bs_obs], axis=1)


def _covered(quads: np.ndarray, valid: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(m, k) bool: point ``k`` lies in some valid quad of pose ``m`` (edges included).

    ``quads`` (m, P, 4, 2) px, ``valid`` (m, P), ``points`` (k, 2) px. Each quad's
    edges become lines ``a u + b v + c`` oriented by the sign of the shoelace area
    so that the inside is ``>= 0`` for all four (a quad of zero area covers
    nothing), each moved out by ``COVER_TOL_PX``; a point must also lie within
    the quad's v range grown by ``COVER_TOL_PX``.
    """
    px, py = points[:, 0], points[:, 1]
    x, y = quads[..., 0], quads[..., 1]  # (m, P, 4)
    x1, y1 = np.roll(x, -1, axis=-1), np.roll(y, -1, axis=-1)
    terms = x * y1 - x1 * y
    area2 = ((terms[..., 0] + terms[..., 1]) + terms[..., 2]) + terms[..., 3]
    o = np.where(area2 > 0.0, 1.0, np.where(area2 < 0.0, -1.0, 0.0))[..., None]
    ex, ey = x1 - x, y1 - y
    c = (ey * x - ex * y) * o + COVER_TOL_PX * np.sqrt(ex * ex + ey * ey)
    a, b, c = (-ey * o)[..., None], (ex * o)[..., None], c[..., None]  # (m, P, 4, 1)
    inside = np.all(a * px + b * py + c >= 0.0, axis=-2)  # (m, P, k)
    inside &= (py >= (y.min(axis=-1) - COVER_TOL_PX)[..., None]) & (py <= (y.max(axis=-1) + COVER_TOL_PX)[..., None])
    inside &= (valid & (o[..., 0] != 0.0))[..., None]
    return inside.any(axis=1)
