"""Learned backgrounds are learned once per open capture (hmcpso_dist/imaging/capture_backgrounds.py)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from hmcpso_dist.capture.reader import Capture
from hmcpso_dist.imaging.capture_backgrounds import adopt_backgrounds, forget_backgrounds, known_backgrounds
from hmcpso_dist.imaging.maps import MapBuilder, MapParams


@pytest.fixture(scope="module")
def plateless(synthetic_capture, tmp_path_factory):
    """A small capture without background plates: its backgrounds must be learned."""
    path = synthetic_capture.tiny(copy_to=tmp_path_factory.mktemp("plateless") / "capture")
    shutil.rmtree(path / "background")
    return path


def _same_bytes(a, b) -> bool:
    return all(np.asarray(getattr(x, k)).tobytes() == np.asarray(getattr(y, k)).tobytes()
               for x, y in zip(a, b) for k in ("means", "weights", "thresholds"))


def test_a_second_builder_of_the_open_capture_gets_the_models_learned_by_the_first(plateless):
    with Capture.open(plateless) as capture:
        assert capture.background is None
        first = MapBuilder.from_capture(capture).backgrounds
        again = MapBuilder.from_capture(capture).backgrounds
        assert all(a is b for a, b in zip(first, again))
        fewer = MapBuilder.from_capture(capture, params=MapParams(n_learn=2)).backgrounds
        assert not any(a is b for a, b in zip(first, fewer))  # other samples: learned anew
    with Capture.open(plateless) as reopened:  # another open capture learns again, to the same bytes
        fresh = MapBuilder.from_capture(reopened).backgrounds
        assert not any(a is b for a, b in zip(first, fresh)) and _same_bytes(first, fresh)


def test_what_one_process_learned_is_adopted_by_another_capture_object(plateless):
    with Capture.open(plateless) as capture, Capture.open(plateless) as other:
        learned = MapBuilder.from_capture(capture).backgrounds
        assert known_backgrounds(other) == {}
        adopt_backgrounds(other, known_backgrounds(capture))
        assert all(a is b for a, b in zip(learned, MapBuilder.from_capture(other).backgrounds))


def test_forgotten_backgrounds_are_learned_again(plateless):
    with Capture.open(plateless) as capture:
        learned = MapBuilder.from_capture(capture).backgrounds
        forget_backgrounds(capture)
        assert known_backgrounds(capture) == {}
        again = MapBuilder.from_capture(capture).backgrounds
        assert not any(a is b for a, b in zip(learned, again)) and _same_bytes(learned, again)
