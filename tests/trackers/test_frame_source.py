"""The in-process frame source's maps built ahead in a thread (FrameSource ahead_of=) are the
maps built on demand, byte for byte, keypoints included."""

from __future__ import annotations

import numpy as np
import pytest

from hmcpso_dist.body.model import BodyModel
from hmcpso_dist.capture.reader import Capture
from hmcpso_dist.formats.pose_csv import read_poses_csv
from hmcpso_dist.trackers.loop import FrameSource
from maps_support import map_bytes


class _FollowingKeypoints:
    """A keypoints provider that, like SubjectKeypoints, answers by the last pose it was told of:
    maps built ahead must get the keypoints chosen once the frame before has been observed."""

    def __init__(self, n_cameras: int):
        self.n_cameras = n_cameras
        self.last_root = np.zeros(3)

    def observe(self, frame: int, pose: np.ndarray, model) -> None:
        self.last_root = np.asarray(pose[:3], dtype=np.float64).copy()

    def keypoints_for(self, frame: int) -> np.ndarray:
        points = np.full((self.n_cameras, 23, 3), 0.5)
        points[..., 0] = 100 + 100 * self.last_root[0] + frame
        return points


@pytest.fixture(scope="module")
def walk(synthetic_capture):
    path = synthetic_capture(motion="walk", n_frames=6, seed=3, n_cameras=2, size=(328, 245), write_masks=False)
    _, _, _, poses = read_poses_csv(path / "gt" / "poses.csv")
    return path, poses


def test_maps_built_ahead_are_the_maps_built_on_demand(walk):
    path, poses = walk
    with Capture.open(path) as capture:
        model = BodyModel(height=capture.subject_height)
        order = range(capture.start, capture.stop)
        sources = [FrameSource(capture, model, "bis_e", keypoints=_FollowingKeypoints(2), evidence="all",
                               ahead_of=ahead_of) for ahead_of in (None, order)]
        try:
            for k in [0, 1, 2, 4, 5]:  # frame 3 is built ahead and never asked for: dropped, and 4 built then
                on_demand, ahead = (source.prepare(k) for source in sources)
                assert map_bytes(on_demand.maps) == map_bytes(ahead.maps), f"frame {k}"
                pose = poses[k] + 0.02  # a tracked pose moves the later frames' volumes and keypoints
                assert np.array_equal(on_demand.fitness(pose[None]), ahead.fitness(pose[None]))
                for source in sources:
                    source.observe(k, pose)
            assert sources[1]._ahead is None  # frame 5 is the last asked for: nothing after it
        finally:
            for source in sources:
                source.close()


def test_an_error_building_ahead_is_raised_when_the_frame_is_asked_for(walk, tmp_path):
    """A frame that fails to build ahead (here: past the footage it was asked to read) raises, when
    asked for, the error the on-demand build raises."""
    path, _ = walk
    with Capture.open(path) as capture:
        model = BodyModel(height=capture.subject_height)
        source = FrameSource(capture, model, "bis_e", ahead_of=[capture.stop - 1, capture.stop])
        try:
            source.prepare(capture.stop - 1)
            with pytest.raises(IndexError) as ahead:
                source.prepare(capture.stop)
            with pytest.raises(IndexError) as on_demand:
                FrameSource(capture, model, "bis_e").prepare(capture.stop)
            assert str(ahead.value) == str(on_demand.value)
        finally:
            source.close()


def test_only_frames_whose_volume_is_known_are_built_ahead(walk):
    """Every other frame: the next one's volume needs this frame's own root, not known while it is
    searched, so nothing is built ahead, and the maps are still those built on demand."""
    path, poses = walk
    with Capture.open(path) as capture:
        model = BodyModel(height=capture.subject_height)
        order = range(capture.start, capture.stop, 2)
        sources = [FrameSource(capture, model, "bis_e", ahead_of=ahead_of) for ahead_of in (None, order)]
        try:
            for k in order:
                on_demand, ahead = (source.prepare(k) for source in sources)
                assert sources[1]._ahead is None
                assert map_bytes(on_demand.maps) == map_bytes(ahead.maps), f"frame {k}"
                for source in sources:
                    source.observe(k, poses[k])
        finally:
            for source in sources:
                source.close()


def test_building_ahead_runs_opencv_on_one_thread_and_gives_its_pool_back(walk):
    """Beside the search OpenCV's pool only costs CPU (trackers.loop.AHEAD_OPENCV_THREADS); the caller's
    pool is set back at close, and a source that builds on demand leaves it alone."""
    import cv2

    path, _ = walk
    before = cv2.getNumThreads()
    cv2.setNumThreads(3)
    try:
        with Capture.open(path) as capture:
            model = BodyModel(height=capture.subject_height)
            on_demand = FrameSource(capture, model, "bis_e")
            assert cv2.getNumThreads() == 3
            on_demand.close()
            ahead = FrameSource(capture, model, "bis_e", ahead_of=range(capture.start, capture.stop))
            assert cv2.getNumThreads() == 1
            ahead.close()
            assert cv2.getNumThreads() == 3
    finally:
        cv2.setNumThreads(before)


def test_maps_do_not_depend_on_opencvs_threads(walk):
    """The same maps, byte for byte, with OpenCV's pool at one thread and at several."""
    import cv2

    path, _ = walk
    before = cv2.getNumThreads()
    built = []
    try:
        with Capture.open(path) as capture:
            model = BodyModel(height=capture.subject_height)
            for threads in (4, 1):
                cv2.setNumThreads(threads)
                source = FrameSource(capture, model, "bis_e")
                built.append([map_bytes(source.prepare(k).maps) for k in range(capture.start, capture.stop)])
                source.close()
    finally:
        cv2.setNumThreads(before)
    assert built[0] == built[1]
