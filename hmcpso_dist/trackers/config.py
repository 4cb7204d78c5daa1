"""Tracker settings: one frozen dataclass, shared by every algorithm and both runtimes.

The values are docs/method.md's (the paper's where it gives them, the PROPOSAL
resolutions where it does not). Everything that changes a pose is here, so that
``run.json`` records it and a distributed run can send it to its workers.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from hmcpso_dist.imaging.map_scales import DEFAULT_MAP_SCALE, MAP_SCALES
from hmcpso_dist.imaging.person_masks import DEFAULT_SILHOUETTES, SILHOUETTE_SOURCES
from hmcpso_dist.likelihood.keypoint_term import DEFAULT_EVIDENCE, DEFAULT_KEYPOINT_WEIGHT, EVIDENCE_MODES

ALGORITHMS = ("hmcpso", "pso", "mcpso", "hpso", "apf", "pf")
#: The algorithms that run as PSO stages, so in either runtime (the distributed master
#: runs only these; APF and PF run in one process, docs/method.md §13).
PSO_FAMILY = ("hmcpso", "mcpso", "pso", "hpso")


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of a tracking run.

    Attributes
    ----------
    algorithm : str
        One of :data:`ALGORITHMS`.
    seed : int
        Root of every random stream (``SeedSequence([seed, frame, stage, swarm])``; docs/method.md,
        "Random streams").
    particles : int
        Particles in all swarms together (20 in [P]); for H-MCPSO and MCPSO
        each sub-swarm gets ``particles // (subswarms + 1)`` and the master the rest.
    subswarms : int
        Sub-swarms (3 in [P]).
    iterations : int
        Iterations per hierarchy stage, the initial evaluation included (30, A6).
    fitness : str
        ``"bis_e"`` (bidirectional silhouette + edge, default) or ``"s_e"``.
    evidence : str
        One of :data:`~hmcpso_dist.likelihood.keypoint_term.EVIDENCE_MODES`:
        ``"silhouettes"`` (default: the paper's likelihood alone), ``"all"``
        (``fitness`` + the 2D keypoint term), ``"keypoints"`` (the keypoint term
        with ``fitness`` at a tenth of its weight), ``"auto"`` ("all" on a frame
        with keypoints, else "silhouettes"); docs/method.md §5b.
    keypoint_weight : float
        ``w``, the keypoint term's weight (docs/method.md §5b: how it was chosen).
    silhouettes : str
        One of :data:`~hmcpso_dist.imaging.person_masks.SILHOUETTE_SOURCES`: where
        each view's silhouette comes from. ``"subtracted"`` (default: background
        subtraction, docs/method.md §3), ``"learned"`` (the capture's person mask,
        ``masks/camXX/``, where the frame has one), ``"joined"`` (the mask plus the
        subtraction's pixels in a band around it); without a mask for a view, the
        subtraction.
    map_scale : str
        One of :data:`~hmcpso_dist.imaging.map_scales.MAP_SCALES`: the working
        resolution of the background subtraction, ``"sensor"`` (default: the long
        side at most 1000 px) or ``"subject"`` (reduced further while the capture
        volume stays 250 px tall in the view; docs/method.md §3).
    sigma_translation, sigma_angle : float
        Spread of the swarms around the previous frame's best (§10: 10 mm, 0.01 rad).
    sigma_root_translation : float
        Wider spread of the root translation in stage 1 (§10: about 30 mm for jogging).
    window_translation, window_angle : float
        Half-width of the per-frame search window around the previous best
        (m, rad), intersected with the joint limits. Not in [P]: with
        ``omega_max = 2`` and ``vmax`` at half the joint range, particles would
        otherwise fly across the whole range; the window bounds the flight to
        what a body can do in one frame (about 7 m/s and 18 rad/s at 60 Hz)
        and also sets ``vmax``. 0.3 rad is as accurate as narrower windows and
        keeps room for faster motion (docs/method.md, "Seed sweeps behind the settings").
    init_yaws : int
        Heading hypotheses scanned on the first frame (automatic initialisation,
        :func:`~hmcpso_dist.trackers.initialisation.initialisation`), each a root-only stage.
    init_keep : int
        Best headings of that scan kept as hypotheses.
    init_mirror : bool
        Also try each kept heading turned by pi (not in [P]; see below).
    init_passes : int
        Wide hierarchical passes: the first for every hypothesis, with every
        limb stage run from each limb template (``initialisation.INIT_*_TEMPLATES``),
        the others for the ``init_survivors`` best.
    init_survivors : int
        Hypotheses kept for the second and later wide passes.
    init_sigma_translation, init_sigma_angle : float
        Spread of the scan and the wide passes (§10 PROPOSAL: root +-300 mm, limbs +-0.5 rad).
    init_window_translation, init_window_angle : float
        Search half-width of the scan and the wide passes.
    init_template_sigma : float
        Spread of the limb DOFs around a limb template (rad).
    init_secondary_sigma, init_secondary_window : float
        Spread and half-width of the axial twists, clavicles and wrists
        (``initialisation.INIT_SECONDARY_DOFS``) during the wide passes (rad).
    init_refine_passes : int
        Narrow passes on the best hypothesis, every DOF free.
    init_refine_sigma_translation, init_refine_sigma_angle, init_refine_window_translation, init_refine_window_angle : float
        Their spread and half-width.

    The mirrors, limb templates, held twists and restarts depart from the
    initialisation first proposed (docs/method.md §11) because without them it
    failed on many synthetic captures; the sweeps over capture and tracker
    seeds that decided each are in docs/method.md, "Seed sweeps behind the settings".

    Budget: at most :func:`~hmcpso_dist.trackers.initialisation.initialisation_budget`
    (110 400 evaluations at these values, about 31 regular frames), recorded as
    the first frame's extra evaluations.
    init_restarts : int
        Independent rounds of the initialisation; the lowest cost wins.
    lost_factor, lost_min_cost : float
        A frame whose best cost exceeds ``lost_factor`` times the median of the
        recent costs (and ``lost_min_cost``) counts as lost and is searched again
        with the initialisation schedule around the current root. 1.5 lies above
        every normally tracked frame's ratio and below that of a wrong pose
        (docs/method.md, "Seed sweeps behind the settings").
    lost_history : int
        Frames in that median.
    apf_particles, apf_layers, apf_alpha : int, int, float
        APF (§11): 600 particles, 6 layers, survival rate 0.5.
    apf_sigma_translation, apf_sigma_angle : float
        APF diffusion sigma0 (§11 PROPOSAL: 50 mm, 0.1 rad).
    pf_particles : int
        Plain particle filter particles (3600 / 1 layer).
    """

    algorithm: str = "hmcpso"
    seed: int = 0
    particles: int = 20
    subswarms: int = 3
    iterations: int = 30
    fitness: str = "bis_e"
    evidence: str = DEFAULT_EVIDENCE
    keypoint_weight: float = DEFAULT_KEYPOINT_WEIGHT
    silhouettes: str = DEFAULT_SILHOUETTES
    map_scale: str = DEFAULT_MAP_SCALE
    sigma_translation: float = 0.010
    sigma_angle: float = 0.010
    sigma_root_translation: float = 0.030
    window_translation: float = 0.12
    window_angle: float = 0.3
    init_yaws: int = 8
    init_keep: int = 2
    init_mirror: bool = True
    init_passes: int = 2
    init_survivors: int = 2
    init_restarts: int = 2
    init_sigma_translation: float = 0.03
    init_sigma_angle: float = 0.25
    init_window_translation: float = 0.10
    init_window_angle: float = 1.2
    init_template_sigma: float = 0.5
    init_secondary_sigma: float = 0.03
    init_secondary_window: float = 0.1
    init_refine_passes: int = 1
    init_refine_sigma_translation: float = 0.03
    init_refine_sigma_angle: float = 0.10
    init_refine_window_translation: float = 0.20
    init_refine_window_angle: float = 0.6
    lost_factor: float = 1.5
    lost_min_cost: float = 0.35
    lost_history: int = 15
    apf_particles: int = 600
    apf_layers: int = 6
    apf_alpha: float = 0.5
    apf_sigma_translation: float = 0.05
    apf_sigma_angle: float = 0.10
    pf_particles: int = 3600
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algorithm!r}; choose one of {', '.join(ALGORITHMS)}")
        if self.fitness not in ("bis_e", "s_e"):
            raise ValueError(f"unknown fitness {self.fitness!r}; choose bis_e or s_e")
        if self.evidence not in EVIDENCE_MODES:
            raise ValueError(f"unknown evidence {self.evidence!r}; choose one of {', '.join(EVIDENCE_MODES)}")
        if self.silhouettes not in SILHOUETTE_SOURCES:
            raise ValueError(f"unknown silhouettes {self.silhouettes!r}; choose one of {', '.join(SILHOUETTE_SOURCES)}")
        if self.map_scale not in MAP_SCALES:
            raise ValueError(f"unknown map scale {self.map_scale!r}; choose one of {', '.join(MAP_SCALES)}")
        if not self.keypoint_weight >= 0.0:
            raise ValueError("keypoint_weight must be >= 0")
        if self.subswarms < 1 or self.particles < self.subswarms + 1 or self.iterations < 2:
            raise ValueError("need subswarms >= 1, particles >= subswarms + 1 and iterations >= 2")
        if self.seed < 0:
            raise ValueError("seed must be >= 0")
        if min(self.init_yaws, self.init_keep, self.init_survivors, self.init_restarts) < 1 \
                or min(self.init_passes, self.init_refine_passes) < 0:
            raise ValueError("need init_yaws, init_keep, init_survivors, init_restarts >= 1 "
                             "and init_passes, init_refine_passes >= 0")

    @property
    def subswarm_particles(self) -> int:
        """Particles of each sub-swarm (5 in [P])."""
        return self.particles // (self.subswarms + 1)

    @property
    def master_particles(self) -> int:
        """Particles of the master swarm: the rest (5 in [P])."""
        return self.particles - self.subswarms * self.subswarm_particles

    @property
    def stage_subswarms(self) -> int:
        """Sub-swarms a stage of this algorithm runs: ``subswarms`` for H-MCPSO and MCPSO, one for
        PSO and HPSO (and the particle filters, which run no stage)."""
        return self.subswarms if self.algorithm in ("hmcpso", "mcpso") else 1

    @property
    def evaluations_per_frame(self) -> int:
        """The regular per-frame budget: 6 stages x particles x iterations (3600 in [P])."""
        return 6 * self.particles * self.iterations

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> TrackerConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown tracker settings: {', '.join(sorted(unknown))}")
        return cls(**data)

    def replace(self, **changes) -> TrackerConfig:
        return dataclasses.replace(self, **changes)
