"""The likelihood of many poses against one frame's image maps (docs/method.md §5); lower is better.

:class:`Fitness` is the callable the trackers and workers hand to the swarms
(``fitness(poses (n, n_dof)) -> costs (n,)``). Two kinds:

``"s_e"``
    eq 9: ``f = f_e + f_s``, the edge term (eq 10) on samples along the two
    long sides of every projected part and the one-sided silhouette term (eq 13)
    on a grid of samples inside it; errors pooled over parts and cameras.
``"bis_e"`` (default)
    ``f = f_e + f_bs``: the bidirectional silhouette (§5 PROPOSAL) replaces f_s;
    per view, half the model's interior samples that miss the observed
    silhouette and half the observed foreground samples that no part covers,
    averaged over the views.

Both are in [0, 2]. With 2D keypoints (``evidence`` "all", "keypoints" or "auto"
on a frame that has them) the keypoint term of :mod:`hmcpso_dist.likelihood.keypoint_term`
joins the cost: ``f = f_bse + w f_k`` ("all") or ``0.1 f_bse + w f_k`` ("keypoints");
"silhouettes" (default) is the cost above, computed as it always was. A pose that cannot be scored -- non-finite, inter-penetrating
(§1), or with no sample inside any image -- costs :data:`WORST_COST` (4.0), a
finite number above every valid cost, so no NaN or inf ever reaches a swarm;
it still counts as an evaluation (§10).

The outline geometry and the sample plan are documented in
:mod:`hmcpso_dist.likelihood.sampling`, the maths in
:mod:`hmcpso_dist.likelihood.reference` (pure numpy). The default backend is
the compiled kernel :mod:`hmcpso_dist.likelihood.kernel` (numba), proven equal
to the reference by the tests; it is used when numba imports, and reads the body's public
:class:`~hmcpso_dist.body.kinematic_tables.KinematicTables`; else the numpy reference runs,
with the same results.
"""

from __future__ import annotations

import logging
import threading
import weakref

import numpy as np

from hmcpso_dist.likelihood import keypoint_term, reference
from hmcpso_dist.likelihood.inputs import FG_SAMPLES, BodyTables, FitnessMaps, camera_centres, camera_constants
from hmcpso_dist.likelihood.reference import KINDS, N_TERMS, WORST_COST
from hmcpso_dist.likelihood.sampling import COVER_TOL_PX, MIN_DEPTH_M, PARALLEL_TOL, SamplePlan

__all__ = ["BACKENDS", "Fitness", "numba_available"]

log = logging.getLogger(__name__)

#: ``backend=`` values: "auto" (numba when it works, else numpy), "numba", "numpy".
BACKENDS = ("auto", "numba", "numpy")

_KERNEL = None  # the imported kernel module, or False when numba is unusable
_COUNT_LOCK = threading.Lock()  # guards Fitness.evaluations where threads share a fitness (Fitness.count)


def _kernel():
    """The compiled kernel module, or None when numba cannot be imported."""
    global _KERNEL
    if _KERNEL is None:
        try:
            from hmcpso_dist.likelihood import kernel
        except Exception as exc:  # numba absent or broken (ImportError, or its own version checks)
            log.info("numba unavailable (%s): fitness uses the numpy reference", exc)
            _KERNEL = False
        else:
            _KERNEL = kernel
    return _KERNEL or None


def numba_available() -> bool:
    """True when the compiled fitness kernel can be used."""
    return _kernel() is not None


def _kernel_tables(model) -> BodyTables | None:
    """The model's public kinematic tables when the compiled kernel can run them, else None.

    The kernel reads ``model.tables`` (:class:`~hmcpso_dist.body.kinematic_tables.KinematicTables`),
    the same arrays ``BodyModel.forward`` computes from; that the two agree is a
    test (tests/likelihood/test_fitness.py), not a run-time check.
    """
    if _kernel() is None:
        return None
    tables = getattr(model, "tables", None)
    if not isinstance(tables, BodyTables):
        log.warning("%r has no kinematic tables: fitness uses numpy (slower, same results)", model)
        return None
    return tables


_PLANS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # model -> {density: SamplePlan}


def _plan(model, density: float) -> SamplePlan:
    """The model's sample plan at ``density``, built once (a Fitness is made per frame)."""
    try:
        plans = _PLANS.setdefault(model, {})
    except TypeError:  # not weak-referenceable
        return SamplePlan.for_model(model, density)
    if density not in plans:
        plans[density] = SamplePlan.for_model(model, density)
    return plans[density]


class Fitness:
    """Cost of poses against one frame's maps (§5); lower is better.

    Parameters
    ----------
    model : BodyModel
        The subject's body (parts, radii, forward kinematics, penetration test).
    cameras : sequence of Camera, length n_cams
        Calibrated cameras, in the order of the maps.
    maps : FitnessMaps or FrameMaps
        The frame's silhouette and edge maps (a ``FrameMaps`` is converted once).
    kind : {"bis_e", "s_e"}
        Bidirectional silhouette + edge (default) or one-sided silhouette + edge (eq 9).
    density : float
        Sample density (1: [PB]'s 5 px edge / 10 px grid spacing at HumanEva scale;
        see :class:`~hmcpso_dist.likelihood.sampling.SamplePlan`).
    backend : {"auto", "numba", "numpy"}
        "auto" uses the compiled kernel when it is usable, else numpy (same results).
    fg_samples : int
        Observed foreground samples per camera for BiS when ``maps`` is a FrameMaps
        that has none of its own.
    evidence : {"silhouettes", "all", "keypoints", "auto"}
        Which evidence scores the poses (:mod:`~hmcpso_dist.likelihood.keypoint_term`);
        the keypoints are ``maps.keypoints`` (a FrameMaps') or the ``keypoints`` of :meth:`set_maps`.
    keypoint_weight : float
        ``w``, the keypoint term's weight.
    keypoints : np.ndarray, (n_cams, K, 3) float64, optional
        The frame's keypoints, when ``maps`` does not carry them.

    Attributes
    ----------
    evaluations : int
        Poses scored so far (invalid ones included, §10).
    evidence : str
        The frame's evidence as scored: "silhouettes", "all" or "keypoints" ("auto" resolved).
    backend : str
        "numba" or "numpy": what actually runs.
    plan : SamplePlan
    maps : FitnessMaps
    """

    def __init__(self, model, cameras, maps, kind: str = "bis_e", density: float = 1.0, backend: str = "auto",
                 fg_samples: int = FG_SAMPLES, evidence: str = keypoint_term.DEFAULT_EVIDENCE,
                 keypoint_weight: float = keypoint_term.DEFAULT_KEYPOINT_WEIGHT, keypoints=None):
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if evidence not in keypoint_term.EVIDENCE_MODES:
            raise ValueError(f"evidence must be one of {keypoint_term.EVIDENCE_MODES}, got {evidence!r}")
        self.model = model
        self.requested_evidence = evidence
        self.keypoint_weight = float(keypoint_weight)
        self._anchors = None
        self.cameras = list(getattr(cameras, "cameras", cameras))
        self.kind = kind
        self.density = float(density)
        self.fg_samples = int(fg_samples)
        self.plan = _plan(model, self.density)
        self.n_dof = int(model.n_dof)
        self.evaluations = 0
        self._radii = np.ascontiguousarray(np.asarray(model.part_radii, dtype=np.float64))
        self._centres = camera_centres(self.cameras)
        self._cams = camera_constants(self.cameras)
        self._tables = None
        if backend != "numpy":
            self._tables = _kernel_tables(model)
            if self._tables is None and backend == "numba":
                raise RuntimeError("the numba fitness kernel is unavailable for this model (see the log)")
        self.backend = "numba" if self._tables is not None else "numpy"
        self.set_maps(maps, keypoints)

    def set_maps(self, maps, keypoints=None) -> None:
        """Score against another frame's maps (same cameras); keeps the sample plan and compiled tables.

        ``keypoints`` (n_cams, K, 3): the frame's, when ``maps`` (a FrameMaps) does not carry them.
        """
        if keypoints is None:
            keypoints = getattr(maps, "keypoints", None)
        if not isinstance(maps, FitnessMaps):
            maps = FitnessMaps.from_frame_maps(maps, fg_samples=self.fg_samples)
        maps.check_cameras(self.cameras)
        self.maps = maps
        self._set_keypoints(keypoints)
        if self._tables is not None:
            # The kernel's arguments but the poses and outputs, packed once per frame;
            # the coverage pass wants the u and v columns contiguous (it vectorises).
            plan = self.plan
            self._args = (
                *self._tables.args(), self._radii, self._cams, self._centres, maps.sizes, maps.pixel_offsets,
                maps.silhouette, maps.edge, np.ascontiguousarray(maps.fg_points[:, 0]),
                np.ascontiguousarray(maps.fg_points[:, 1]), maps.fg_offsets, plan.edge_offsets, plan.edge_t,
                plan.grid_offsets, plan.grid_u, plan.grid_u_offsets, plan.grid_v, plan.grid_v_offsets,
                self.kind == "bis_e", WORST_COST, MIN_DEPTH_M, PARALLEL_TOL, COVER_TOL_PX,
                *self._kp_args,
            )

    def _set_keypoints(self, keypoints) -> None:
        """Resolve the frame's evidence and pack the keypoint term's arguments."""
        n_cams = len(self.cameras)
        if keypoints is not None:
            keypoints = keypoint_term.check_keypoints(keypoints, n_cams)
        self.evidence, weight, scale = keypoint_term.evidence_weights(self.requested_evidence, keypoints,
                                                                      self.keypoint_weight)
        self.keypoints = keypoints if self.evidence != "silhouettes" else None
        if self._anchors is None:
            self._anchors = keypoint_term.keypoint_anchors(self.model)
        self._kp_obs = keypoint_term.observations(self.keypoints, n_cams)
        self._kp_sigma2 = keypoint_term.keypoint_sigma2(self.maps.sizes)
        self._kp_weight, self._sil_scale = weight, scale
        joint, local = self._anchors
        self._kp_args = (joint, local, keypoint_term.SWAP_INDEX, self._kp_obs, self._kp_sigma2, weight, scale)

    def _as_poses(self, poses) -> np.ndarray:
        p = poses
        if not (type(p) is np.ndarray and p.dtype == np.float64 and p.flags.c_contiguous):
            p = np.ascontiguousarray(p, dtype=np.float64)
        if p.ndim == 1:
            p = p[None]
        if p.ndim != 2 or p.shape[1] != self.n_dof:
            raise ValueError(f"poses must be (n, {self.n_dof}), got {np.shape(poses)}")
        return p

    def evaluate(self, poses) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Costs, terms and validity of many poses (counts them as evaluations).

        Parameters
        ----------
        poses : array_like, (n, n_dof) or (n_dof,)
            Poses in the model's layout (rad, m).

        Returns
        -------
        costs : np.ndarray, (n,) float64
            Finite; :data:`WORST_COST` where the pose cannot be scored.
        terms : np.ndarray, (n, 4) float64
            f_e (eq 10), f_s (eq 13), mean over views of the model-side BiS half,
            mean of the observed-side half; 1.0 where not scored.
        valid : np.ndarray, (n,) bool
            False where the cost is :data:`WORST_COST`.
        """
        p = self._as_poses(poses)
        n = p.shape[0]
        self.count(n)
        if self._tables is None:
            costs, terms, valid = reference.score(self.model, self.cameras, self._centres, self.plan, self.maps, p,
                                                  self.kind)
            if self._kp_weight != 0.0 or self._sil_scale != 1.0:
                f_k = keypoint_term.keypoint_cost(self.model, self.cameras, *self._anchors, self._kp_obs,
                                                  self._kp_sigma2, p[valid])
                costs[valid] = self._sil_scale * costs[valid] + self._kp_weight * f_k
            return costs, terms, valid
        costs = np.empty(n)
        terms = np.empty((n, N_TERMS))
        valid = np.empty(n, dtype=bool)
        _KERNEL.score_batch(p, *self._args, costs, terms, valid)
        return costs, terms, valid

    def evaluate_body(self, poses, tables: BodyTables, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Costs of poses of *another body of the same tree* against these maps (shape calibration).

        The body's kinematic tables and part radii replace the model's; the
        sample plan stays the model's (samples sit at fixed fractions of each
        part, so a plan fits any proportions; docs/body.md). Compiled backend
        only; BiS+E (or S+E) alone, whatever the evidence (the keypoints sit on
        the model's own proportions).

        Parameters
        ----------
        poses : array_like, (n, n_dof)
        tables : BodyTables
            Same tree, joints and chains as the model (only offsets, lengths and reach differ).
        radii : np.ndarray, (n_parts, 2, 2)

        Returns
        -------
        costs : np.ndarray, (n,) float64
        terms : np.ndarray, (n, 4) float64
            As :meth:`evaluate`.
        """
        if self._tables is None:
            raise RuntimeError("evaluate_body needs the compiled kernel (numba)")
        p = self._as_poses(poses)
        n = p.shape[0]
        self.count(n)  # the shape calibration scores its candidates in threads, over one fitness a key frame
        costs = np.empty(n)
        terms = np.empty((n, N_TERMS))
        valid = np.empty(n, dtype=bool)
        n_tables = len(self._tables.args())
        n_kp = len(self._kp_args)
        joint, local = self._anchors
        silhouettes_only = (joint, local, keypoint_term.SWAP_INDEX, self._kp_obs, self._kp_sigma2, 0.0, 1.0)
        _KERNEL.score_batch(p, *tables.args(), np.ascontiguousarray(radii, dtype=np.float64),
                            *self._args[n_tables + 1:-n_kp], *silhouettes_only, costs, terms, valid)
        return costs, terms

    def compiled_arguments(self) -> tuple | None:
        """What ``kernel.score_batch`` takes after the poses and before its outputs, for compiled
        callers (``likelihood.span_kernel``); None on the numpy backend. Count their
        evaluations in :attr:`evaluations` yourself."""
        return self._args if self._tables is not None else None

    def count(self, n: int) -> None:
        """Add ``n`` to :attr:`evaluations`, safe where threads share the fitness (the shape
        calibration's candidates; the master's own swarm beside its re-evaluations)."""
        with _COUNT_LOCK:
            self.evaluations += n

    def __call__(self, poses) -> np.ndarray:
        """(n,) float64 costs of poses (n, n_dof) (or (n_dof,) -> (1,)); lower is better."""
        return self.evaluate(poses)[0]

    def __repr__(self) -> str:
        return (f"Fitness(kind={self.kind!r}, evidence={self.evidence!r}, density={self.density}, backend={self.backend!r}, "
                f"cameras={len(self.cameras)}, evaluations={self.evaluations})")
