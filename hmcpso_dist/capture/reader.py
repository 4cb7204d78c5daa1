"""Capture folders: opening and validating one, and reading its frames.

Layout (docs/formats.md, "A capture folder")::

    CAPTURE/
      calibration/Calib.toml   the cameras, in order (or a parent folder's, or a Qualisys
                               .qca.txt: hmcpso_dist.capture.calibration_search)
      videos/camXX.mp4|.avi    one video per camera          } one of the two
      images/camXX/*.png|jpg   one image sequence per camera }
      background/camXX.png     optional clean plates
      capture.toml             optional: fps, frames = [start, stop], subject_height, model,
                               [cameras.camXX] offset (hmcpso_dist.capture.offsets)
      gt/joints.trc            optional ground truth (for eval only), gt/poses.csv

Footage is matched to the calibration's cameras by name when every name matches
(``cam01.mp4`` goes with ``cam_01``: letters compared without case, numbers by
value, separators ignored), otherwise in sorted (natural) order.

Sizes. A camera's images must decode at its calibrated size, with one
tolerance: footage a few pixels short of it -- at most :data:`PAD_MAX_PX` px and
at most :data:`PAD_MAX_FRACTION` of the calibrated width or height, e.g. the real
balancing capture's cam01/cam02, decoded 1080 px wide for a calibrated 1088 -- is
padded on the right and bottom by replicating the last column/row, with a
logged warning. Replicating (rather than padding with black) keeps the pixel
grid of the calibration (the origin stays top-left) and adds no artificial edge
at the border for the edge maps to latch onto. Anything else is refused.

Every fault a user can cause is a :class:`~hmcpso_dist.errors.CaptureError` with
one line naming the file and the fault. One camera's footage is decoded by
:mod:`hmcpso_dist.capture.footage`; captures are written by
:func:`hmcpso_dist.capture.writer.write_capture` (importable from here too).
"""

from __future__ import annotations

import logging
import math
import os
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np

from hmcpso_dist._util.natural_order import natural_key
from hmcpso_dist._util.threads import map_in_threads
from hmcpso_dist.capture.calibration_search import find_calibration, read_calibration
from hmcpso_dist.capture.camera import Camera
from hmcpso_dist.capture.footage import IMAGE_EXTENSIONS, VIDEO_EXTENSIONS, ImageSource, VideoSource, read_image
from hmcpso_dist.capture.offsets import camera_offsets, frame_shifts, usable_frames
from hmcpso_dist.capture.settings import frame_range, frame_rate, model_name, read_settings, subject_height
from hmcpso_dist.errors import CaptureError

log = logging.getLogger(__name__)

__all__ = [
    "Capture",
    "PAD_MAX_FRACTION",
    "PAD_MAX_PX",
]

PAD_MAX_PX = 16
"""Largest shortfall (px) of a decoded width or height that is padded instead of refused."""
PAD_MAX_FRACTION = 0.02
"""... and the largest as a fraction of the calibrated width or height."""



# --------------------------------------------------------------------------- helpers


def _pad_allowance(calibrated: int) -> int:
    return min(PAD_MAX_PX, int(math.floor(PAD_MAX_FRACTION * calibrated)))


def _size_fault(image_size: tuple[int, int], camera: Camera) -> str | None:
    """None when ``image_size`` (w, h) is the calibrated size or a few px short of it."""
    w, h = image_size
    cw, ch = camera.size
    dw, dh = cw - w, ch - h
    if 0 <= dw <= _pad_allowance(cw) and 0 <= dh <= _pad_allowance(ch):
        return None
    return (
        f"images are {w}x{h} px but the calibration gives {camera.name} {cw}x{ch} px "
        f"(footage at most {_pad_allowance(cw)} px narrower and {_pad_allowance(ch)} px "
        "lower is padded)"
    )


def _fit(image: np.ndarray, camera: Camera) -> np.ndarray:
    """Pad an image a few px short of the calibrated size (replicate right/bottom edge)."""
    h, w = image.shape[:2]
    cw, ch = camera.size
    if (w, h) == (cw, ch):
        return image
    return cv2.copyMakeBorder(image, 0, ch - h, 0, cw - w, cv2.BORDER_REPLICATE)


def _as_bgr(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


def _footage_entries(folder: Path, videos: bool) -> list[Path]:
    """The video files (or image folders) in a footage folder.

    A link to nothing, or a video name that is not a file (a folder named
    ``cam01.mp4``), is refused here rather than skipped: skipped, it would
    surface as a count mismatch that names no file.
    """
    if not folder.is_dir():
        return []
    entries = []
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith(".") or (videos and entry.suffix.lower() not in VIDEO_EXTENSIONS):
            continue
        if entry.is_symlink() and not entry.exists():
            raise CaptureError(f"{entry}: a link to {os.readlink(entry)}, which does not exist")
        if videos and not entry.is_file():
            raise CaptureError(f"{entry}: not a video file")
        if videos or entry.is_dir():
            entries.append(entry)
    return entries


def _assign(cameras: Sequence[Camera], items: Sequence[Path], what: str, where: Path,
            calib: Path) -> list[Path]:
    """Pair footage files (or folders) with cameras: by name if all match, else sorted order."""
    items = sorted(items, key=lambda p: natural_key(p.stem))
    if len(items) != len(cameras):
        raise CaptureError(
            f"{where}: {len(items)} {what} for the {len(cameras)} cameras of {calib}"
            f"{_unmatched(cameras, items, what)}"
        )
    by_key: dict[tuple, Path] = {}
    for item in items:
        key = natural_key(item.stem)
        if key in by_key:
            raise CaptureError(f"{where}: {by_key[key].name} and {item.name} are both for one camera")
        by_key[key] = item
    camera_keys = [natural_key(c.name) for c in cameras]
    if len(set(camera_keys)) == len(cameras) and set(camera_keys) == set(by_key):
        return [by_key[key] for key in camera_keys]
    log.info("%s: %s names do not match the camera names; pairing them in sorted order", where, what)
    return list(items)


def _check_footage_sizes(cameras: Sequence[Camera], sources: Sequence, calib: Path) -> None:
    """Refuse footage whose first image is not its camera's calibrated size (or a few px short).

    Footage a few px short is accepted with a warning: :meth:`Capture.frame`
    pads it by replicating the right/bottom edge.
    """
    for camera, source in zip(cameras, sources):
        h, w = source.first.shape[:2]
        fault = _size_fault((w, h), camera)
        if fault:
            raise CaptureError(f"{source.path}: {fault} in {calib}")
        if (w, h) != tuple(camera.size):
            log.warning(
                "%s: decodes at %dx%d px, calibrated %dx%d: padding the right/bottom "
                "edge by replicating it", source.path, w, h, *camera.size
            )


def _common_frame_count(sources: Sequence) -> int:
    """The frame count every camera's footage shares; refused, naming the odd ones out, if they differ."""
    counts = [source.n_frames for source in sources]
    if len(set(counts)) > 1:
        # Name the odd ones out first: the count most cameras share is taken as right.
        usual = max(set(counts), key=lambda n: (counts.count(n), -n))
        odd = ", ".join(f"{s.path.name} has {n}" for s, n in zip(sources, counts) if n != usual)
        listing = ", ".join(f"{s.path.name}: {n}" for s, n in zip(sources, counts))
        if 2 * counts.count(usual) <= len(counts):  # no majority: no count to call right
            raise CaptureError(f"{sources[0].path.parent}: the cameras have different frame counts "
                               f"({listing})")
        raise CaptureError(
            f"{sources[0].path.parent}: the cameras have different frame counts: {odd} "
            f"frames, not {usual} ({listing})"
        )
    return counts[0]


_FARTHEST_CAMERA_M = 1000.0  # a camera farther from the world origin has a translation in the wrong unit


def _check_cameras_see_volume(cameras: Sequence[Camera], calib: Path) -> None:
    """Refuse a calibration in which a camera sees none of the tracker's first capture volume.

    Such a camera (behind the subject, or a translation in the wrong unit) would
    give no silhouette at all; said on opening, before any background is learned.
    """
    from hmcpso_dist.imaging.volume import DEFAULT_HALF_EXTENTS, CaptureVolume, blind_cameras

    blind = blind_cameras(cameras)
    if not blind:
        return
    try:
        with np.errstate(all="ignore"):
            centre = CaptureVolume.from_cameras(cameras).centre
        where = "centred at (" + ", ".join(f"{v:.3g}" for v in centre) + ") m"
    except (ValueError, np.linalg.LinAlgError):
        where = "which these cameras do not locate"
    size = " x ".join(f"{2 * h:g}" for h in DEFAULT_HALF_EXTENTS)
    which = (f"camera {cameras[blind[0]].name}" if len(blind) == 1
             else "cameras " + ", ".join(cameras[i].name for i in blind))
    # One camera far away drags the box away from every camera: name that one.
    far = [f"{c.name} is {np.linalg.norm(c.center):.3g} m from the world origin" for c in cameras
           if not np.linalg.norm(c.center) <= _FARTHEST_CAMERA_M]
    raise CaptureError(
        f"{calib}: {which} cannot see the capture volume (the {size} m box on the floor below "
        f"the point nearest every optical axis, {where}): check the rotation and translation "
        f"(world -> camera, metres){'; ' + ', '.join(far) if far else ''}"
    )


def _unmatched(cameras: Sequence[Camera], items: Sequence[Path], what: str) -> str:
    """Which cameras lack footage and which footage has no camera, by name; else both listings."""
    camera_keys = {natural_key(c.name): c.name for c in cameras}
    item_keys = {natural_key(p.stem): p.name for p in items}
    if not camera_keys.keys() & item_keys.keys():
        return (f" ({what}: {', '.join(p.name for p in items) or 'none'}; "
                f"cameras: {', '.join(c.name for c in cameras)})")
    lacking = [name for key, name in camera_keys.items() if key not in item_keys]
    extra = [name for key, name in item_keys.items() if key not in camera_keys]
    parts = ([f"none for {', '.join(lacking)}"] if lacking else []) + (
        [f"{', '.join(extra)} {'is' if len(extra) == 1 else 'are'} for no camera"] if extra else [])
    return " (" + "; ".join(parts) + ")" if parts else ""


# --------------------------------------------------------------------------- capture.toml


class Capture:
    """An opened, validated capture folder.

    Use :meth:`open`; close with :meth:`close` or a ``with`` block.

    Attributes
    ----------
    path : Path
        The capture folder.
    cameras : list of Camera
        From ``calibration/Calib.toml``, in file order; footage and backgrounds follow it.
    n_frames : int
        Frames every camera has: the footage's frames, fewer when cameras are
        out of step (``offsets``).
    offsets : list of int
        Per camera, how many frames later its footage is read: frame ``k`` is its
        footage frame ``k + offsets[c]`` (``capture.toml`` ``[cameras.NAME] offset``
        less the smallest; all >= 0, all 0 without offsets; :mod:`hmcpso_dist.capture.offsets`).
    footage_frames : list of int
        Per camera, the frames in its footage.
    start, stop : int
        The frame range to track, ``capture.toml`` ``frames = [start, stop]``
        (``stop`` exclusive), default ``0, n_frames``. Frame indices everywhere
        (``frame(k)``, TRC ``Frame# = k + 1``) count from the footage's first frame
        (of the cameras with the smallest offset).
    fps : float
        ``capture.toml`` fps, else the first video's, else 30 (with a warning).
    subject_height : float
        Metres; ``capture.toml`` ``subject_height``, else 1.75.
    model_name : str
        One of ``body.layouts.MODELS`` (``capture.toml`` ``model``, default ``"34dof"``).
    background : list of np.ndarray or None
        Per camera ``(h, w, 3)`` uint8 BGR clean plate at the calibrated size, or None.
    truth_trc : Path or None
        ``gt/joints.trc`` if present (never read by the tracker).
    truth_poses : Path or None
        ``gt/poses.csv`` if present.
    settings : dict
        The whole parsed ``capture.toml`` (other keys, e.g. a synthetic capture's motion).
    footage : list of Path
        Per camera, its video file or image folder.
    calibration_source : Path
        The calibration file read: ``calibration/Calib.toml``, or a parent folder's, or a
        Qualisys ``.qca.txt`` converted on reading (:mod:`hmcpso_dist.capture.calibration_search`).
    """

    calibration_source: Path | None = None

    def __init__(self, path: Path, cameras: list[Camera], sources: list, *, fps: float,
                 start: int, stop: int, subject_height: float, model_name: str,
                 background: list[np.ndarray] | None, truth_trc: Path | None,
                 truth_poses: Path | None, settings: dict, offsets: list[int] | None = None,
                 n_frames: int | None = None):
        self.path = path
        self.cameras = cameras
        self._sources = sources
        # One reader of a camera's file at a time: a decoder reads forward from where it is, so two
        # threads reading one camera (the in-process tracker's maps built ahead, say) would interleave.
        self._source_locks = [threading.Lock() for _ in sources]
        self.footage = [source.path for source in sources]
        self.footage_frames = [source.n_frames for source in sources]
        self.offsets = list(offsets) if offsets is not None else [0] * len(sources)
        self.n_frames = sources[0].n_frames if n_frames is None else n_frames
        self.fps = fps
        self.start = start
        self.stop = stop
        self.subject_height = subject_height
        self.model_name = model_name
        self.background = background
        self.truth_trc = truth_trc
        self.truth_poses = truth_poses
        self.settings = settings

    # ----------------------------------------------------------------- opening

    @classmethod
    def open(cls, path: str | os.PathLike) -> Capture:
        """Open and validate a capture folder.

        Parameters
        ----------
        path : str or os.PathLike
            The capture folder (layout in the module docstring).

        Returns
        -------
        Capture

        Raises
        ------
        CaptureError
            One line naming the file and the fault: no folder, no
            ``calibration/Calib.toml`` (or a malformed one: ``CalibrationError``),
            no footage, a camera count that differs between calibration and
            footage, an unreadable or empty video, frame counts that differ
            between cameras, footage or background of a size other than the
            calibrated one (beyond the padding tolerance), a malformed ``capture.toml``
            (or one that is a folder), both ``videos/`` and ``images/``, a link
            to nothing among the footage, a truncated intra-coded video (FFV1,
            MJPG), an image file that is no image, a camera that cannot see the
            capture volume (its rotation or translation is wrong), camera offsets that are
            not integers, name no camera or leave no frame every camera has.
        """
        path = Path(path)
        if not path.is_dir():
            raise CaptureError(f"{path}: no such capture folder")
        calib = find_calibration(path)
        if calib is None:
            raise CaptureError(f"{path / 'calibration' / 'Calib.toml'}: calibration not found (a capture needs "
                               "calibration/Calib.toml or a Qualisys .qca.txt, its own or a parent folder's)")
        if not calib.is_file():
            raise CaptureError(f"{calib}: not a file (a capture needs the calibration TOML file here)")
        cameras = read_calibration(calib)
        if calib.parent.parent != path:
            log.info("%s: calibration from %s", path, calib)
        settings_path = path / "capture.toml"
        settings = read_settings(settings_path)

        sources = cls._open_sources(path, cameras, calib)
        try:
            capture = cls._validate(path, cameras, sources, settings, settings_path, calib)
            capture.calibration_source = calib
            return capture
        except BaseException:
            for source in sources:
                source.close()
            raise

    @staticmethod
    def _open_sources(path: Path, cameras: list[Camera], calib: Path) -> list:
        videos_dir, images_dir = path / "videos", path / "images"
        videos = _footage_entries(videos_dir, videos=True)
        folders = _footage_entries(images_dir, videos=False)
        if videos and images_dir.is_dir() and any(not e.name.startswith(".") for e in images_dir.iterdir()):
            raise CaptureError(f"{path}: holds both videos/ and images/; keep the footage of one "
                               "(move the other out of the capture folder)")
        if videos:
            files = _assign(cameras, videos, "videos", videos_dir, calib)
            make = VideoSource
        elif images_dir.is_dir():
            files = _assign(cameras, folders, "image folders", images_dir, calib)
            make = ImageSource
        elif videos_dir.is_dir():
            raise CaptureError(f"{videos_dir}: no videos (.mp4, .avi, .mkv, .mov)")
        else:
            raise CaptureError(f"{path}: no footage (expected videos/camXX.mp4 or images/camXX/)")
        sources = []
        try:
            for file in files:
                sources.append(make(file))
        except BaseException:
            for source in sources:
                source.close()
            raise
        return sources

    @classmethod
    def _validate(cls, path, cameras, sources, settings, settings_path, calib) -> Capture:
        _check_footage_sizes(cameras, sources, calib)
        # After the sizes: they bound the rays cast, and a size fault is the plainer message.
        _check_cameras_see_volume(cameras, calib)
        names = [camera.name for camera in cameras]
        offsets = camera_offsets(settings, names, settings_path)
        if len(set(offsets)) > 1:  # out of step: the footage may differ in length
            n_frames = usable_frames([s.n_frames for s in sources], offsets, names, settings_path)
        else:
            n_frames = _common_frame_count(sources)
        fps = frame_rate(settings, settings_path, path, sources[0])
        start, stop = frame_range(settings, settings_path, n_frames)
        height = subject_height(settings, settings_path)
        model = model_name(settings, settings_path)
        background = cls._read_background(path, cameras, calib)
        truth = path / "gt" / "joints.trc"
        poses = path / "gt" / "poses.csv"
        return cls(
            path, cameras, sources, fps=fps, start=start, stop=stop, subject_height=height,
            model_name=model, background=background,
            truth_trc=truth if truth.is_file() else None,
            truth_poses=poses if poses.is_file() else None, settings=settings,
            offsets=frame_shifts(offsets), n_frames=n_frames,
        )

    @staticmethod
    def _read_background(path: Path, cameras: list[Camera], calib: Path) -> list[np.ndarray] | None:
        folder = path / "background"
        if not folder.is_dir():
            return None
        files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS]
        if not files:
            return None
        plates = []
        for camera, file in zip(cameras, _assign(cameras, files, "background images", folder, calib)):
            image = _as_bgr(read_image(file))
            fault = _size_fault((image.shape[1], image.shape[0]), camera)
            if fault:
                raise CaptureError(f"{file}: {fault} in {calib}")
            plates.append(_fit(image, camera))
        return plates

    # ----------------------------------------------------------------- frames

    def frame(self, k: int, threads: int | None = None) -> list[np.ndarray]:
        """Frame ``k`` of every camera: camera ``c``'s footage frame ``k + offsets[c]``.

        Sequential calls (``k``, ``k + 1``, ...) decode forward without seeking;
        other orders seek. Asking for the same ``k`` twice decodes once. The
        cameras' files are decoded in parallel threads (each its own decoder;
        on the real capture's four 1088 x 1920 videos 80 -> 62 ms a frame on two
        busy cores).

        Parameters
        ----------
        k : int
            Frame index, ``0 <= k < n_frames`` (not relative to ``start``).
        threads : int, optional
            Cameras decoded at once (default: one per usable core; 1: in turn).

        Returns
        -------
        list of np.ndarray
            Per camera ``(h, w, 3)`` uint8 BGR at the calibrated size (padded if
            the footage is a few px short); fresh arrays the caller may modify.

        Raises
        ------
        IndexError
            ``k`` out of range.
        CaptureError
            A frame cannot be decoded, or an image has the wrong size.
        """
        return map_in_threads(lambda camera: self.image(k, camera), range(len(self.cameras)), threads)

    def image(self, k: int, camera: int) -> np.ndarray:
        """Frame ``k`` of one camera: its footage frame ``k + offsets[camera]`` (decodes that camera only).

        Parameters
        ----------
        k : int
            Frame index, ``0 <= k < n_frames`` (not relative to ``start``).
        camera : int
            Index into :attr:`cameras`.

        Returns
        -------
        np.ndarray
            ``(h, w, 3)`` uint8 BGR at the calibrated size, as in :meth:`frame`.

        Raises
        ------
        IndexError
            ``k`` out of range.
        CaptureError
            The frame cannot be decoded, or the image has the wrong size.
        """
        k = int(k)
        if not 0 <= k < self.n_frames:
            raise IndexError(f"frame {k} outside 0..{self.n_frames - 1} of {self.path}")
        cam, source, shift = self.cameras[camera], self._sources[camera], self.offsets[camera]
        with self._source_locks[camera]:
            image = _as_bgr(source.read(k + shift))
        if image.shape[:2] != (cam.size[1], cam.size[0]):
            fault = _size_fault((image.shape[1], image.shape[0]), cam)
            if fault:
                where = source.files[k + shift] if isinstance(source, ImageSource) else source.path
                raise CaptureError(f"{where}: frame {k + shift}: {fault}")
            image = _fit(image, cam)
        return image

    def frames(self, start: int | None = None, stop: int | None = None
               ) -> Iterator[tuple[int, list[np.ndarray]]]:
        """Iterate ``(k, images)`` over frames ``start .. stop - 1`` (default: the capture's range).

        Parameters
        ----------
        start, stop : int, optional
            Frame indices; default :attr:`start` and :attr:`stop`.

        Yields
        ------
        (int, list of np.ndarray)
            The frame index and :meth:`frame` of it.
        """
        start = self.start if start is None else int(start)
        stop = self.stop if stop is None else int(stop)
        for k in range(start, stop):
            yield k, self.frame(k)

    def close(self) -> None:
        """Release the video decoders (the capture cannot be read afterwards).

        Each after its camera's read in progress, if any: a thread still decoding (a frame's
        cameras read in threads when a stop signal ends the run) must not have its decoder
        released under it.
        """
        for lock, source in zip(self._source_locks, self._sources):
            with lock:
                source.close()

    def __enter__(self) -> Capture:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __len__(self) -> int:
        return self.n_frames

    def __repr__(self) -> str:
        return (f"Capture({str(self.path)!r}, cameras={len(self.cameras)}, n_frames={self.n_frames}, "
                f"fps={self.fps:g}, range=[{self.start}, {self.stop}))")
