"""The keypoint term in pure numpy: the definition (docs/method.md §5b), and the evidence modes.

A frame's 2D evidence is ``keypoints (n_cams, K, 3)`` float64: per camera and
keypoint (:data:`~hmcpso_dist.body.markers.KEYPOINT_MARKERS`)
the detected ``x, y`` (pixels, distorted image coordinates) and a confidence
``w`` in [0, 1] (0: missing; ``x, y`` may then be NaN).

For a pose, the model's point of each keypoint (the marker of
:mod:`hmcpso_dist.body.markers`, a point rigid in one joint's frame) is
projected into each camera ``c`` with its distortion (``Camera.project``),
``p_ck``. With the Geman-McClure kernel ``rho(d) = d^2 / (d^2 + sigma_c^2)``
(1 where the point is within ``MIN_DEPTH_M`` of the image plane or behind it)
and ``sigma_c = KEYPOINT_SIGMA_FRACTION * hypot(width_c, height_c)``:

- ``G_c = sum_k w_ck rho(|p_ck - x_ck|)``: the labels as given;
- ``S_c = sum_k w_ck rho(|p_{c,s(k)} - x_ck|)``: left and right swapped
  (``s`` = :data:`~hmcpso_dist.body.markers.KEYPOINT_MIRROR`);
- ``f_k = sum_c min(G_c, S_c) / sum_c sum_k w_ck`` in [0, 1], 0 when the frame
  has no detection.

A wrong detection costs at most its confidence, whatever its distance, so it
cannot pull the fit; a detector's left/right swap in one camera costs that
camera nothing, so it cannot flip the body. The sums run camera by camera,
keypoint by keypoint, the given term before the swapped one, as the compiled
kernel does (:mod:`hmcpso_dist.likelihood.kernel`).

Evidence modes (``TrackerConfig.evidence``), with ``f_bse`` the BiS+E or S+E
cost and ``w`` ``TrackerConfig.keypoint_weight``:

``"silhouettes"`` (default)
    ``f = f_bse``: the paper's likelihood; the keypoints are not read.
``"all"``
    ``f = f_bse + w f_k``.
``"keypoints"``
    ``f = KEYPOINTS_SILHOUETTE_SCALE f_bse + w f_k``: the keypoints lead; the
    silhouettes and edges stay at a tenth of their weight, because the
    keypoints say nothing of a limb's axial twist or of the torso's girth, and
    a pose must still lie in view (a pose with no edge sample in any image
    costs ``WORST_COST`` in every mode).
``"auto"``
    ``"all"`` on a frame that holds a detection, ``"silhouettes"`` on one that does not.
"""

from __future__ import annotations

import numpy as np

from hmcpso_dist.body.markers import KEYPOINT_MARKERS, KEYPOINT_MIRROR, MARKER_TABLE
from hmcpso_dist.body.model import JOINT_NAMES
from hmcpso_dist.likelihood.sampling import MIN_DEPTH_M

__all__ = [
    "EVIDENCE_MODES", "DEFAULT_EVIDENCE", "DEFAULT_KEYPOINT_WEIGHT", "KEYPOINTS_SILHOUETTE_SCALE",
    "KEYPOINT_SIGMA_FRACTION", "N_KEYPOINTS", "SWAP_INDEX", "check_keypoints", "has_detections", "evidence_weights",
    "keypoint_anchors", "keypoint_sigma2", "observations", "keypoint_points", "keypoint_cost",
]

#: ``TrackerConfig.evidence`` values (see the module docstring).
EVIDENCE_MODES = ("auto", "silhouettes", "keypoints", "all")
DEFAULT_EVIDENCE = "silhouettes"
#: ``w``: the keypoint term's weight against BiS+E (chosen by measurement, docs/method.md §5b).
DEFAULT_KEYPOINT_WEIGHT = 1.0
#: The weight of BiS+E in the ``"keypoints"`` mode.
KEYPOINTS_SILHOUETTE_SCALE = 0.1
#: ``sigma_c`` as a fraction of camera c's image diagonal (22 px at 1088x1920, 8.2 px at 656x490).
KEYPOINT_SIGMA_FRACTION = 0.01
#: K, the keypoints per camera.
N_KEYPOINTS = len(KEYPOINT_MARKERS)

#: :data:`KEYPOINT_MIRROR` as the (K,) int64 array both implementations index.
SWAP_INDEX = np.array(KEYPOINT_MIRROR, dtype=np.int64)
SWAP_INDEX.setflags(write=False)


def check_keypoints(keypoints, n_cams: int, what: str = "keypoints") -> np.ndarray:
    """A frame's keypoints, checked: ``(n_cams, K, 3)`` float64, confidence in [0, 1], positions finite
    where the confidence is positive.

    Parameters
    ----------
    keypoints : np.ndarray, (n_cams, K, 3) float64
    n_cams : int
    what : str
        Named in the error.

    Returns
    -------
    np.ndarray, (n_cams, K, 3) float64, read-only (the array itself when it is already so)

    Raises
    ------
    ValueError
        One line naming ``what`` and the fault.
    """
    a = keypoints
    if not isinstance(a, np.ndarray) or a.dtype != np.float64:
        raise ValueError(f"{what}: must be a float64 array, got {getattr(a, 'dtype', type(a).__name__)}")
    if a.shape != (n_cams, N_KEYPOINTS, 3):
        raise ValueError(f"{what}: shape {a.shape}, expected ({n_cams}, {N_KEYPOINTS}, 3)")
    conf = a[..., 2]
    if not np.all((conf >= 0.0) & (conf <= 1.0)):  # NaN fails too
        raise ValueError(f"{what}: a confidence outside [0, 1] (or NaN)")
    if not np.all(np.isfinite(a[..., :2][conf > 0.0])):
        raise ValueError(f"{what}: a detected keypoint (confidence > 0) has a non-finite position")
    if a.flags.writeable or not a.flags.c_contiguous:
        a = np.ascontiguousarray(a).copy()
        a.setflags(write=False)
    return a


def has_detections(keypoints: np.ndarray | None) -> bool:
    """True when ``keypoints`` (n_cams, K, 3) holds a keypoint of positive confidence."""
    return keypoints is not None and bool(np.any(keypoints[..., 2] > 0.0))


def evidence_weights(mode: str, keypoints: np.ndarray | None, weight: float) -> tuple[str, float, float]:
    """The evidence a frame is scored with, and the weights of the two terms.

    Parameters
    ----------
    mode : str
        One of :data:`EVIDENCE_MODES`.
    keypoints : np.ndarray, (n_cams, K, 3), or None
        The frame's keypoints.
    weight : float
        ``w``, the keypoint term's weight.

    Returns
    -------
    evidence : {"silhouettes", "all", "keypoints"}
        What the frame is scored with (``"auto"`` resolved).
    keypoint_weight : float
        The weight of ``f_k`` (0 for "silhouettes").
    silhouette_scale : float
        The weight of ``f_bse``.

    Raises
    ------
    ValueError
        An unknown mode, or "all" / "keypoints" for a frame without a keypoints array.
    """
    if mode not in EVIDENCE_MODES:
        raise ValueError(f"evidence must be one of {EVIDENCE_MODES}, got {mode!r}")
    if mode == "auto":
        mode = "all" if has_detections(keypoints) else "silhouettes"
    if mode == "silhouettes":
        return mode, 0.0, 1.0
    if keypoints is None:
        raise ValueError(f"evidence {mode!r} needs the frame's keypoints, and it has none")
    return mode, float(weight), (KEYPOINTS_SILHOUETTE_SCALE if mode == "keypoints" else 1.0)


def keypoint_anchors(model) -> tuple[np.ndarray, np.ndarray]:
    """Where each keypoint sits on the body: a joint and an offset in its frame.

    The keypoint ``k`` of a pose is ``joint_positions[joint[k]] + joint_rotations[joint[k]] @ local[k]``
    (``BodyModel.forward``): the marker :func:`hmcpso_dist.body.markers.marker_positions` places,
    moved by the body's definition offset of that keypoint where it has one
    (``model.keypoint_offsets``, docs/body.md "Keypoint definitions").

    Parameters
    ----------
    model : BodyModel

    Returns
    -------
    joint : np.ndarray, (K,) int64
        Joint indices (``JOINT_NAMES``).
    local : np.ndarray, (K, 3) float64
        Offsets in the joint's frame, metres.
    """
    from hmcpso_dist.body.anthropometry import PART_NAMES

    rows = {row[0]: row for row in MARKER_TABLE}
    tables = model.tables
    joint = np.empty(N_KEYPOINTS, dtype=np.int64)
    local = np.zeros((N_KEYPOINTS, 3))
    for k, name in enumerate(KEYPOINT_MARKERS):
        _, segment, offset = rows[name]
        definition = np.asarray(model.keypoint_offsets.get(name, (0.0, 0.0, 0.0)), dtype=np.float64)
        if offset is None:
            joint[k] = JOINT_NAMES.index(segment)
            local[k] = definition
            continue
        # As markers._on_part: (t, u, v) in the part's frame, then into its joint's frame.
        p = PART_NAMES.index(segment)
        t, u, v = (float(x) for x in offset)
        tc = min(max(t, 0.0), 1.0)
        a_radius, b_radius = (1 - tc) * model.part_radii[p, 0] + tc * model.part_radii[p, 1]
        if segment in ("l_foot", "r_foot"):
            a_radius = float(model.ankle_height[0 if segment == "l_foot" else 1])
        in_part = np.array([u * a_radius, v * b_radius, t * float(model.part_lengths[p])])
        joint[k] = int(tables.part_joint[p])
        local[k] = tables.part_frame[p] @ in_part + definition
    joint.setflags(write=False)
    local.setflags(write=False)
    return joint, local


def keypoint_sigma2(sizes: np.ndarray) -> np.ndarray:
    """``sigma_c^2`` (n_cams,) float64 px^2 of cameras of ``sizes`` (n_cams, 2) ``(width, height)``."""
    s = np.asarray(sizes, dtype=np.float64)
    sigma = KEYPOINT_SIGMA_FRACTION * np.sqrt(s[:, 0] * s[:, 0] + s[:, 1] * s[:, 1])
    return np.ascontiguousarray(sigma * sigma)


def observations(keypoints: np.ndarray | None, n_cams: int) -> np.ndarray:
    """The keypoints as both implementations read them: ``(n_cams, K, 3)`` float64, x = y = 0 where the
    confidence is 0 (so no NaN enters the arithmetic); all zeros (no detection) for None."""
    out = np.zeros((n_cams, N_KEYPOINTS, 3))
    if keypoints is not None:
        out[:] = keypoints
        out[..., :2][out[..., 2] <= 0.0] = 0.0
    out.setflags(write=False)
    return out


def keypoint_points(model, joint: np.ndarray, local: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """The model's keypoints of ``poses`` (m, n_dof): (m, K, 3) world metres (see :func:`keypoint_anchors`).

    Each coordinate is ``t_r + R_r0 l_0 + R_r1 l_1 + R_r2 l_2``, summed left to right, as the kernel does.
    """
    kin = model.forward(poses)
    t = kin.joint_positions[:, joint]  # (m, K, 3)
    R = kin.joint_rotations[:, joint]  # (m, K, 3, 3)
    l0, l1, l2 = local[:, 0], local[:, 1], local[:, 2]
    return np.stack([t[..., r] + R[..., r, 0] * l0 + R[..., r, 1] * l1 + R[..., r, 2] * l2 for r in range(3)],
                    axis=-1)


def keypoint_cost(model, cameras, joint: np.ndarray, local: np.ndarray, obs: np.ndarray, sigma2: np.ndarray,
                  poses: np.ndarray) -> np.ndarray:
    """``f_k`` of many poses (the module docstring's definition).

    Parameters
    ----------
    model : BodyModel
    cameras : sequence of Camera, length n_cams
    joint, local : np.ndarray, (K,) int64 and (K, 3) float64
        :func:`keypoint_anchors` of ``model``.
    obs : np.ndarray, (n_cams, K, 3) float64
        :func:`observations` of the frame's keypoints.
    sigma2 : np.ndarray, (n_cams,) float64
        :func:`keypoint_sigma2`.
    poses : np.ndarray, (m, n_dof) float64
        Finite poses.

    Returns
    -------
    np.ndarray, (m,) float64 in [0, 1]
    """
    m = poses.shape[0]
    with np.errstate(all="ignore"):
        points = keypoint_points(model, joint, local, poses)
        num = np.zeros(m)
        den = 0.0
        for c, cam in enumerate(cameras):
            uv, depth = cam.project(points)  # (m, K, 2), (m, K)
            ok = (depth > MIN_DEPTH_M) & np.isfinite(uv[..., 0]) & np.isfinite(uv[..., 1])
            given = np.zeros(m)
            swapped = np.zeros(m)
            for k in range(N_KEYPOINTS):
                w = obs[c, k, 2]
                if not w > 0.0:
                    continue
                den += w
                x, y = obs[c, k, 0], obs[c, k, 1]
                for total, q in ((given, k), (swapped, SWAP_INDEX[k])):
                    dx = uv[:, q, 0] - x
                    dy = uv[:, q, 1] - y
                    d2 = dx * dx + dy * dy
                    total += w * np.where(ok[:, q], d2 / (d2 + sigma2[c]), 1.0)
            num += np.where(swapped < given, swapped, given)
    return num / den if den > 0.0 else np.zeros(m)
