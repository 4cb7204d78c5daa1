"""The master's frame source: maps built in a child process equal ``hmcpso track``'s, byte for byte."""

from __future__ import annotations

import os

import numpy as np
import pytest

from hmcpso_dist.body.model import BodyModel
from hmcpso_dist.capture.reader import Capture
from hmcpso_dist.errors import HmcpsoError
from hmcpso_dist.formats.pose_csv import read_poses_csv
from hmcpso_dist.trackers.loop import FrameSource
from maps_support import map_bytes
from master.prefetch import ProcessFrameSource

pytestmark = pytest.mark.slow  # real processes: outside the quick loop (pytest -m 'not slow')


@pytest.fixture(scope="module")
def walk(synthetic_capture):
    path = synthetic_capture(motion="walk", n_frames=4, seed=1, n_cameras=2, size=(328, 245), write_masks=False)
    _, _, _, poses = read_poses_csv(path / "gt" / "poses.csv")
    return path, poses


def test_child_process_builds_the_same_maps_in_order_ahead_of_the_search(walk):
    path, poses = walk
    with Capture.open(path) as capture:
        model = BodyModel(height=capture.subject_height)
        here = FrameSource(capture, model, "bis_e")
        ahead = ProcessFrameSource(capture, model, "bis_e", range(4))
        try:
            assert ahead.pid != os.getpid()
            for k in range(4):
                mine, theirs = here.prepare(k), ahead.prepare(k)
                assert map_bytes(mine.maps) == map_bytes(theirs.maps), f"frame {k}"
                pose = poses[k] + 0.01  # a tracked pose moves the next frames' capture volume
                assert np.array_equal(mine.fitness(pose[None]), theirs.fitness(pose[None]))
                here.observe(k, pose)
                ahead.observe(k, pose)
            assert ahead.prefetched == 3  # frames 1..3 were asked for before the run wanted them
        finally:
            ahead.close()
        assert not ahead._process.is_alive()


class _Keypoints:
    """A keypoints provider (``keypoints_for``) with made-up points for every frame."""

    def __init__(self, n_cameras: int):
        self.n_cameras = n_cameras

    def keypoints_for(self, frame: int) -> np.ndarray:
        points = np.random.default_rng(frame).uniform(0, 200, size=(self.n_cameras, 23, 3))
        points[..., 2] /= 200  # confidences in [0, 1]
        return points


@pytest.mark.parametrize("codec", ["raw", "up-zlib"])
def test_the_child_sends_the_maps_encoded_and_the_master_forwards_that_encoding(walk, codec):
    """The child packs each frame's maps (the wire form the workers get); what the master hands on,
    keypoints added, is the encoding of the in-process maps with their keypoints, byte for byte."""
    from hmcpso_dist.wire.map_codec import encode_frame_maps

    path, poses = walk
    with Capture.open(path) as capture:
        model = BodyModel(height=capture.subject_height)
        keypoints = _Keypoints(len(capture.cameras))
        here = FrameSource(capture, model, "bis_e", keypoints=keypoints, evidence="all")
        ahead = ProcessFrameSource(capture, model, "bis_e", range(3), keypoints=keypoints, evidence="all",
                                   map_codec=codec)
        try:
            for k in range(3):
                mine, theirs = here.prepare(k), ahead.prepare(k)
                description, arrays = ahead.encoded(theirs.maps)
                expected_description, expected_arrays = encode_frame_maps(mine.maps, codec)
                drop = lambda d: {**d, "build_ms": 0.0}  # noqa: E731 (a timing, not the maps)
                assert drop(description) == drop(expected_description) and list(arrays) == list(expected_arrays)
                assert all(arrays[n].tobytes() == expected_arrays[n].tobytes() for n in arrays), f"frame {k}"
                assert "keypoints" in arrays
                assert ahead.encoded(mine.maps) is None  # other maps than those it returned: not its encoding
                here.observe(k, poses[k])
                ahead.observe(k, poses[k])
        finally:
            ahead.close()


@pytest.mark.parametrize("learned_here", [True, False])
def test_a_capture_without_plates_gets_the_maps_of_the_backgrounds_learned_once(synthetic_capture, tmp_path,
                                                                                learned_here):
    """Without plates the child starts from the backgrounds the master learned (its calibration's),
    or learns them itself when the master has none: the in-process maps either way, byte for byte."""
    import shutil

    from hmcpso_dist.imaging.capture_backgrounds import known_backgrounds

    path = synthetic_capture.tiny(copy_to=tmp_path / "capture")
    shutil.rmtree(path / "background")
    with Capture.open(path) as capture, Capture.open(path) as elsewhere:
        model = BodyModel(height=capture.subject_height)
        here = FrameSource(elsewhere, model, "bis_e")  # learns on another open capture
        if learned_here:
            FrameSource(capture, model, "bis_e")
        assert bool(known_backgrounds(capture)) == learned_here
        ahead = ProcessFrameSource(capture, model, "bis_e", range(2))
        assert known_backgrounds(capture) == {}  # the child has them: the master keeps none
        try:
            for k in range(2):
                assert map_bytes(here.prepare(k).maps) == map_bytes(ahead.prepare(k).maps), f"frame {k}"
        finally:
            ahead.close()


def test_a_failure_in_the_child_is_the_same_error(walk):
    path, _ = walk
    with Capture.open(path) as capture:
        model = BodyModel(height=capture.subject_height)
        with pytest.raises(IndexError) as here:
            FrameSource(capture, model, "bis_e").prepare(99)
        ahead = ProcessFrameSource(capture, model, "bis_e", [99])
        try:
            with pytest.raises(type(here.value)) as theirs:
                ahead.prepare(99)
            assert str(theirs.value) == str(here.value) and "frame 99" in str(here.value)
        finally:
            ahead.close()


def test_a_child_that_dies_is_an_error_naming_the_frame(walk):
    path, _ = walk
    with Capture.open(path) as capture:
        ahead = ProcessFrameSource(capture, BodyModel(height=capture.subject_height), "bis_e", range(4))
        try:
            ahead.prepare(0)
            ahead._process.kill()
            ahead._process.join()
            with pytest.raises(HmcpsoError, match=r"frame \d: the process building the maps exited"):
                for k in range(1, 4):  # frame 1 may have been built before the kill
                    ahead.prepare(k)
                    ahead.observe(k, np.zeros(34))
        finally:
            ahead.close()


def test_the_maps_scale_reaches_the_child(tmp_path):
    """``map_scale="subject"`` on a near subject: the child builds the in-process maps of that scale,
    byte for byte, and they are not the sensor scale's (the rule reduces these views further)."""
    from near_subject_support import frame_of, ring, textured

    from hmcpso_dist.capture.writer import write_capture

    cameras = ring((544, 960), 1000.0, n=2)  # the volume about 550 px tall: factor 2, the sensor's 1
    rooms = [textured((544, 960), 30 + c) for c in range(2)]
    frames = [[frame_of(cam, room, seed=k, at=(0.1 * k, 0.0)) for k in range(3)] for cam, room in zip(cameras, rooms)]
    plates = [np.clip(np.rint(room), 0, 255).astype(np.uint8) for room in rooms]
    path = write_capture(tmp_path / "near", cameras, frames, 30.0, background=plates, subject_height=1.7)
    with Capture.open(path) as capture:
        model = BodyModel(height=capture.subject_height)
        sensor = FrameSource(capture, model, "bis_e")
        here = FrameSource(capture, model, "bis_e", map_scale="subject")
        assert sensor.builder.factors == [1, 1] and here.builder.factors == [2, 2]
        ahead = ProcessFrameSource(capture, model, "bis_e", range(3), map_scale="subject")
        try:
            for k in range(3):
                mine, theirs = here.prepare(k), ahead.prepare(k)
                assert map_bytes(mine.maps) == map_bytes(theirs.maps), f"frame {k}"
                assert map_bytes(mine.maps) != map_bytes(sensor.prepare(k).maps)
        finally:
            ahead.close()
