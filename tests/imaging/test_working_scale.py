"""Tests of the working resolution chosen from the subject's size, of the subtraction inside the
volume's region, of the way back to full size, and of the cameras built in threads.

The scene (tests/near_subject_support.py): cameras in a ring, a textured background, a
person-sized box painted in, noise, at sizes where the rule reduces the maps.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from near_subject_support import frame_of, ring, textured

from hmcpso_dist.imaging.background import (
    WORK_LONG_SIDE,
    apply_gain,
    background_from_plates,
    downscale,
    gain_field,
)
from hmcpso_dist.imaging.maps import MapBuilder, MapParams
from hmcpso_dist.imaging.shadows import ShadowParams, shadow_mask
from hmcpso_dist.imaging.silhouette import RefineParams, refine_silhouette
from hmcpso_dist.imaging.subtraction import PreparedBackground, subtracted_silhouette
from hmcpso_dist.imaging.volume import CaptureVolume, volume_mask
from hmcpso_dist.imaging.working_scale import (
    factor_of,
    full_silhouette_and_box,
    volume_height_px,
    working_factor,
    working_factors,
)

# --------------------------------------------------------------------------- the rule


def test_the_rule_follows_the_subjects_size_not_the_sensors():
    small = ring((656, 490), 500.0)[0]  # the paper's sensor: the 2.2 m pole 4 m away is 275 px tall
    big = ring((1088, 1920), 1600.0)[0]  # a portrait HD view of the same scene: 880 px
    volume = CaptureVolume((0.0, 0.0, 1.1))
    for camera in (small, big):  # the pole is 2.2 m at the distance of the volume's centre
        _, depth = camera.project(np.array(volume.centre))
        assert volume_height_px(camera, volume) == pytest.approx(2.2 * camera.K[1, 1] / depth, rel=0.05)
    assert working_factors([small, big], volume, volume_px=None) == [1, 2]  # the sensor's rule alone
    assert working_factors([small, big], volume, volume_px=250) == [1, 3]
    assert working_factors([small, big], volume, volume_px=150) == [1, 5]
    assert working_factors([small, big], volume, volume_px=100) == [2, 8]
    # never finer than the sensor's rule, never a view under 64 px on its short side
    assert working_factor((1088, 1920), 100.0, WORK_LONG_SIDE, 250) == 2
    assert working_factor((640, 480), 1e6, WORK_LONG_SIDE, 250) == 7  # 480 // 7 = 68 px
    # a pole behind the camera says nothing of the subject's size: the sensor's rule
    behind = CaptureVolume((20.0, 0.0, 1.1))  # the camera stands at (4, 0) facing -x
    assert volume_height_px(big, behind) == 0.0
    assert working_factors([big], behind, volume_px=250) == [2]
    with pytest.raises(ValueError):
        working_factor((640, 480), 300.0, WORK_LONG_SIDE, 0)


def test_factor_of_a_working_shape():
    assert factor_of((656, 490), (490, 656)) == 1
    assert factor_of((1088, 1920), (480, 272)) == 4
    assert factor_of((1088, 1920), (640, 362)) == 3
    assert factor_of((1088, 1920), (500, 300)) is None
    cameras = ring((1088, 1920), 1600.0)
    with pytest.raises(ValueError, match="no integer reduction"):
        MapBuilder(cameras[:1], [background_from_plates([np.zeros((600, 300, 3), np.uint8)], factor=1)])


def test_downscale_is_the_mean_of_whole_blocks():
    image = np.random.default_rng(0).integers(0, 256, (1090, 1922, 3)).astype(np.uint8)
    for f in (2, 3, 4):
        small = downscale(image, f)
        assert small.shape == (1090 // f, 1922 // f, 3)
        # a region of the working image is the same region of the full one, reduced
        np.testing.assert_array_equal(downscale(image[5 * f:80 * f, 7 * f:90 * f], f), small[5:80, 7:90])
    blocks = image[:1088, :1920].reshape(272, 4, 480, 4, 3).astype(np.float64).mean(axis=(1, 3))
    assert np.abs(downscale(image, 4) - blocks).max() <= 1.0  # two roundings to 8 bits


def test_silhouette_back_to_full_size_is_the_whole_maps_interpolation():
    rng = np.random.default_rng(1)
    for f, full in ((2, (1920, 1088)), (4, (1920, 1088)), (3, (1080, 720))):
        work = np.zeros((full[0] // f, full[1] // f), np.uint8)
        for _ in range(4):  # blobs, one touching the image's border
            x, y = int(rng.integers(0, work.shape[1] - 40)), int(rng.integers(0, work.shape[0] - 60))
            cv2.ellipse(work, (x + 20, y + 30), (18, 28), float(rng.uniform(0, 180)), 0, 360, 255, -1)
        work[-12:, :15] = 255
        whole = cv2.resize(work, (work.shape[1] * f, work.shape[0] * f), interpolation=cv2.INTER_LINEAR)
        expected = np.zeros(full, np.uint8)
        expected[: whole.shape[0], : whole.shape[1]] = np.where(whole >= 128, 255, 0)
        np.testing.assert_array_equal(full_silhouette_and_box(work, f, full)[0], expected)
        back, box = full_silhouette_and_box(work, f, full)
        np.testing.assert_array_equal(back, expected)
        assert box == tuple(cv2.boundingRect(expected))  # read off the crop, as the whole view gives it
    assert not full_silhouette_and_box(np.zeros((10, 10), np.uint8), 2, (20, 20))[0].any()
    assert full_silhouette_and_box(np.zeros((10, 10), np.uint8), 2, (20, 20))[1] == (0, 0, 0, 0)
    one = np.zeros((20, 30), np.uint8)
    one[4:9, 21:30] = 255
    assert full_silhouette_and_box(one, 1, (20, 30))[1] == (21, 4, 9, 5)
    # A speck that interpolates to nothing at full size leaves an empty box.
    faint = np.zeros((10, 10), np.uint8)
    faint[4, 4] = 100
    assert full_silhouette_and_box(faint, 2, (20, 20))[1] == (0, 0, 0, 0)


# --------------------------------------------------------------------------- the region


def test_the_subtraction_in_the_volumes_region_is_the_whole_images():
    camera = ring((1088, 1920), 1600.0)[1]
    room = textured((1088, 1920), 3)
    plate = np.clip(np.rint(room), 0, 255).astype(np.uint8)
    image = frame_of(camera, room, seed=4)
    factor = 4
    model = background_from_plates([plate], factor=factor)
    shape = model.shape
    volume = cv2.resize(volume_mask(camera, CaptureVolume((0.0, 0.0, 1.1), (0.5, 0.5, 1.1))).astype(np.uint8),
                        shape[::-1], interpolation=cv2.INTER_NEAREST) > 0
    rows, cols = np.flatnonzero(volume.any(axis=1)), np.flatnonzero(volume.any(axis=0))
    roi = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    assert volume.mean() < 0.5  # the region is a part of the view
    shadows, refine = ShadowParams(floor_only=False), RefineParams(fill_holes=0.1)
    got, timings = subtracted_silhouette(image, PreparedBackground.of(model), factor, roi, volume, None, "field",
                                         shadows, refine, True)
    # The steps on the whole working image, as the maps were made before regions.
    small = downscale(image, factor)
    corrected = apply_gain(small, gain_field(small, model.mean_image))
    fg, best = model.foreground(corrected, roi)
    fg &= volume
    shadow = shadow_mask(corrected, model.best_means(best), fg, shadows)
    expected = refine_silhouette(fg & ~shadow, refine)
    assert expected.mean() > 0.01 and shadow.any()
    np.testing.assert_array_equal(got["silhouette"], expected)
    np.testing.assert_array_equal(got["foreground"], fg)
    np.testing.assert_array_equal(got["shadow"], shadow)
    assert set(timings) == {"background", "shadows", "refine"}
    np.testing.assert_array_equal(got["gain"], np.asarray(gain_field(small, model.mean_image), np.float32))


def test_a_prepared_background_is_what_each_frame_derived_from_the_model():
    """Its grey cells are the gain field's reference, its HSV the shadow test's, with any number of
    components (the best one per pixel)."""
    rng = np.random.default_rng(8)
    room = textured((240, 320), 5)
    plates = [np.clip(np.rint(room + rng.normal(0, s, room.shape)), 0, 255).astype(np.uint8) for s in (0, 9)]
    model = background_from_plates(plates)
    assert model.n_components == 2
    prepared = PreparedBackground.of(model)
    image = np.clip(np.rint(room * 1.1), 0, 255).astype(np.uint8)
    np.testing.assert_array_equal(gain_field(image, model.mean_image, mean_cells=prepared.mean_cells),
                                  gain_field(image, model.mean_image))
    region = (slice(30, 200), slice(40, 290))
    _, best = model.foreground_in(image[region], region)
    assert 0 < best.mean() < 1  # both components are someone's best
    np.testing.assert_array_equal(prepared.best_hsv(best, region),
                                  cv2.cvtColor(model.best_means(best, region), cv2.COLOR_BGR2HSV))
    candidates = np.ones(best.shape, bool)
    np.testing.assert_array_equal(
        shadow_mask(image[region], None, candidates, background_hsv=prepared.best_hsv(best, region)),
        shadow_mask(image[region], model.best_means(best, region), candidates))


# --------------------------------------------------------------------------- threads


def test_cameras_in_threads_give_the_serial_maps_bit_for_bit():
    cameras = ring((544, 960), 800.0, n=3)
    rooms = [textured((544, 960), 10 + c) for c in range(3)]
    plates = [np.clip(np.rint(r), 0, 255).astype(np.uint8) for r in rooms]
    samples = [[frame_of(cam, room, seed=20 + k, at=(0.4 * math.cos(k), 0.4 * math.sin(k)))
                for cam, room in zip(cameras, rooms)] for k in range(6)]
    params = MapParams(work_volume_px=200)
    serial = MapBuilder.from_frames(cameras, samples, params=params, threads=1)
    parallel = MapBuilder.from_frames(cameras, samples, params=params, threads=3)
    assert serial.factors == parallel.factors and max(serial.factors) > 1
    for a, b in zip(serial.backgrounds, parallel.backgrounds):
        for name in ("means", "weights", "thresholds"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    with_plates = [MapBuilder.from_plates(cameras, plates, params=params, threads=t) for t in (1, 3)]
    for builder_1, builder_3 in ((serial, parallel), tuple(with_plates)):
        for k in (2, 5):
            m1, m3 = builder_1.build(k, samples[k]), builder_3.build(k, samples[k])
            assert all(s.any() for s in m1.silhouettes)
            for name in ("fg_points", "fg_counts", "fg_pixels"):
                np.testing.assert_array_equal(getattr(m1, name), getattr(m3, name))
            for c in range(len(cameras)):
                np.testing.assert_array_equal(m1.silhouettes[c], m3.silhouettes[c])
                np.testing.assert_array_equal(m1.edges[c], m3.edges[c])
        assert set(builder_3.last_timings) >= {"background", "shadows", "refine", "edges", "total"}


def test_the_volume_mask_at_the_working_resolution_is_the_full_ones_resized():
    cameras = ring((1081, 1917), 900.0) + ring((656, 490), 500.0)
    for camera in cameras:
        for volume in (CaptureVolume((0.0, 0.0, 1.1)), CaptureVolume((0.3, -0.2, 1.1), (0.5, 0.6, 1.1))):
            full = volume_mask(camera, volume)
            assert 0.05 < full.mean() < 0.95
            for f in (2, 3, 5):
                shape = (camera.size[1] // f, camera.size[0] // f)
                resized = cv2.resize(full.astype(np.uint8), shape[::-1], interpolation=cv2.INTER_NEAREST) > 0
                np.testing.assert_array_equal(volume_mask(camera, volume, shape=shape), resized)
