"""Articulated body model: kinematic tree, part frames, forward kinematics, inter-penetration.

Implements docs/method.md §1 (tree, parts, virtual markers, inter-penetration)
and the resolution A10 (Euler ZXY). The pose vectors it reads (DOF names,
limits, hierarchy stages) are :mod:`hmcpso_dist.body.layouts`; the part dimensions
of a subject (lengths, radii, joint placements, overrides) are
:mod:`hmcpso_dist.body.anthropometry`; the arrays the model fills and evaluates are
:class:`~hmcpso_dist.body.kinematic_tables.KinematicTables`.

Forward kinematics reads any layout by name, so a 31-DOF pose and its 34-DOF
conversion give the same markers whenever the dropped DOFs (``head_y``,
``head_z`` one way; ``torso_x``, wrists, ankles the other) are 0, and a 34-DOF
pose and its 36-DOF conversion always do.

The neck: the head joint sits at the base of the neck (the torso's end,
``Thorax``), and the head part (base of the neck to the top of the head)
turns about it as one rigid piece, so its angles are the head's on the trunk,
as a clinician measures a neck's range. In ZXY order that is the axial turn
about the trunk's vertical first, then the side tilt about the turned face's
forward axis, then the nod about the turned and tilted head's own left axis.

Frames and zero pose
--------------------
World: Z up. At the zero pose (all angles 0) the subject faces +X, its left is
+Y, arms hang down, legs are straight, and every joint frame is aligned with
the world (x anterior, y left, z up). The root translation is the pelvis
centre. A joint's local rotation is Euler ZXY, ``R = Rz(z) Rx(x) Ry(s*y)``
(A10), with the DOFs a joint lacks set to 0 (a 2-DOF clavicle is ``Rx Ry``, a
1-DOF hinge ``Ry``); ``s`` is the sign of the y column below, chosen so that a
positive y angle is flexion everywhere. x and z angles are plain right-handed
rotations about the (parent-rotated) world axes, so their anatomical meaning
flips between left and right (y points left) and the limits mirror:
``right [lo, hi] = [-hi_left, -lo_left]`` for x and z, equal for y (the
limits themselves: :mod:`hmcpso_dist.body.layouts`).

Sign table (positive angle ->)

=============  ===========================  ====================================  ============================
joint          x (about anterior axis)      y (about the left axis; s)            z (about the vertical)
=============  ===========================  ====================================  ============================
pelvis         top tilts to the right       anterior tilt, top forward (s=+1)     yaw to the left (+X -> +Y)
torso          lateral bend to the right    flexion, bend forward (s=+1)          twist to the left
head           tilt to the right            (31, 36) nod forward (s=+1)           (31, 36) turn to the left
l_clavicle     elevation                    protraction, arm forward (s=-1)       -
r_clavicle     depression                   protraction, arm forward (s=-1)       -
l_shoulder     abduction                    flexion, arm forward (s=-1)           external rotation
r_shoulder     adduction                    flexion, arm forward (s=-1)           internal rotation
l/r_elbow      -                            flexion, wrist forward (s=-1)         -
l/r_wrist      -                            flexion, hand forward (s=-1)          -
l_hip          abduction                    flexion, knee forward (s=-1)          external rotation
r_hip          adduction                    flexion, knee forward (s=-1)          internal rotation
l/r_knee       -                            flexion, ankle backward (s=+1)        -
l/r_ankle      -                            dorsiflexion, toes up (s=-1)          -
=============  ===========================  ====================================  ============================

Parts
-----
15 truncated elliptical cones (``PART_NAMES``; their dimensions:
:mod:`hmcpso_dist.body.anthropometry`). Each part hangs off one joint:
``part_start`` is that joint's centre, ``part_end = part_start + length *
axis``. ``part_rotation`` columns are (section axis a, section axis b, axis).

Inter-penetration (§1 [PB] ``Valid()``): the parts of ``PENETRATION_PAIRS``
(L/R forearm-torso, calf-calf as [PB], plus thigh-thigh) become chains of at
most 20 spheres inscribed in the cones; any overlap within a pair rejects
the pose. The neutral pose and walking poses clear them.

Virtual markers (``MARKER_NAMES``, HumanEva's 15 joints): Pelvis = pelvis
centre (root), Thorax = base of the neck (torso end), Head = top of the head
(head end), the others at joint centres.

Shapes of arrays: a batch of poses is ``(n, n_dof)`` float64; every method
that takes poses also takes one pose ``(n_dof,)`` and then returns a leading
dimension of 1 (``clip`` and :func:`convert_poses` keep the input's shape).
A non-finite value anywhere in a pose makes all of that pose's outputs non-finite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from hmcpso_dist.body.anthropometry import PART_NAMES, REFERENCE_HEIGHT, segment_dimensions
from hmcpso_dist.body.kinematic_tables import KinematicTables
from hmcpso_dist.body.layouts import (
    LAYOUT_34,
    BodyLayout,
    layout_by_name,
)
from hmcpso_dist.errors import HmcpsoError

__all__ = [
    "MARKER_NAMES",
    "JOINT_NAMES",
    "PENETRATION_PAIRS",
    "Kinematics",
    "joint_offsets",
    "pair_reach2",
    "BodyModel",
]


# ---------------------------------------------------------------------------
# The tree (docs/method.md §1)
# ---------------------------------------------------------------------------

MARKER_NAMES: tuple[str, ...] = (
    "Pelvis", "Thorax", "Head", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist",
    "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle",
)  # fmt: skip

# The rotational joints in breadth-first order (each level contiguous), with
# their parent and the DOF names of their Euler slots (z, x, y) and the sign s
# of the y angle (module docstring).
_JOINTS: tuple[tuple[str, str | None, tuple[str | None, str | None, str | None], float], ...] = (
    ("pelvis", None, ("pelvis_z", "pelvis_x", "pelvis_y"), 1.0),
    ("torso", "pelvis", ("torso_z", "torso_x", "torso_y"), 1.0),
    ("l_hip", "pelvis", ("l_hip_z", "l_hip_x", "l_hip_y"), -1.0),
    ("r_hip", "pelvis", ("r_hip_z", "r_hip_x", "r_hip_y"), -1.0),
    ("head", "torso", ("head_z", "head_x", "head_y"), 1.0),
    ("l_clavicle", "torso", (None, "l_clavicle_x", "l_clavicle_y"), -1.0),
    ("r_clavicle", "torso", (None, "r_clavicle_x", "r_clavicle_y"), -1.0),
    ("l_knee", "l_hip", (None, None, "l_knee_y"), 1.0),
    ("r_knee", "r_hip", (None, None, "r_knee_y"), 1.0),
    ("l_shoulder", "l_clavicle", ("l_shoulder_z", "l_shoulder_x", "l_shoulder_y"), -1.0),
    ("r_shoulder", "r_clavicle", ("r_shoulder_z", "r_shoulder_x", "r_shoulder_y"), -1.0),
    ("l_ankle", "l_knee", (None, None, "l_ankle_y"), -1.0),
    ("r_ankle", "r_knee", (None, None, "r_ankle_y"), -1.0),
    ("l_elbow", "l_shoulder", (None, None, "l_elbow_y"), -1.0),
    ("r_elbow", "r_shoulder", (None, None, "r_elbow_y"), -1.0),
    ("l_wrist", "l_elbow", (None, None, "l_wrist_y"), -1.0),
    ("r_wrist", "r_elbow", (None, None, "r_wrist_y"), -1.0),
)
JOINT_NAMES: tuple[str, ...] = tuple(j[0] for j in _JOINTS)
_J = {name: i for i, name in enumerate(JOINT_NAMES)}

# Part -> the joint it hangs off, its axis direction and its zero-pose frame
# (columns a, b, axis): vertical-up parts (x, y, z); hanging parts (x, -y, -z);
# feet (z, -y, x). All proper rotations.
_UP = np.eye(3)
_DOWN = np.diag([1.0, -1.0, -1.0])
_FOOT = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
_PART_JOINT = {
    "pelvis": ("pelvis", _DOWN), "torso": ("torso", _UP), "head": ("head", _UP),
    "l_upper_arm": ("l_shoulder", _DOWN), "l_forearm": ("l_elbow", _DOWN), "l_hand": ("l_wrist", _DOWN),
    "r_upper_arm": ("r_shoulder", _DOWN), "r_forearm": ("r_elbow", _DOWN), "r_hand": ("r_wrist", _DOWN),
    "l_thigh": ("l_hip", _DOWN), "l_calf": ("l_knee", _DOWN), "l_foot": ("l_ankle", _FOOT),
    "r_thigh": ("r_hip", _DOWN), "r_calf": ("r_knee", _DOWN), "r_foot": ("r_ankle", _FOOT),
}  # fmt: skip

# Marker -> joint (an index into JOINT_NAMES) or the head top (index len(JOINT_NAMES)).
_MARKER_SOURCE = {
    "Pelvis": "pelvis", "Thorax": "head", "Head": "head_top",
    "RShoulder": "r_shoulder", "RElbow": "r_elbow", "RWrist": "r_wrist",
    "LShoulder": "l_shoulder", "LElbow": "l_elbow", "LWrist": "l_wrist",
    "RHip": "r_hip", "RKnee": "r_knee", "RAnkle": "r_ankle",
    "LHip": "l_hip", "LKnee": "l_knee", "LAnkle": "l_ankle",
}  # fmt: skip

#: Part pairs checked for inter-penetration (§1 [PB] Valid(), plus thigh-thigh).
PENETRATION_PAIRS: tuple[tuple[str, str], ...] = (
    ("l_forearm", "torso"),
    ("r_forearm", "torso"),
    ("l_calf", "r_calf"),
    ("l_thigh", "r_thigh"),
)
_MAX_SPHERES = 20


def joint_offsets(lengths, hip_width: float, hip_drop: float, hip_forward: float, shoulder_width: float,
                  shoulder_drop: float, shoulder_forward: float) -> np.ndarray:
    """Each joint's offset in its parent's frame (= its world displacement at the zero pose).

    Parameters
    ----------
    lengths : array_like, (15,)
        Part lengths, ``PART_NAMES`` order, m.
    hip_width, hip_drop, hip_forward, shoulder_width, shoulder_drop, shoulder_forward : float
        Where the hip and shoulder joint centres sit in the pelvis and torso, m
        (:mod:`hmcpso_dist.body.anthropometry`).

    Returns
    -------
    np.ndarray, (17, 3)
        ``JOINT_NAMES`` order, m.
    """
    L = dict(zip(PART_NAMES, np.asarray(lengths, dtype=np.float64).tolist()))
    half_hip, half_sh = hip_width / 2, shoulder_width / 2
    offsets = {
        "pelvis": (0, 0, 0), "torso": (0, 0, 0),
        "l_hip": (hip_forward, half_hip, -hip_drop), "r_hip": (hip_forward, -half_hip, -hip_drop),
        "head": (0, 0, L["torso"]), "l_clavicle": (0, 0, L["torso"]), "r_clavicle": (0, 0, L["torso"]),
        "l_knee": (0, 0, -L["l_thigh"]), "r_knee": (0, 0, -L["r_thigh"]),
        "l_shoulder": (shoulder_forward, half_sh, -shoulder_drop),
        "r_shoulder": (shoulder_forward, -half_sh, -shoulder_drop),
        "l_ankle": (0, 0, -L["l_calf"]), "r_ankle": (0, 0, -L["r_calf"]),
        "l_elbow": (0, 0, -L["l_upper_arm"]), "r_elbow": (0, 0, -L["r_upper_arm"]),
        "l_wrist": (0, 0, -L["l_forearm"]), "r_wrist": (0, 0, -L["r_forearm"]),
    }  # fmt: skip
    return np.array([offsets[name] for name in JOINT_NAMES], dtype=np.float64)


def pair_reach2(lengths, radii, chain_parts, chain_t, pair_a, pair_b) -> np.ndarray:
    """Squared touching distances of the penetration sphere chains (§1 [PB] Valid()).

    A sphere at ``t`` along a part has the radius of the smaller section
    semi-axis there, divided by the cone's slant factor as [PB], so it lies
    inside the cone.

    Parameters
    ----------
    lengths : (15,) m;  radii : (15, 2, 2) m
    chain_parts : (n_chains,) int;  chain_t : (n_chains, k)
    pair_a, pair_b : (n_pairs,) int, indices into the chains

    Returns
    -------
    np.ndarray, (n_pairs, k, k)
    """
    radii = np.asarray(radii, dtype=np.float64)[chain_parts]
    r0, r1 = radii[:, 0].min(axis=1)[:, None], radii[:, 1].min(axis=1)[:, None]
    length = np.asarray(lengths, dtype=np.float64)[chain_parts][:, None]
    radius = (r0 + chain_t * (r1 - r0)) / np.sqrt(1.0 + ((r1 - r0) / length) ** 2)
    return (radius[pair_a][:, :, None] + radius[pair_b][:, None, :]) ** 2


# ---------------------------------------------------------------------------
# Kinematics
# ---------------------------------------------------------------------------


@dataclass
class Kinematics:
    """Forward-kinematics output for ``n`` poses (world frame, metres).

    Attributes
    ----------
    part_start : np.ndarray, (n, 15, 3)
        Proximal end of each part's cone axis (``PART_NAMES`` order).
    part_end : np.ndarray, (n, 15, 3)
        Distal end.
    part_rotation : np.ndarray, (n, 15, 3, 3)
        Part frame -> world; columns: section axis a, section axis b, axis direction.
    markers : np.ndarray, (n, 15, 3)
        The virtual markers, ``MARKER_NAMES`` order.
    joint_positions : np.ndarray, (n, 17, 3)
        Joint centres, ``JOINT_NAMES`` order.
    joint_rotations : np.ndarray, (n, 17, 3, 3)
        Joint frame -> world (identity for every joint at the zero pose).
    """

    part_start: np.ndarray
    part_end: np.ndarray
    part_rotation: np.ndarray
    markers: np.ndarray
    joint_positions: np.ndarray
    joint_rotations: np.ndarray

    def __len__(self) -> int:
        return self.markers.shape[0]


class BodyModel:
    """The 15-part articulated body of §1 for one subject.

    Parameters
    ----------
    height : float
        Subject height, metres (0.5-2.5). Scales every length and radius.
    layout : BodyLayout or str
        ``LAYOUT_34`` (default), ``LAYOUT_31``, ``LAYOUT_36`` or their names.
    segment_overrides : mapping, optional
        Per part (``PART_NAMES``): ``{"length": m, "radii": r}`` with ``r`` one
        value, ``(a, b)`` or ``[[a_prox, b_prox], [a_dist, b_dist]]`` metres.
        Extra keys: ``pelvis`` ``hip_width`` (between hip joint centres),
        ``hip_drop`` (hips below the pelvis centre); ``torso``
        ``shoulder_width``, ``shoulder_drop`` (below the thorax);
        ``l_foot``/``r_foot`` ``ankle_height`` (ankle above the sole).
    capture_volume : ((x, y, z), (x, y, z)), optional
        Root translation bounds in metres (default ``DEFAULT_CAPTURE_VOLUME``).
    keypoint_offsets : mapping, optional
        Keypoint name -> ``(x, y, z)`` m: where a detector's point of that name
        sits from the body's own point, in the frame of the joint it hangs off
        (the keypoint term's anchors, :func:`hmcpso_dist.likelihood.keypoint_term.keypoint_anchors`;
        docs/body.md, "Keypoint definitions"). Checked by :class:`~hmcpso_dist.body.shape.BodySpec`.

    Attributes
    ----------
    layout : BodyLayout
    n_dof : int
    part_lengths : np.ndarray, (15,) m
    part_radii : np.ndarray, (15, 2, 2) m; ``[part, proximal|distal, a|b]``
    ankle_height : np.ndarray, (2,) m, left and right
    keypoint_offsets : dict[str, tuple[float, float, float]]
        m, in joint frames (the parameter; empty: the detector's points are the body's own)
    hip_width, hip_drop, shoulder_width, shoulder_drop : float, m
    sphere_counts : dict[str, int]
        Spheres per part in the inter-penetration chains.
    """

    def __init__(
        self,
        height: float = REFERENCE_HEIGHT,
        layout: BodyLayout | str = LAYOUT_34,
        segment_overrides: Mapping[str, Mapping[str, object]] | None = None,
        capture_volume=None,
        keypoint_offsets: Mapping[str, tuple[float, float, float]] | None = None,
    ):
        self.keypoint_offsets = {str(k): tuple(float(x) for x in v) for k, v in (keypoint_offsets or {}).items()}
        try:
            height = float(height)
        except (TypeError, ValueError):
            raise HmcpsoError(f"subject height {height!r} is not a number (metres)") from None
        if not (0.5 <= height <= 2.5):
            raise HmcpsoError(f"subject height {height!r} m is not plausible (expected metres, 0.5-2.5)")
        self.height = height
        layout = layout_by_name(layout)
        if capture_volume is not None:
            try:
                lo, hi = (np.asarray(v, dtype=np.float64).reshape(3) for v in capture_volume)
            except (TypeError, ValueError):
                raise HmcpsoError("capture_volume must be ((xmin, ymin, zmin), (xmax, ymax, zmax)) in metres") from None
            if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
                raise HmcpsoError(f"capture_volume {lo.tolist()}..{hi.tolist()} must be finite with min < max")
            layout = layout.with_translation_bounds(lo, hi)
        self.layout = layout
        self.n_dof = layout.n_dof
        self._set_shapes(segment_overrides or {})
        self._build_tables()

    # -- construction -----------------------------------------------------

    def _set_shapes(self, overrides: Mapping[str, Mapping[str, object]]) -> None:
        dims = segment_dimensions(self.height, overrides)
        self.part_lengths = dims.part_lengths
        self.part_radii = dims.part_radii
        self.ankle_height = dims.ankle_height
        self.hip_width = dims.hip_width
        self.hip_drop = dims.hip_drop
        self.hip_forward = dims.hip_forward
        self.shoulder_width = dims.shoulder_width
        self.shoulder_drop = dims.shoulder_drop
        self.shoulder_forward = dims.shoulder_forward

    def _build_tables(self) -> None:
        layout = self.layout
        n_j = len(_JOINTS)
        index = {name: j for j, name in enumerate(JOINT_NAMES)}
        slot_dof = np.full((n_j, 3), -1, dtype=np.int64)
        slot_sign = np.ones((n_j, 3))
        parent = np.full(n_j, -1, dtype=np.int64)
        for j, (_, par, slots, y_sign) in enumerate(_JOINTS):
            parent[j] = -1 if par is None else index[par]
            for k, dof in enumerate(slots):  # z, x, y
                if dof is not None and dof in layout:
                    slot_dof[j, k] = layout.index(dof)
            slot_sign[j, 2] = y_sign

        # Inter-penetration sphere chains (§1 [PB] IntersectingCylinders): spheres
        # inscribed in the cone, so a reported overlap is a real one. Spacing <= the
        # smallest sphere radius so the chain has no gaps, <= 20 spheres.
        parts = sorted({PART_NAMES.index(p) for pair in PENETRATION_PAIRS for p in pair})
        counts = []
        for i in parts:
            r0, r1 = float(self.part_radii[i, 0].min()), float(self.part_radii[i, 1].min())
            counts.append(int(min(_MAX_SPHERES, max(2, math.ceil(float(self.part_lengths[i]) / min(r0, r1)) + 1))))
        # Pad every chain to the longest by repeating its last sphere (a duplicate
        # sphere changes no answer) so that all pairs are tested in one pass.
        k = max(counts)
        chain_t = np.array([np.pad(np.linspace(0.0, 1.0, c), (0, k - c), mode="edge") for c in counts])
        pair_a = np.array([parts.index(PART_NAMES.index(a)) for a, _ in PENETRATION_PAIRS])
        pair_b = np.array([parts.index(PART_NAMES.index(b)) for _, b in PENETRATION_PAIRS])
        self.tables = KinematicTables(
            slot_dof=slot_dof,
            slot_sign=slot_sign,
            offsets=joint_offsets(self.part_lengths, self.hip_width, self.hip_drop, self.hip_forward,
                                  self.shoulder_width, self.shoulder_drop, self.shoulder_forward),
            parent=parent,
            trans_dof=np.array(layout.indices(("root_tx", "root_ty", "root_tz"))),
            part_joint=np.array([_J[_PART_JOINT[p][0]] for p in PART_NAMES]),
            part_frame=np.array([_PART_JOINT[p][1] for p in PART_NAMES]),
            part_length=self.part_lengths,
            chain_parts=np.array(parts),
            chain_t=chain_t,
            pair_a=pair_a,
            pair_b=pair_b,
            pair_reach2=pair_reach2(self.part_lengths, self.part_radii, np.array(parts), chain_t, pair_a, pair_b),
        )
        self.sphere_counts = {PART_NAMES[i]: c for i, c in zip(parts, counts)}
        self._derive_working_arrays()

    def _derive_working_arrays(self) -> None:
        """The vectorised forms of :attr:`tables` that :meth:`forward` uses (nothing else is read)."""
        tables = self.tables
        n_j = tables.parent.shape[0]
        # Pose -> Euler slots (axis-major: z, x, y, then joint) as one signed selection
        # matrix; a slot whose DOF the layout lacks stays 0 (identity rotation).
        select = np.zeros((self.n_dof, 3 * n_j))
        for j in range(n_j):
            for k in range(3):
                if tables.slot_dof[j, k] >= 0:
                    select[tables.slot_dof[j, k], k * n_j + j] = tables.slot_sign[j, k]
        self._select = select
        trans = tuple(int(v) for v in tables.trans_dof)
        self._trans = slice(trans[0], trans[0] + 3) if trans == tuple(range(trans[0], trans[0] + 3)) else list(trans)
        self._local_template = np.zeros((n_j, 4, 4))
        self._local_template[:, :3, 3] = tables.offsets
        self._local_template[:, 3, 3] = 1.0
        # Breadth-first levels: (slice of joints, their parents' indices).
        depth = [0] * n_j
        for j in range(1, n_j):
            depth[j] = depth[int(tables.parent[j])] + 1
        self._levels = []
        for d in range(1, max(depth) + 1):
            members = [j for j in range(n_j) if depth[j] == d]
            assert members == list(range(members[0], members[-1] + 1)), "joints must be breadth-first"
            self._levels.append((slice(members[0], members[-1] + 1), tables.parent[members]))
        self._head_index = PART_NAMES.index("head")
        self._marker_source = np.array(
            [n_j if _MARKER_SOURCE[m] == "head_top" else _J[_MARKER_SOURCE[m]] for m in MARKER_NAMES]
        )

    # -- poses ------------------------------------------------------------

    def _as_poses(self, poses) -> np.ndarray:
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim == 1:
            poses = poses[None]
        if poses.ndim != 2 or poses.shape[1] != self.n_dof:
            raise ValueError(f"poses must be (n, {self.n_dof}) for layout {self.layout.name}, got {poses.shape}")
        return poses

    @property
    def dof_names(self) -> tuple[str, ...]:
        """The layout's DOF names."""
        return self.layout.dof_names

    @property
    def lower(self) -> np.ndarray:
        """(n_dof,) lower joint limits (rad, m)."""
        return self.layout.lower

    @property
    def upper(self) -> np.ndarray:
        """(n_dof,) upper joint limits (rad, m)."""
        return self.layout.upper

    @property
    def leg_length(self) -> np.ndarray:
        """(2,) left, right: hip joint centre to ankle joint centre at the zero pose, m."""
        lengths = self.part_lengths
        thigh, calf = PART_NAMES.index("l_thigh"), PART_NAMES.index("l_calf")
        rthigh, rcalf = PART_NAMES.index("r_thigh"), PART_NAMES.index("r_calf")
        return np.array([lengths[thigh] + lengths[calf], lengths[rthigh] + lengths[rcalf]])

    def neutral_pose(self, root=(0.0, 0.0, None), yaw: float = 0.0) -> np.ndarray:
        """Standing upright, all joint angles 0 but the yaw, feet on z = 0.

        Parameters
        ----------
        root : (x, y, z), metres
            Pelvis centre; ``z=None`` puts the longer leg's sole on z = 0:
            ``z = hip_drop + thigh + calf + ankle_height``.
        yaw : float
            ``pelvis_z``, rad (0 faces +X).

        Returns
        -------
        np.ndarray, (n_dof,)
        """
        x, y, z = root
        if z is None:
            z = self.hip_drop + float(np.max(self.leg_length + self.ankle_height))
        pose = np.zeros(self.n_dof)
        pose[list(self.layout.indices(("root_tx", "root_ty", "root_tz")))] = (x, y, z)
        pose[self.layout.index("pelvis_z")] = yaw
        return pose

    def clip(self, poses) -> np.ndarray:
        """Clamp poses to the joint limits (§10 constraints). Same shape as the input."""
        return np.clip(np.asarray(poses, dtype=np.float64), self.layout.lower, self.layout.upper)

    def within_limits(self, poses) -> np.ndarray:
        """(n,) bool: every DOF within [lower, upper] (inclusive)."""
        p = self._as_poses(poses)
        return np.all((p >= self.layout.lower) & (p <= self.layout.upper), axis=1)

    def wrap_yaw(self, poses) -> np.ndarray:
        """Poses with ``pelvis_z`` wrapped into [-pi, pi) (between frames; see limits). Same shape."""
        out = np.array(poses, dtype=np.float64)
        k = self.layout.index("pelvis_z")
        out[..., k] = (out[..., k] + np.pi) % (2 * np.pi) - np.pi
        return out

    def random_poses(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, n_dof) poses uniform within the joint limits (benchmarks, tests)."""
        return rng.uniform(self.layout.lower, self.layout.upper, size=(n, self.n_dof))

    # -- forward kinematics -----------------------------------------------

    def forward(self, poses) -> Kinematics:
        """Forward kinematics of many poses in one vectorised pass (§1, A10).

        Parameters
        ----------
        poses : np.ndarray, (n, n_dof) or (n_dof,)
            Poses in ``self.layout`` (rad, m).

        Returns
        -------
        Kinematics
            Arrays with leading dimension n (1 for a single pose).
        """
        p = self._as_poses(poses)
        n = p.shape[0]
        n_j = len(_JOINTS)
        # Signed Euler angles, axis-major (z, x, y) x joint; 0 where the layout lacks a DOF.
        angles = (p @ self._select).reshape(n, 3, n_j)
        c, s = np.cos(angles), np.sin(angles)
        cz, cx, cy = c[:, 0], c[:, 1], c[:, 2]
        sz, sx, sy = s[:, 0], s[:, 1], s[:, 2]
        sxsy, sxcy = sx * sy, sx * cy
        # Homogeneous local transforms [[Rz(z) Rx(x) Ry(y), offset], [0, 1]] (ZXY written
        # out: cheaper than three elementary matrices and two products), then globals.
        g = np.repeat(self._local_template[None], n, axis=0)
        g[:, :, 0, 0] = cz * cy - sz * sxsy
        g[:, :, 0, 1] = -sz * cx
        g[:, :, 0, 2] = cz * sy + sz * sxcy
        g[:, :, 1, 0] = sz * cy + cz * sxsy
        g[:, :, 1, 1] = cz * cx
        g[:, :, 1, 2] = sz * sy - cz * sxcy
        g[:, :, 2, 0] = -cx * sy
        g[:, :, 2, 1] = sx
        g[:, :, 2, 2] = cx * cy
        g[:, 0, :3, 3] = p[:, self._trans]
        for members, parents in self._levels:
            g[:, members] = g[:, parents] @ g[:, members]

        gp = g[:, self.tables.part_joint]
        rotation = gp[:, :, :3, :3] @ self.tables.part_frame
        start = np.ascontiguousarray(gp[:, :, :3, 3])
        end = start + rotation[:, :, :, 2] * self.tables.part_length[:, None]
        joints = np.ascontiguousarray(g[:, :, :3, 3])
        points = np.concatenate([joints, end[:, self._head_index, None]], axis=1)
        return Kinematics(
            part_start=start,
            part_end=end,
            part_rotation=rotation,
            markers=points[:, self._marker_source],
            joint_positions=joints,
            joint_rotations=np.ascontiguousarray(g[:, :, :3, :3]),
        )

    def markers(self, poses) -> np.ndarray:
        """(n, 15, 3) virtual markers (``MARKER_NAMES`` order, world metres)."""
        return self.forward(poses).markers

    def penetrates(self, poses=None, kinematics: Kinematics | None = None) -> np.ndarray:
        """(n,) bool: some checked part pair inter-penetrates (§1 [PB] Valid()).

        Parts are chains of <= 20 spheres inscribed in their cones (radius: the
        smaller section semi-axis, interpolated along the axis); a pose is
        rejected when any two spheres of L forearm-torso, R forearm-torso, L
        calf-R calf or L thigh-R thigh overlap (``PENETRATION_PAIRS``; thighs
        added to [PB]'s three). Pass ``kinematics`` (from :meth:`forward`) to
        skip recomputing the forward kinematics.
        """
        kin = kinematics if kinematics is not None else self.forward(poses)
        # Coordinate-first layout: three (n, pairs, k, k) differences are much
        # cheaper than a reduction over a trailing axis of length 3.
        t = self.tables
        start = kin.part_start[:, t.chain_parts].transpose(2, 0, 1)[..., None]  # (3, n, parts, 1)
        end = kin.part_end[:, t.chain_parts].transpose(2, 0, 1)[..., None]
        centres = start + t.chain_t * (end - start)  # (3, n, parts, k)
        d = centres[:, :, t.pair_a, :, None] - centres[:, :, t.pair_b, None, :]  # (3, n, pairs, k, k)
        return (d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < t.pair_reach2).any(axis=(1, 2, 3))
