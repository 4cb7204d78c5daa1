"""The maps' wire form (hmcpso_dist/wire/map_codec.py): byte-identical round trips, and every bad encoding refused."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from hmcpso_dist.imaging.maps import FrameMaps
from hmcpso_dist.wire.map_codec import (
    MAP_CODECS,
    MAX_MAP_SIDE,
    decode_frame_maps,
    encode_frame_maps,
    nonzero_box,
    wire_nbytes,
    with_keypoints_encoded,
)


def _maps(views, k: int = 8) -> FrameMaps:
    """A FrameMaps of the given (silhouette, edge) pairs, with a made-up foreground subsample."""
    n = len(views)
    rng = np.random.default_rng(7)
    return FrameMaps(
        frame=3, camera_names=tuple(f"cam{c:02d}" for c in range(n)),
        silhouettes=tuple(s for s, _ in views), edges=tuple(e for _, e in views),
        fg_points=rng.integers(0, 50, size=(n, k, 2)).astype(np.int32),
        fg_counts=np.full(n, k, dtype=np.int32), fg_pixels=np.arange(n, dtype=np.int64) + 100, build_ms=12.5)


def _person_like(h: int, w: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A binary blob and a blurred, many-levelled edge band around it, zero elsewhere."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[:h, :w]
    cy, cx = rng.uniform(0.3, 0.7) * h, rng.uniform(0.3, 0.7) * w
    r = ((rows - cy) / (0.3 * h)) ** 2 + ((cols - cx) / (0.1 * w)) ** 2
    silhouette = np.where(r < 1, 255, 0).astype(np.uint8)
    edge = np.clip(255 * np.exp(-((r - 1) * 8) ** 2) * rng.uniform(0.5, 1, size=(h, w)), 0, 255).astype(np.uint8)
    edge[r > 1.5] = 0
    return silhouette, edge


def _assert_same(a: FrameMaps, b: FrameMaps) -> None:
    da, aa = a.to_buffers()
    db, ab = b.to_buffers()
    assert da == db
    assert list(aa) == list(ab)
    for name in aa:
        assert aa[name].dtype == ab[name].dtype and aa[name].tobytes() == ab[name].tobytes(), name


@pytest.mark.parametrize("codec", MAP_CODECS)
def test_keypoints_added_to_an_encoding_give_the_encoding_of_the_maps_with_them(codec):
    """The maps child encodes maps without keypoints; the master adds the frame's: the very message
    the maps with keypoints encode to, without packing the views again."""
    import dataclasses

    maps = _maps([_person_like(120, 90, seed) for seed in range(3)])
    keypoints = np.random.default_rng(3).uniform(0, 90, size=(3, 23, 3))
    keypoints[..., 2] /= 90  # confidences in [0, 1]
    with_them = dataclasses.replace(maps, keypoints=keypoints)
    description, arrays = with_keypoints_encoded(*encode_frame_maps(maps, codec), with_them.keypoints)
    expected_description, expected_arrays = encode_frame_maps(with_them, codec)
    assert description == expected_description and list(arrays) == list(expected_arrays)
    for name in arrays:
        assert arrays[name].dtype == expected_arrays[name].dtype
        assert arrays[name].tobytes() == expected_arrays[name].tobytes(), name
    with pytest.raises(ValueError, match="already carries keypoints"):
        with_keypoints_encoded(description, arrays, with_them.keypoints)


@pytest.mark.parametrize("codec", MAP_CODECS)
def test_round_trip_is_byte_identical_and_smaller(codec):
    maps = _maps([_person_like(120, 90, seed) for seed in range(3)])
    description, arrays = encode_frame_maps(maps, codec)
    decoded = decode_frame_maps(description, arrays, image_sizes=[(120, 90)] * 3)
    _assert_same(maps, decoded)
    assert wire_nbytes(arrays) < maps.nbytes / 2


def test_empty_full_and_one_pixel_views_survive():
    empty = np.zeros((40, 30), np.uint8)
    full = np.full((40, 30), 255, np.uint8)
    one = empty.copy()
    one[39, 29] = 7
    wrap = np.tile(np.array([[0], [255], [1], [254]], np.uint8), (10, 30))  # row differences wrap modulo 256
    maps = _maps([(empty, one), (full, wrap), (one, empty)])
    for codec in MAP_CODECS:
        _assert_same(maps, decode_frame_maps(*encode_frame_maps(maps, codec)))
    assert nonzero_box(empty) == (0, 0, 0, 0)
    assert nonzero_box(one) == (39, 29, 1, 1)


def test_real_render_maps_round_trip(tiny_frame_maps):
    description, arrays = encode_frame_maps(tiny_frame_maps)
    _assert_same(tiny_frame_maps, decode_frame_maps(description, arrays))
    assert wire_nbytes(arrays) < tiny_frame_maps.nbytes / 5


@pytest.fixture(scope="module")
def tiny_frame_maps(tiny_capture):
    from hmcpso_dist.body.model import BodyModel
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.trackers.loop import FrameSource

    with Capture.open(tiny_capture) as capture:
        return FrameSource(capture, BodyModel(), "bis_e").build(0)


def _encoded():
    maps = _maps([_person_like(60, 50, 1), _person_like(60, 50, 2)])
    description, arrays = encode_frame_maps(maps)
    return description, dict(arrays)


def _spec(description, name):
    return next(s for s in description["arrays"] if s["name"] == name)


def _bomb(description, arrays):
    arrays["edge_0"] = np.frombuffer(zlib.compress(bytes(5_000_000)), np.uint8)


def _truncated(description, arrays):
    arrays["edge_0"] = arrays["edge_0"][:-5]


def _trailing(description, arrays):
    arrays["edge_0"] = np.concatenate([arrays["edge_0"], np.zeros(4, np.uint8)])


def _garbage(description, arrays):
    arrays["silhouette_1"] = np.full(30, 7, np.uint8)


def _box_outside(description, arrays):
    _spec(description, "edge_1")["box"] = [50, 0, 20, 10]


def _box_not_ints(description, arrays):
    _spec(description, "edge_1")["box"] = [0, 0, "9", 1]


def _huge_shape(description, arrays):
    _spec(description, "edge_1")["shape"] = [MAX_MAP_SIDE + 1, 50]


def _wrong_dtype(description, arrays):
    arrays["edge_0"] = arrays["edge_0"].view(np.int8)


def _missing(description, arrays):
    del arrays["silhouette_0"]


def _unknown_codec(description, arrays):
    description["wire"] = "lz77-by-hand"


def _wrong_camera_size(description, arrays):
    for spec in description["arrays"]:
        if spec["name"].endswith("_1"):
            spec["shape"] = [61, 50]


@pytest.mark.parametrize("damage, words", [
    (_bomb, "more than its"), (_truncated, "cut short"), (_trailing, "more than its"),
    (_garbage, "does not inflate"), (_box_outside, "outside"), (_box_not_ints, "four non-negative"),
    (_huge_shape, "two sides"), (_wrong_dtype, "expected uint8"), (_missing, "missing"),
    (_unknown_codec, "wire codec"), (_wrong_camera_size, "its camera is"),
])
def test_bad_encodings_are_one_line_errors(damage, words):
    description, arrays = _encoded()
    damage(description, arrays)
    with pytest.raises(ValueError, match=words) as raised:
        decode_frame_maps(description, arrays, image_sizes=[(60, 50), (60, 50)])
    assert "\n" not in str(raised.value)
