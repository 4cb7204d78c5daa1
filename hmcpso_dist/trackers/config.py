"""Tracker settings: one frozen dataclass, shared by every algorithm and both runtimes.

The values are ALGORITHM.md's (the paper's where it gives them, the PROPOSAL
resolutions where it does not). Everything that changes a pose is here, so that
``run.json`` records it and a distributed run can send it to its workers.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

ALGORITHMS = ("hmcpso", "pso", "mcpso", "hpso", "apf", "pf")


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of a tracking run.

    Attributes
    ----------
    algorithm : str
        One of :data:`ALGORITHMS`.
    seed : int
        Root of every random stream (``SeedSequence([seed, frame, stage, swarm, iteration])``).
    particles : int
        Particles in all swarms together (20 in [P]); for H-MCPSO and MCPSO
        each sub-swarm gets ``particles // (subswarms + 1)`` and the master the rest.
    subswarms : int
        Sub-swarms (3 in [P]).
    iterations : int
        Iterations per hierarchy stage, the initial evaluation included (30, A6).
    fitness : str
        ``"bis_e"`` (bidirectional silhouette + edge, default) or ``"s_e"``.
    sigma_translation, sigma_angle : float
        Spread of the swarms around the previous frame's best (§10: 10 mm, 0.01 rad).
    sigma_root_translation : float
        Wider spread of the root translation in stage 1 (§10: about 30 mm for jogging).
    window_translation, window_angle : float
        Half-width of the per-frame search window around the previous best
        (m, rad), intersected with the joint limits. Not in [P]: with
        ``omega_max = 2`` and ``vmax`` at half the joint range, particles would
        otherwise fly across the whole range; the window bounds the flight to
        what a body can do in one frame (about 2.5 m/s and 15 rad/s at 60 Hz,
        with margin) and also sets ``vmax``.
    init_yaws : int
        Heading hypotheses tried on the first frame (automatic initialisation).
    init_keep : int
        Best headings refined with full hierarchical passes.
    init_passes : int
        Wide hierarchical passes per kept heading.
    init_sigma_translation, init_sigma_angle : float
        Spread of the initialisation passes (§10 PROPOSAL: root +-300 mm, limbs +-0.5 rad).
    lost_factor, lost_min_cost : float
        A frame whose best cost exceeds ``lost_factor`` times the median of the
        recent costs (and ``lost_min_cost``) counts as lost and is searched again
        with the initialisation schedule around the current root.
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
    sigma_translation: float = 0.010
    sigma_angle: float = 0.010
    sigma_root_translation: float = 0.030
    window_translation: float = 0.12
    window_angle: float = 0.5
    init_yaws: int = 8
    init_keep: int = 2
    init_passes: int = 2
    init_sigma_translation: float = 0.10
    init_sigma_angle: float = 0.25
    init_window_translation: float = 0.40
    init_window_angle: float = 1.2
    lost_factor: float = 2.0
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
        if self.subswarms < 1 or self.particles < self.subswarms + 1 or self.iterations < 2:
            raise ValueError("need subswarms >= 1, particles >= subswarms + 1 and iterations >= 2")
        if self.seed < 0:
            raise ValueError("seed must be >= 0")

    @property
    def subswarm_particles(self) -> int:
        """Particles of each sub-swarm (5 in [P])."""
        return self.particles // (self.subswarms + 1)

    @property
    def master_particles(self) -> int:
        """Particles of the master swarm: the rest (5 in [P])."""
        return self.particles - self.subswarms * self.subswarm_particles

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
