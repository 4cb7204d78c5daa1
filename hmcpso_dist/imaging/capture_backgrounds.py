"""A capture's learned backgrounds, learned once per open capture (docs/method.md §2).

Without plates, a capture's backgrounds are learned from ``n_learn`` frames spread
over its footage: on the real 4 x 1088x1920 capture, 400 decoded frames and about
3 s on two cores. The body calibration's follow pass and the track after it read
the same capture with the same settings, so the second would learn the same
models again; and ``hmcpso-master`` calibrates in its own process, then builds
the maps in a child process that would learn them a third time.

So the models are kept per open :class:`~hmcpso_dist.capture.reader.Capture`
(weakly: they go with it), keyed by everything they depend on (each camera's
working factor and risk factor, the sampled frames), and the master hands what it
learned to its maps child (:func:`known_backgrounds`, :func:`adopt_backgrounds`)
and lets them go (:func:`forget_backgrounds`).
The models are frozen, so sharing them changes no map: the maps are those of a
fresh learning, byte for byte.
"""

from __future__ import annotations

import weakref
from collections.abc import Mapping

from hmcpso_dist._util.threads import map_in_threads
from hmcpso_dist.imaging.background import BackgroundModel, downscale
from hmcpso_dist.imaging.learned import learn_background, sample_indices

__all__ = ["adopt_backgrounds", "forget_backgrounds", "known_backgrounds", "learned_backgrounds"]

# capture -> {key: [BackgroundModel per camera]}
_LEARNED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def learned_backgrounds(capture, factors, deltas, n_learn: int, threads: int | None = None) -> list[BackgroundModel]:
    """Each camera's background learned from ``capture``'s frames, or the models learned before.

    Parameters
    ----------
    capture : Capture
    factors : sequence of int, (n_cams,)
        Each camera's working-resolution factor.
    deltas : sequence of float, (n_cams,)
        Each camera's risk factor (eq 11).
    n_learn : int
        Frames sampled over the footage (:func:`~hmcpso_dist.imaging.learned.sample_indices`).
    threads : int or None
        Cameras learned at once (None: one per usable core); the models do not depend on it.

    Returns
    -------
    list of BackgroundModel, (n_cams,)
    """
    indices = sample_indices(capture.n_frames, n_learn)
    key = (tuple(int(f) for f in factors), tuple(float(d) for d in deltas), tuple(int(k) for k in indices))
    known = _LEARNED.setdefault(capture, {})
    if key not in known:
        def learned(c: int) -> BackgroundModel:
            frames = [downscale(capture.image(int(k), c), int(factors[c])) for k in indices]
            return learn_background(frames, float(deltas[c]))

        known[key] = map_in_threads(learned, range(len(capture.cameras)), threads)
    return list(known[key])


def known_backgrounds(capture) -> dict:
    """What :func:`learned_backgrounds` has learned from ``capture`` so far (plain data: it pickles)."""
    return dict(_LEARNED.get(capture, {}))


def adopt_backgrounds(capture, known: Mapping) -> None:
    """Take another process's :func:`known_backgrounds` of the same capture as learned here."""
    _LEARNED.setdefault(capture, {}).update(known)


def forget_backgrounds(capture) -> None:
    """Drop what was learned from ``capture`` (the master, once its maps child has the models: it
    builds no maps itself, and 4 x 1088x1920 views' models are about 40 MB)."""
    _LEARNED.pop(capture, None)
