"""Capture folders: reading one (validated, fast sequential frame access) and writing one.

Layout (docs/formats.md, "A capture folder")::

    CAPTURE/
      calibration/Calib.toml   the cameras, in order
      videos/camXX.mp4|.avi    one video per camera          } one of the two
      images/camXX/*.png|jpg   one image sequence per camera }
      background/camXX.png     optional clean plates
      capture.toml             optional: fps, frames = [start, stop], subject_height, model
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
one line naming the file and the fault.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import re
import shutil
import tomllib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hmcpso_dist.camera import Camera, read_calib_toml, write_calib_toml
from hmcpso_dist.errors import CaptureError
from hmcpso_dist.export import atomic_write_bytes, atomic_write_text, write_poses_csv, write_trc

# FFmpeg prints its own complaints ("moov atom not found") on stderr, beside our
# one-line error; keep it to fatal messages unless the user asked for more.
# OpenCV reads this when its FFmpeg backend first starts, so setting it here,
# before any VideoCapture, is enough.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "8")

import cv2  # noqa: E402  (after the environment variable above)

log = logging.getLogger(__name__)

__all__ = [
    "Capture",
    "GroundTruth",
    "MODELS",
    "PAD_MAX_FRACTION",
    "PAD_MAX_PX",
    "VIDEO_FORMATS",
    "write_capture",
]

PAD_MAX_PX = 16
"""Largest shortfall (px) of a decoded width or height that is padded instead of refused."""
PAD_MAX_FRACTION = 0.02
"""... and the largest as a fraction of the calibrated width or height."""

MODELS = ("34dof", "31dof")
DEFAULT_MODEL = "34dof"
DEFAULT_SUBJECT_HEIGHT = 1.75  # metres: BodyModel's default, used when capture.toml has none
DEFAULT_FPS = 30.0  # for image sequences without capture.toml fps

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mkv", ".mov")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")

# video_format -> (extension, FourCC). "avi" (FFV1) is lossless and this OpenCV
# build writes and reads it back bit-exactly; MJPG and mp4v are lossy (a few grey
# levels) but open anywhere; "png" writes image sequences (lossless, larger).
VIDEO_FORMATS: dict[str, tuple[str, str] | None] = {
    "avi": (".avi", "FFV1"),
    "mjpg": (".avi", "MJPG"),
    "mp4": (".mp4", "mp4v"),
    "png": None,
}

# Codecs whose every frame is a key frame: seeking to the last frame is cheap, so a
# truncated file is found on opening (FFV1 is what write_capture writes).
_INTRA_CODECS = frozenset({"FFV1", "MJPG", "MJPA", "PNG ", "HFYU", "FFVH", "RAW "})

# Forward gaps up to this many frames are decoded through rather than seeked:
# grabbing a few frames is cheaper than a seek, which restarts at a key frame.
_MAX_FORWARD_SKIP = 16


# --------------------------------------------------------------------------- helpers


@contextlib.contextmanager
def _quiet_opencv():
    """Keep OpenCV's own warnings ("can't be used to capture by name") off stderr
    while opening a file whose failure we report ourselves, in one line."""
    logging_api = getattr(getattr(cv2, "utils", None), "logging", None)
    if logging_api is None:
        yield
        return
    previous = logging_api.getLogLevel()
    logging_api.setLogLevel(min(previous, logging_api.LOG_LEVEL_ERROR))
    try:
        yield
    finally:
        logging_api.setLogLevel(previous)


def _natural_key(text: str) -> tuple:
    """Sort / match key: numbers by value, letters without case, separators ignored."""
    tokens = re.findall(r"\d+|[a-z]+", text.lower())
    return tuple(int(t) if t.isdigit() else t for t in tokens)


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


def _read_image(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise CaptureError(f"{path}: cannot be read as an image (missing, empty or corrupt)")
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
    items = sorted(items, key=lambda p: _natural_key(p.stem))
    if len(items) != len(cameras):
        raise CaptureError(
            f"{where}: {len(items)} {what} for the {len(cameras)} cameras of {calib}"
            f"{_unmatched(cameras, items, what)}"
        )
    by_key: dict[tuple, Path] = {}
    for item in items:
        key = _natural_key(item.stem)
        if key in by_key:
            raise CaptureError(f"{where}: {by_key[key].name} and {item.name} are both for one camera")
        by_key[key] = item
    camera_keys = [_natural_key(c.name) for c in cameras]
    if len(set(camera_keys)) == len(cameras) and set(camera_keys) == set(by_key):
        return [by_key[key] for key in camera_keys]
    log.info("%s: %s names do not match the camera names; pairing them in sorted order", where, what)
    return list(items)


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
    camera_keys = {_natural_key(c.name): c.name for c in cameras}
    item_keys = {_natural_key(p.stem): p.name for p in items}
    if not camera_keys.keys() & item_keys.keys():
        return (f" ({what}: {', '.join(p.name for p in items) or 'none'}; "
                f"cameras: {', '.join(c.name for c in cameras)})")
    lacking = [name for key, name in camera_keys.items() if key not in item_keys]
    extra = [name for key, name in item_keys.items() if key not in camera_keys]
    parts = ([f"none for {', '.join(lacking)}"] if lacking else []) + (
        [f"{', '.join(extra)} {'is' if len(extra) == 1 else 'are'} for no camera"] if extra else [])
    return " (" + "; ".join(parts) + ")" if parts else ""


# --------------------------------------------------------------------------- sources


class _VideoSource:
    """One video file, read forward; seeks only when asked for a frame out of order."""

    def __init__(self, path: Path):
        self.path = path
        if path.stat().st_size == 0:
            raise CaptureError(f"{path}: empty file, not a video")
        with _quiet_opencv():
            self._cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
        if not self._cap.isOpened():
            raise CaptureError(f"{path}: cannot be opened as a video (unreadable or corrupt)")
        ok, first = self._cap.read()
        if not ok or first is None:
            self.close()
            raise CaptureError(f"{path}: holds no readable frame (empty or corrupt video)")
        self.first = first
        self._next = 1
        self._cached: tuple[int, np.ndarray] | None = (0, first)
        self.fps = float(self._cap.get(cv2.CAP_PROP_FPS)) or None
        count = int(round(self._cap.get(cv2.CAP_PROP_FRAME_COUNT)))
        if count <= 0:
            # Some containers do not store the count: decode through once to find it.
            count = 1
            while self._cap.grab():
                count += 1
            self._seek(0)
            self._cached = (0, first)
        elif count > 1 and self._fourcc().upper() in _INTRA_CODECS:
            count = self._check_last(count)
        self.n_frames = count

    def _fourcc(self) -> str:
        code = int(self._cap.get(cv2.CAP_PROP_FOURCC))
        return "".join(chr((code >> 8 * i) & 0xFF) for i in range(4))

    def _check_last(self, declared: int) -> int:
        """The frame count, having decoded the last frame the container declares: a
        truncated file is refused here, not frames into a run. A count one too high
        (some containers estimate it from the duration) is corrected with a warning.

        Only for intra-only codecs (:data:`_INTRA_CODECS`), where the seek decodes
        one frame; in an H.264 file it decodes the whole group of pictures (seconds
        for the real capture). A truncated .mp4 usually lacks its index and is
        refused on opening; one that still opens fails at the first missing frame.
        """
        self._seek(declared - 1)
        ok, _ = self._cap.read()
        if not ok:
            self._seek(1)
            decoded = 1
            while self._cap.grab():
                decoded += 1
            if decoded < declared - 1:
                self.close()
                raise CaptureError(f"{self.path}: only {decoded} of the {declared} frames it declares decode "
                                   "(a truncated or corrupt video)")
            log.warning("%s: declares %d frames, %d decode; using %d", self.path, declared, decoded, decoded)
            declared = decoded
        self._seek(1)
        return declared

    def _seek(self, k: int) -> None:
        self._cap.set(cv2.CAP_PROP_POS_FRAMES, k)
        self._next = k

    def read(self, k: int) -> np.ndarray:
        if self._cached is not None and self._cached[0] == k:
            return self._cached[1].copy()
        if k < self._next or k > self._next + _MAX_FORWARD_SKIP:
            self._seek(k)
        while self._next < k:
            if not self._cap.grab():
                break
            self._next += 1
        ok, image = self._cap.read() if self._next == k else (False, None)
        if not ok or image is None:
            self._cached = None
            self._seek(0)  # a known state for the next call
            raise CaptureError(
                f"{self.path}: frame {k} cannot be decoded (the file says it has {self.n_frames})"
            )
        self._next = k + 1
        self._cached = (k, image)
        return image.copy()

    def close(self) -> None:
        self._cap.release()


class _ImageSource:
    """One folder of images, one per frame, in natural sort order."""

    def __init__(self, folder: Path):
        self.path = folder
        self.files = sorted(
            (p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS),
            key=lambda p: _natural_key(p.name),
        )
        if not self.files:
            raise CaptureError(f"{folder}: no .png or .jpg images")
        # Read the headers only (decoding every image would cost seconds): a file that
        # is no image at all is refused now; one cut short still fails when its frame is read.
        with _quiet_opencv():
            for file in self.files:
                if not cv2.haveImageReader(str(file)):
                    raise CaptureError(f"{file}: cannot be read as an image (empty, or not a PNG or JPEG)")
        self.first = _read_image(self.files[0])
        self.fps = None
        self.n_frames = len(self.files)

    def read(self, k: int) -> np.ndarray:
        return _read_image(self.files[k])

    def close(self) -> None:
        pass


# --------------------------------------------------------------------------- capture.toml


def _read_settings(path: Path) -> dict:
    if not path.exists() and not path.is_symlink():
        return {}
    if not path.is_file():
        what = "a link to nothing" if path.is_symlink() and not path.exists() else "not a file"
        raise CaptureError(f"{path}: {what} (capture.toml must be a TOML file, or absent for the defaults)")
    try:
        settings = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CaptureError(f"{path}: not a valid TOML file ({' '.join(str(exc).split())})") from None
    except OSError as exc:
        raise CaptureError(f"{path}: cannot read ({exc.strerror or exc})") from None
    return settings


def _positive_number(settings: dict, key: str, path: Path) -> float | None:
    if key not in settings:
        return None
    value = settings[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
        math.isfinite(value) and value > 0
    ):
        raise CaptureError(f"{path}: {key} must be a positive number, got {value!r}")
    return float(value)


# --------------------------------------------------------------------------- Capture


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
        Frames in the footage (every camera has this many).
    start, stop : int
        The frame range to track, ``capture.toml`` ``frames = [start, stop]``
        (``stop`` exclusive), default ``0, n_frames``. Frame indices everywhere
        (``frame(k)``, TRC ``Frame# = k + 1``) count from the footage's first frame.
    fps : float
        ``capture.toml`` fps, else the first video's, else 30 (with a warning).
    subject_height : float
        Metres; ``capture.toml`` ``subject_height``, else 1.75.
    model_name : str
        ``"34dof"`` or ``"31dof"`` (``capture.toml`` ``model``, default ``"34dof"``).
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
    """

    def __init__(self, path: Path, cameras: list[Camera], sources: list, *, fps: float,
                 start: int, stop: int, subject_height: float, model_name: str,
                 background: list[np.ndarray] | None, truth_trc: Path | None,
                 truth_poses: Path | None, settings: dict):
        self.path = path
        self.cameras = cameras
        self._sources = sources
        self.footage = [source.path for source in sources]
        self.n_frames = sources[0].n_frames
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
            capture volume (its rotation or translation is wrong).
        """
        path = Path(path)
        if not path.is_dir():
            raise CaptureError(f"{path}: no such capture folder")
        calib = path / "calibration" / "Calib.toml"
        if calib.exists() and not calib.is_file():
            raise CaptureError(f"{calib}: not a file (a capture needs the calibration TOML file here)")
        if not calib.is_file():
            raise CaptureError(f"{calib}: calibration not found (a capture needs calibration/Calib.toml)")
        cameras = read_calib_toml(calib)
        settings_path = path / "capture.toml"
        settings = _read_settings(settings_path)

        sources = cls._open_sources(path, cameras, calib)
        try:
            return cls._validate(path, cameras, sources, settings, settings_path, calib)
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
            make = _VideoSource
        elif images_dir.is_dir():
            files = _assign(cameras, folders, "image folders", images_dir, calib)
            make = _ImageSource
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
        # After the sizes: they bound the rays cast, and a size fault is the plainer message.
        _check_cameras_see_volume(cameras, calib)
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
        n_frames = counts[0]

        fps = _positive_number(settings, "fps", settings_path)
        video_fps = sources[0].fps
        if fps is None:
            fps = video_fps
            if fps is None:
                log.warning("%s: no fps in capture.toml; assuming %g", path, DEFAULT_FPS)
                fps = DEFAULT_FPS
        elif video_fps and abs(video_fps - fps) > 0.01 * fps:
            log.warning("%s: fps %g, but %s says %g; using %g",
                        settings_path, fps, sources[0].path.name, video_fps, fps)

        start, stop = 0, n_frames
        if "frames" in settings:
            value = settings["frames"]
            if (not isinstance(value, list) or len(value) != 2
                    or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)):
                raise CaptureError(f"{settings_path}: frames must be [start, stop] (integers), got {value!r}")
            start, stop = value
            if start >= stop:
                raise CaptureError(f"{settings_path}: frames = [{start}, {stop}] is empty or reversed "
                                   "(need start < stop; stop is exclusive)")
            if not 0 <= start < stop <= n_frames:
                raise CaptureError(
                    f"{settings_path}: frames = [{start}, {stop}] is outside the footage's "
                    f"{n_frames} frames (need 0 <= start < stop <= {n_frames})"
                )

        height = _positive_number(settings, "subject_height", settings_path)
        if height is None:
            height = DEFAULT_SUBJECT_HEIGHT
        elif not 0.5 <= height <= 2.5:
            raise CaptureError(f"{settings_path}: subject_height {height} m is not a human height (0.5-2.5 m)")

        model = settings.get("model", DEFAULT_MODEL)
        if model not in MODELS:
            raise CaptureError(f"{settings_path}: model must be one of {', '.join(MODELS)}, got {model!r}")

        background = cls._read_background(path, cameras, calib)
        truth = path / "gt" / "joints.trc"
        poses = path / "gt" / "poses.csv"
        return cls(
            path, cameras, sources, fps=fps, start=start, stop=stop, subject_height=height,
            model_name=model, background=background,
            truth_trc=truth if truth.is_file() else None,
            truth_poses=poses if poses.is_file() else None, settings=settings,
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
            image = _as_bgr(_read_image(file))
            fault = _size_fault((image.shape[1], image.shape[0]), camera)
            if fault:
                raise CaptureError(f"{file}: {fault} in {calib}")
            plates.append(_fit(image, camera))
        return plates

    # ----------------------------------------------------------------- frames

    def frame(self, k: int) -> list[np.ndarray]:
        """Frame ``k`` of every camera.

        Sequential calls (``k``, ``k + 1``, ...) decode forward without seeking;
        other orders seek. Asking for the same ``k`` twice decodes once.

        Parameters
        ----------
        k : int
            Frame index, ``0 <= k < n_frames`` (not relative to ``start``).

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
        k = int(k)
        if not 0 <= k < self.n_frames:
            raise IndexError(f"frame {k} outside 0..{self.n_frames - 1} of {self.path}")
        images = []
        for camera, source in zip(self.cameras, self._sources):
            image = _as_bgr(source.read(k))
            if image.shape[:2] != (camera.size[1], camera.size[0]):
                fault = _size_fault((image.shape[1], image.shape[0]), camera)
                if fault:
                    where = source.files[k] if isinstance(source, _ImageSource) else source.path
                    raise CaptureError(f"{where}: frame {k}: {fault}")
                image = _fit(image, camera)
            images.append(image)
        return images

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
        """Release the video decoders (the capture cannot be read afterwards)."""
        for source in self._sources:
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


# --------------------------------------------------------------------------- writing


@dataclass
class GroundTruth:
    """Ground truth for :func:`write_capture` (``gt/joints.trc`` and, with poses, ``gt/poses.csv``).

    Attributes
    ----------
    marker_names : sequence of str
        ``n_markers`` names (e.g. ``body.MARKER_NAMES``).
    markers : np.ndarray
        ``(n_frames, n_markers, 3)`` world positions (Z up), metres.
    dof_names : sequence of str, optional
        ``n_dof`` pose column names (with ``poses``).
    poses : np.ndarray, optional
        ``(n_frames, n_dof)`` true poses.
    frame_indices : array_like of int, optional
        ``(n_frames,)`` capture frame indices; default ``0 .. n_frames-1``.
    """

    marker_names: Sequence[str]
    markers: np.ndarray
    dof_names: Sequence[str] | None = None
    poses: np.ndarray | None = None
    frame_indices: Sequence[int] | np.ndarray | None = None


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        value = float(value)
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return '"' + "".join(
            c if c not in '"\\' and c.isprintable() else f"\\u{ord(c):04x}" for c in value
        ) + '"'
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise ValueError(f"cannot write {type(value).__name__} {value!r} to capture.toml")


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else _toml_value(key)


def _toml_dumps(settings: Mapping, prefix: str = "") -> str:
    """A small TOML writer for capture.toml: scalars, arrays and nested tables."""
    lines, tables = [], []
    for key, value in settings.items():
        if isinstance(value, Mapping):
            tables.append((key, value))
        else:
            lines.append(f"{_toml_key(str(key))} = {_toml_value(value)}")
    text = "\n".join(lines) + ("\n" if lines else "")
    for key, value in tables:
        name = f"{prefix}.{_toml_key(str(key))}" if prefix else _toml_key(str(key))
        text += f"\n[{name}]\n" + _toml_dumps(value, name)
    return text


def _open_writer(file: Path, fourcc: str, fps: float, size: tuple[int, int]):
    if fourcc == "MJPG":
        # OpenCV's own MJPEG writer honours a quality setting (FFmpeg's ignores it);
        # its .avi is standard MJPG, which FFmpeg reads back.
        writer = cv2.VideoWriter(str(file), cv2.CAP_OPENCV_MJPEG, cv2.VideoWriter_fourcc(*fourcc),
                                 fps, size)
        if writer.isOpened():
            writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 100)
            return writer
    return cv2.VideoWriter(str(file), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*fourcc), fps, size)


def write_capture(
    path: str | os.PathLike,
    cameras: Sequence[Camera],
    frames_per_camera: Iterable[Iterable[np.ndarray]] | np.ndarray,
    fps: float,
    background: Sequence[np.ndarray] | None = None,
    subject_height: float | None = None,
    extra_toml: Mapping | None = None,
    truth: GroundTruth | Mapping | None = None,
    *,
    model: str | None = None,
    frame_range: tuple[int, int] | None = None,
    video_format: str = "avi",
    overwrite: bool = False,
) -> Path:
    """Write a capture folder that :meth:`Capture.open` reads back.

    Everything is written into ``PATH.partial`` and renamed to ``PATH`` at the
    end, so an interrupted write never leaves a half capture at ``PATH``.

    Parameters
    ----------
    path : str or os.PathLike
        The capture folder to create.
    cameras : sequence of Camera
        Written to ``calibration/Calib.toml``. Each camera's footage is named after
        it (``cam_01`` -> ``videos/cam01.avi``), or ``camXX`` with ``XX = i + 1``
        when the names give no unique file name.
    frames_per_camera : array or iterable
        ``(n_cams, n_frames, h, w, 3)`` uint8 BGR, or per camera an iterable of
        ``(h, w, 3)`` uint8 BGR images, at the camera's calibrated size. The
        iterables are consumed in turn, frame 0 of every camera, then frame 1, ...
        (generators are fine: nothing is held in memory).
    fps : float
        Frame rate (> 0); written to the videos and ``capture.toml``.
    background : sequence of np.ndarray, optional
        Per camera ``(h, w, 3)`` uint8 BGR clean plate -> ``background/camXX.png``.
    subject_height : float, optional
        Metres, -> ``capture.toml``.
    extra_toml : mapping, optional
        More ``capture.toml`` keys (scalars, arrays, nested tables), e.g. a
        synthetic capture's motion and seed; must not repeat fps, subject_height,
        model or frames.
    truth : GroundTruth or mapping with its fields, optional
        -> ``gt/joints.trc`` (and ``gt/poses.csv`` when it has poses).
    model : {"34dof", "31dof"}, optional
        -> ``capture.toml`` ``model``.
    frame_range : (int, int), optional
        -> ``capture.toml`` ``frames = [start, stop]``.
    video_format : {"avi", "mjpg", "mp4", "png"}
        ``"avi"``: FFV1 in .avi, lossless (default; falls back to MJPG with a
        warning where the OpenCV build lacks FFV1); ``"mjpg"``: MJPG .avi at
        quality 100 (lossy, a few grey levels); ``"mp4"``: mp4v .mp4 (lossy, a
        little more); ``"png"``: ``images/camXX/000000.png ...`` (lossless).
    overwrite : bool
        Replace an existing ``PATH``; otherwise an existing one is refused.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    CaptureError
        ``path`` exists and ``overwrite`` is false, or a video cannot be written.
    ValueError
        Inconsistent arguments (image sizes, camera counts, frame counts).
    """
    final = Path(path)
    cameras = list(cameras)
    if not cameras:
        raise ValueError("write_capture needs at least one camera")
    if video_format not in VIDEO_FORMATS:
        raise ValueError(f"video_format must be one of {', '.join(VIDEO_FORMATS)}, got {video_format!r}")
    fps = float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be > 0, got {fps}")
    if model is not None and model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    if final.exists() and not overwrite:
        raise CaptureError(f"{final}: already exists (pass overwrite=True / --force to replace it)")
    if final.exists() and not final.is_dir():
        raise CaptureError(f"{final}: exists and is not a folder")

    settings: dict = {"fps": fps}
    if subject_height is not None:
        settings["subject_height"] = float(subject_height)
    if model is not None:
        settings["model"] = model
    if frame_range is not None:
        settings["frames"] = [int(frame_range[0]), int(frame_range[1])]
    for key, value in dict(extra_toml or {}).items():
        if key in ("fps", "subject_height", "model", "frames"):
            raise ValueError(f"extra_toml must not set {key!r}: it has its own argument")
        settings[key] = value
    toml_text = "# Written by hmcpso_dist.capture.write_capture.\n" + _toml_dumps(settings)
    tomllib.loads(toml_text)  # our own writer's output must parse; a bug here is ours

    if isinstance(truth, Mapping):
        truth = GroundTruth(**truth)

    stems = _footage_stems(cameras)
    partial = final.with_name(final.name + ".partial")
    if partial.exists():
        shutil.rmtree(partial)  # the leftover of an interrupted write
    partial.mkdir(parents=True)
    try:
        (partial / "calibration").mkdir()
        write_calib_toml(partial / "calibration" / "Calib.toml", cameras)
        atomic_write_text(partial / "capture.toml", toml_text)
        n_frames = _write_footage(partial, cameras, stems, frames_per_camera, fps, video_format)
        if frame_range is not None and not 0 <= frame_range[0] < frame_range[1] <= n_frames:
            raise ValueError(f"frame_range {tuple(frame_range)} outside the {n_frames} frames written")
        if background is not None:
            background = list(background)
            if len(background) != len(cameras):
                raise ValueError(f"{len(background)} background images for {len(cameras)} cameras")
            (partial / "background").mkdir()
            for camera, stem, plate in zip(cameras, stems, background):
                plate = _check_image(plate, camera, "background")
                ok, png = cv2.imencode(".png", plate)
                atomic_write_bytes(partial / "background" / f"{stem}.png", png.tobytes())
        if truth is not None:
            (partial / "gt").mkdir()
            markers = np.asarray(truth.markers, dtype=np.float64)
            write_trc(partial / "gt" / "joints.trc", truth.marker_names, markers, fps,
                      frame_indices=truth.frame_indices)
            if truth.poses is not None:
                if truth.dof_names is None:
                    raise ValueError("GroundTruth.poses needs dof_names")
                poses = np.asarray(truth.poses, dtype=np.float64)
                indices = (np.arange(poses.shape[0]) if truth.frame_indices is None
                           else truth.frame_indices)
                write_poses_csv(partial / "gt" / "poses.csv", truth.dof_names, poses, indices, fps)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise

    if final.exists():
        old = final.with_name(final.name + ".old")
        if old.exists():
            shutil.rmtree(old)
        os.rename(final, old)
        os.rename(partial, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(partial, final)
    return final


def _footage_stems(cameras: Sequence[Camera]) -> list[str]:
    """File stems for the cameras' footage, e.g. ``cam01`` for a camera named ``cam_01``.

    The stem has the camera name's matching key (:func:`_natural_key`), so that
    :meth:`Capture.open` pairs each file with its own camera whatever the order of
    the calibration. Names without a usable, unique key get ``cam01, cam02, ...``
    in calibration order, which the reader then pairs in sorted order: the same.
    """
    stems = []
    for camera in cameras:
        key = _natural_key(camera.name)
        parts: list[str] = []
        for i, token in enumerate(key):
            if i and isinstance(token, int) == isinstance(key[i - 1], int):
                parts.append("_")  # two numbers or two words in a row stay apart
            parts.append(f"{token:02d}" if isinstance(token, int) else token)
        stems.append("".join(parts))
    keys = [_natural_key(stem) for stem in stems]
    if (all(keys) and len(set(keys)) == len(keys)
            and keys == [_natural_key(c.name) for c in cameras]):
        return stems
    width = max(2, len(str(len(cameras))))
    return [f"cam{i + 1:0{width}d}" for i in range(len(cameras))]


def _check_image(image, camera: Camera, what: str) -> np.ndarray:
    image = np.asarray(image)
    want = (camera.size[1], camera.size[0], 3)
    if image.dtype != np.uint8 or image.shape != want:
        raise ValueError(
            f"{what} for {camera.name} must be {want} uint8 BGR, got {image.shape} {image.dtype}"
        )
    return np.ascontiguousarray(image)


def _write_footage(folder: Path, cameras: list[Camera], stems: list[str],
                   frames_per_camera, fps: float, video_format: str) -> int:
    """Write every camera's frames, interleaved; returns the frame count."""
    if isinstance(frames_per_camera, np.ndarray):
        if frames_per_camera.ndim != 5:
            raise ValueError(
                f"frames array must be (n_cams, n_frames, h, w, 3), got {frames_per_camera.shape}"
            )
    streams = [iter(frames) for frames in frames_per_camera]
    if len(streams) != len(cameras):
        raise ValueError(f"frames for {len(streams)} cameras, but {len(cameras)} cameras")

    spec = VIDEO_FORMATS[video_format]
    writers: list = []
    files: list[Path] = []
    if spec is None:
        for stem in stems:
            (folder / "images" / stem).mkdir(parents=True)
            files.append(folder / "images" / stem)
    else:
        extension, fourcc = spec
        (folder / "videos").mkdir()
        for camera, stem in zip(cameras, stems):
            file = folder / "videos" / f"{stem}{extension}"
            writer = _open_writer(file, fourcc, fps, tuple(camera.size))
            if not writer.isOpened() and fourcc == "FFV1":
                log.warning("this OpenCV cannot write FFV1 video; writing MJPG (lossy) instead")
                fourcc = "MJPG"
                writer = _open_writer(file, fourcc, fps, tuple(camera.size))
            if not writer.isOpened():
                for w in writers:
                    w.release()
                raise CaptureError(f"{file}: this OpenCV cannot write {fourcc} video")
            writers.append(writer)
            files.append(file)

    n_frames = 0
    try:
        while True:
            images = []
            for camera, stream in zip(cameras, streams):
                images.append(next(stream, None))
            ended = [image is None for image in images]
            if all(ended):
                break
            if any(ended):
                short = [c.name for c, e in zip(cameras, ended) if e]
                raise ValueError(f"camera(s) {', '.join(short)} ran out of frames at frame {n_frames}")
            for c, (camera, image) in enumerate(zip(cameras, images)):
                image = _check_image(image, camera, f"frame {n_frames}")
                if writers:
                    writers[c].write(image)
                else:
                    ok, png = cv2.imencode(".png", image)
                    # Inside the .partial folder: the folder rename is the atomic step.
                    (files[c] / f"{n_frames:06d}.png").write_bytes(png.tobytes())
            n_frames += 1
    finally:
        for writer in writers:
            writer.release()
    if n_frames == 0:
        raise ValueError("no frames to write")
    for file in files if writers else []:
        # Check what was written can be read back (a codec that writes but does not decode).
        check = cv2.VideoCapture(str(file), cv2.CAP_FFMPEG)
        readable = check.isOpened() and check.read()[0]
        count = int(round(check.get(cv2.CAP_PROP_FRAME_COUNT))) if readable else 0
        check.release()
        if not readable or (count > 0 and count != n_frames):
            raise CaptureError(f"{file}: written, but reads back as {count} frames, not {n_frames}")
    return n_frames
