"""The body calibration's budget: what :func:`~hmcpso_dist.bodyfit.shape_fit.fit_shape` and its key frames may spend."""

from __future__ import annotations

from dataclasses import asdict, dataclass

__all__ = ["ShapeFitSettings"]


@dataclass(frozen=True)
class ShapeFitSettings:
    """The calibration's budget (recorded in run.json).

    Attributes
    ----------
    window : int
        Frames the key frames are chosen from (from the first tracked frame).
    follow_stride : int
        Every ``follow_stride``-th frame of the window is tracked by the follow
        pass and may become a key frame; 1 tracks them all.
    key_frames : int
        Frames the shape is fitted on.
    rounds : int
        Shape step + pose step alternations. Two: a second round moved no
        fitted length by more than 7 mm and a third none, on the real capture
        and three synthetic subjects, but tracks after one round were worse on
        3 of 5 seeds of the real capture, so the cut is not made (docs/body.md,
        "Budget").
    particles, iterations : int
        The shape PSO's swarm size and iterations, per region and round.
    inner_particles, inner_iterations : int
        The local pose search run for each candidate shape on each key frame.
    inner_window_translation, inner_window_angle : float
        Its half-width around the key pose, m and rad.
    pose_passes : int
        Regular H-MCPSO searches of each key frame per round.
    prior_weight : float
        Weight of the pull towards the average body, in cost units per
        squared (deviation / parameter range).
    density : float
        Sample density of the shape step's silhouette terms. The interior
        samples are cell centres, so a part can grow by up to half a cell
        before one leaves the silhouette; at the tracker's density 1 the shape
        step then inflates every radius (measured on synthetic subjects: calf
        radius +30 %, hands and feet +12-25 mm), at 3 much less.
    """

    window: int = 40
    follow_stride: int = 1
    key_frames: int = 6
    rounds: int = 2
    particles: int = 8
    iterations: int = 8
    inner_particles: int = 8
    inner_iterations: int = 5
    inner_window_translation: float = 0.04
    inner_window_angle: float = 0.15
    pose_passes: int = 1
    prior_weight: float = 0.05
    density: float = 3.0

    def window_of(self, frames: range) -> range:
        """The calibration window: the first ``window`` frames of ``frames``."""
        return range(frames.start, min(frames.stop, frames.start + self.window * frames.step), frames.step)

    def followed_of(self, frames: range) -> range:
        """The frames the follow pass tracks: every ``follow_stride``-th of the window, from its first."""
        return self.window_of(frames)[:: self.follow_stride]

    def to_dict(self) -> dict:
        return asdict(self)
