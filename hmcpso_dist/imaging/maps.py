"""One frame's image evidence for the fitness: silhouettes and edge maps (docs/method.md §3-4).

:class:`MapBuilder` holds a capture's background models (learned once) and
turns a frame's images into a :class:`FrameMaps`; the pieces live in
:mod:`hmcpso_dist.imaging`:

========================  ==========================================================
step                      module
========================  ==========================================================
eq 11 background test     :mod:`~hmcpso_dist.imaging.background` (plates),
                          :mod:`~hmcpso_dist.imaging.learned` (no plates)
eq 12 shadows             :mod:`~hmcpso_dist.imaging.shadows`
capture volume            :mod:`~hmcpso_dist.imaging.volume`
morphology, components    :mod:`~hmcpso_dist.imaging.silhouette`
§4 edge map               :mod:`~hmcpso_dist.imaging.edges`
========================  ==========================================================

Per view: divide the frame by its global light gain against the background;
foreground = eq 11 inside the projected capture volume, minus the eq-12
shadows; refine (opening, closing, components near the largest, small holes
filled); the edge map of the raw image masked by the dilated silhouette; a
fixed-size subsample of the silhouette's pixels for the bidirectional term.

The subtraction runs at a working resolution (the long side's rule, or the
subject's size in the view: :mod:`~hmcpso_dist.imaging.working_scale`) and only around the
volume's image (:mod:`~hmcpso_dist.imaging.subtraction`); the silhouette and
the edge map come back at the camera's size, computed only in the
silhouette's bounding box. The cameras of a frame are built in a few threads
(OpenCV releases the GIL); the maps do not depend on how many.

A :class:`FrameMaps` travels to the workers as raw buffers
(:meth:`FrameMaps.to_buffers` / :meth:`FrameMaps.from_buffers`), never pickled.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from hmcpso_dist._util.threads import map_in_threads
from hmcpso_dist.imaging.background import WORK_LONG_SIDE, BackgroundModel, background_from_plates
from hmcpso_dist.imaging.capture_backgrounds import learned_backgrounds
from hmcpso_dist.imaging.edges import PB_KERNEL, edge_map
from hmcpso_dist.imaging.learned import learn_backgrounds
from hmcpso_dist.imaging.map_scales import DEFAULT_MAP_SCALE, MAP_SCALES
from hmcpso_dist.imaging.person_masks import DEFAULT_SILHOUETTES, check_silhouette_source, person_silhouette
from hmcpso_dist.imaging.shadows import ShadowParams
from hmcpso_dist.imaging.silhouette import FILL_HOLES_LEARNED, RefineParams
from hmcpso_dist.imaging.subtraction import PreparedBackground, subtracted_silhouette
from hmcpso_dist.imaging.volume import CaptureVolume, volume_mask
from hmcpso_dist.imaging.working_scale import full_silhouette_and_box, silhouette_factors, working_factors

# The fitness defines the bidirectional term's foreground sample; the builder draws it once per frame.
from hmcpso_dist.likelihood.inputs import FG_SAMPLES, pick_points
from hmcpso_dist.likelihood.keypoint_term import check_keypoints

__all__ = ["FRAME_MAPS_VERSION", "FrameMaps", "MapParams", "MapBuilder"]

#: ``description["version"]`` of :meth:`FrameMaps.to_buffers`.
FRAME_MAPS_VERSION = 1


# --------------------------------------------------------------------------- FrameMaps


def _frozen(a: np.ndarray) -> np.ndarray:
    if a.flags.writeable and a.base is None:
        a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class FrameMaps:
    """One frame's silhouette and edge maps of every camera, plus what the fitness precomputes.

    Attributes
    ----------
    frame : int
        Capture frame index.
    camera_names : tuple of str, (n_cams,)
    silhouettes : tuple of np.ndarray, (h_c, w_c) uint8 each
        Foreground levels, value = level / 255 (0 or 255 here: binary maps).
    edges : tuple of np.ndarray, (h_c, w_c) uint8 each
        §4 edge map levels, value = level / 255 in [0, 1] (255 on the view's strongest edge).
    fg_points : np.ndarray, (n_cams, k, 2) int32
        Per camera up to ``k`` foreground pixels ``(u, v)`` (column, row), evenly
        spread in raster order (:func:`~hmcpso_dist.likelihood.inputs.subsample_points`), sorted by v then u;
        rows from ``fg_counts[c]`` on are padding (-1).
    fg_counts : np.ndarray, (n_cams,) int32
        Valid rows of ``fg_points`` per camera: ``min(k, fg_pixels[c])``.
    fg_pixels : np.ndarray, (n_cams,) int64
        Foreground pixels per camera.
    build_ms : float
        Wall time of :meth:`MapBuilder.build` for this frame, ms (0 when unknown).
    keypoints : np.ndarray, (n_cams, K, 3) float64, or None
        The frame's 2D keypoints (x, y px, confidence; the layout of
        :mod:`hmcpso_dist.likelihood.keypoint_term`), when the run has them; they
        travel to the workers with the maps. Checked here
        (:func:`~hmcpso_dist.likelihood.keypoint_term.check_keypoints`).
    """

    frame: int
    camera_names: tuple[str, ...]
    silhouettes: tuple[np.ndarray, ...]
    edges: tuple[np.ndarray, ...]
    fg_points: np.ndarray
    fg_counts: np.ndarray
    fg_pixels: np.ndarray
    build_ms: float = 0.0
    keypoints: np.ndarray | None = None

    def __post_init__(self):
        n = len(self.camera_names)
        if self.keypoints is not None:
            object.__setattr__(self, "keypoints", check_keypoints(self.keypoints, n, "FrameMaps keypoints"))
        if not (len(self.silhouettes) == len(self.edges) == n):
            raise ValueError(f"{n} cameras but {len(self.silhouettes)} silhouettes and {len(self.edges)} edge maps")
        for c, (s, e) in enumerate(zip(self.silhouettes, self.edges)):
            if s.dtype != np.uint8 or e.dtype != np.uint8 or s.ndim != 2 or s.shape != e.shape:
                raise ValueError(f"camera {c}: silhouette {s.shape} {s.dtype} and edge map {e.shape} {e.dtype} "
                                 "must be the same (h, w) uint8")
        if self.fg_points.dtype != np.int32 or self.fg_points.ndim != 3 or self.fg_points.shape[::2] != (n, 2):
            raise ValueError(f"fg_points must be ({n}, k, 2) int32, got {self.fg_points.shape} {self.fg_points.dtype}")
        if self.fg_counts.shape != (n,) or self.fg_pixels.shape != (n,):
            raise ValueError(f"fg_counts and fg_pixels must be ({n},)")
        if np.any(self.fg_counts < 0) or np.any(self.fg_counts > self.fg_points.shape[1]):
            raise ValueError("fg_counts must lie in [0, k]")

    # ----------------------------------------------------------------- views

    @property
    def n_cameras(self) -> int:
        return len(self.camera_names)

    @property
    def sizes(self) -> np.ndarray:
        """(n_cams, 2) int64: ``(width, height)`` of each camera's maps, px."""
        return np.array([[s.shape[1], s.shape[0]] for s in self.silhouettes], dtype=np.int64)

    @property
    def fg_samples(self) -> int:
        """``k``: the subsample's capacity per camera."""
        return int(self.fg_points.shape[1])

    def foreground_points(self, c: int) -> np.ndarray:
        """(fg_counts[c], 2) float64: camera ``c``'s foreground subsample ``(u, v)``, px."""
        return self.fg_points[c, : int(self.fg_counts[c])].astype(np.float64)

    def point_lists(self) -> list[np.ndarray]:
        """Every camera's :meth:`foreground_points` (the ``fg_points`` argument of
        ``FitnessMaps.from_arrays``)."""
        return [self.foreground_points(c) for c in range(self.n_cameras)]

    @property
    def nbytes(self) -> int:
        """Bytes of all arrays (what :meth:`to_buffers` sends)."""
        return sum(a.nbytes for a in self._named_arrays().values())

    # ----------------------------------------------------------------- wire form

    def _named_arrays(self) -> dict[str, np.ndarray]:
        arrays = {}
        for c in range(self.n_cameras):
            arrays[f"silhouette_{c}"] = self.silhouettes[c]
            arrays[f"edge_{c}"] = self.edges[c]
        arrays["fg_points"] = self.fg_points
        arrays["fg_counts"] = self.fg_counts
        arrays["fg_pixels"] = self.fg_pixels
        if self.keypoints is not None:
            arrays["keypoints"] = self.keypoints
        return arrays

    def to_buffers(self) -> tuple[dict, dict[str, np.ndarray]]:
        """The wire form: a small description and the raw arrays (no copies).

        Returns
        -------
        description : dict
            Plain data (msgpack-able): ``type`` ("FrameMaps"), ``version``,
            ``frame``, ``cameras`` (names), ``build_ms``, and ``arrays``: one
            ``{"name", "dtype", "shape"}`` per array, in order.
        arrays : dict of str to np.ndarray
            The arrays by name, in the description's order, C-contiguous,
            little-endian (``silhouette_<c>``, ``edge_<c>`` per camera, then
            ``fg_points``, ``fg_counts``, ``fg_pixels``, and ``keypoints`` when the frame has
            them). ``list(arrays.values())``
            is the list of buffers; ``from_buffers`` takes either form.
        """
        arrays = {name: np.ascontiguousarray(a) for name, a in self._named_arrays().items()}
        description = {
            "type": "FrameMaps",
            "version": FRAME_MAPS_VERSION,
            "frame": int(self.frame),
            "cameras": list(self.camera_names),
            "build_ms": float(self.build_ms),
            "arrays": [{"name": n, "dtype": a.dtype.str, "shape": list(a.shape)} for n, a in arrays.items()],
        }
        return description, arrays

    @classmethod
    def from_buffers(cls, description: Mapping, arrays: Mapping[str, np.ndarray] | Sequence[np.ndarray]) -> FrameMaps:
        """Rebuild from :meth:`to_buffers`' output (the arrays are used as they are: zero-copy).

        Parameters
        ----------
        description : mapping
        arrays : mapping of name to array, or sequence of arrays in the description's order
            Extra names in a mapping are ignored.

        Raises
        ------
        ValueError
            The description is not a FrameMaps of this version, or an array is
            missing or has another dtype or shape than described.
        """
        if description.get("type") != "FrameMaps" or description.get("version") != FRAME_MAPS_VERSION:
            raise ValueError(f"not a version-{FRAME_MAPS_VERSION} FrameMaps description: "
                             f"type {description.get('type')!r}, version {description.get('version')!r}")
        specs = list(description.get("arrays", []))
        if not isinstance(arrays, Mapping):
            arrays = list(arrays)
            if len(arrays) != len(specs):
                raise ValueError(f"{len(arrays)} buffers for {len(specs)} described arrays")
            arrays = {spec["name"]: a for spec, a in zip(specs, arrays)}
        got = {}
        for spec in specs:
            name = spec["name"]
            if name not in arrays:
                raise ValueError(f"FrameMaps array {name!r} is missing")
            a = np.asarray(arrays[name])
            if a.dtype != np.dtype(spec["dtype"]) or list(a.shape) != list(spec["shape"]):
                raise ValueError(f"FrameMaps array {name!r} is {a.dtype.str} {list(a.shape)}, "
                                 f"described {spec['dtype']} {list(spec['shape'])}")
            got[name] = a
        names = [str(n) for n in description.get("cameras", [])]
        try:
            return cls(
                frame=int(description["frame"]),
                camera_names=tuple(names),
                silhouettes=tuple(got[f"silhouette_{c}"] for c in range(len(names))),
                edges=tuple(got[f"edge_{c}"] for c in range(len(names))),
                fg_points=got["fg_points"],
                fg_counts=got["fg_counts"],
                fg_pixels=got["fg_pixels"],
                build_ms=float(description.get("build_ms", 0.0)),
                keypoints=got.get("keypoints"),
            )
        except KeyError as exc:
            raise ValueError(f"FrameMaps description lacks {exc}") from None


# --------------------------------------------------------------------------- building


@dataclass(frozen=True)
class MapParams:
    """Everything :class:`MapBuilder` does to a view, with the defaults of docs/method.md §3-4.

    Attributes
    ----------
    delta : float or tuple of float
        Eq 11 risk factor, for all cameras or one per camera (see
        :class:`~hmcpso_dist.imaging.background.BackgroundModel`).
    gain : {"field", "global", "none"}
        Divide each frame by its light gain against the background first: a
        smooth per-pixel field (:func:`~hmcpso_dist.imaging.background.gain_field`),
        one global factor, or not at all.
    use_volume : bool
        Clear foreground outside the projected capture volume.
    shadows : ShadowParams
        Eq 12 (``enabled=False`` to keep shadows).
    refine : RefineParams
    edge_dilate_px : int
        §4: silhouette dilation before the AND, px.
    edge_sigma : float or None
        §4 blur: None = [PB]'s 7-tap kernel (sigma ~4 px); a number = a full Gaussian of that sigma.
    fg_samples : int
        ``k`` of :attr:`FrameMaps.fg_points`.
    n_learn : int
        Frames sampled to learn a background without plates (at most 255).
    work_long_side : int
        The foreground test, shadows and refinement run at the working
        resolution (long side at most this, an integer reduction); the
        silhouette is scaled back up to the camera's size and the edge map is
        made at full size.
    work_volume_px : int or None
        And reduced further while the capture volume's height in the view stays
        at least this many px (:mod:`~hmcpso_dist.imaging.working_scale`; None, the
        default: the long side's rule alone). Read when the
        backgrounds are made (:meth:`MapBuilder.from_capture` and the other
        constructors): a builder takes the factor its backgrounds were made at.
    silhouettes : {"subtracted", "learned", "joined"}
        Where a view's silhouette comes from when the frame has a person mask for it
        (:mod:`~hmcpso_dist.imaging.person_masks`); without one, always the subtraction.
    """

    delta: float | tuple[float, ...] = 1.0
    gain: str = "field"
    use_volume: bool = True
    shadows: ShadowParams = field(default_factory=ShadowParams)
    refine: RefineParams = field(default_factory=RefineParams)
    edge_dilate_px: int = 5
    edge_sigma: float | None = None
    fg_samples: int = FG_SAMPLES
    n_learn: int = 50
    work_long_side: int = WORK_LONG_SIDE
    work_volume_px: int | None = MAP_SCALES[DEFAULT_MAP_SCALE]
    silhouettes: str = DEFAULT_SILHOUETTES

    def __post_init__(self):
        check_silhouette_source(self.silhouettes)

    def work_factors(self, cameras, volume: CaptureVolume | None = None) -> list[int]:
        """Each camera's working-resolution factor for a subject in ``volume`` (default: the cameras')."""
        return working_factors(cameras, volume, self.work_long_side, self.work_volume_px)

    def deltas(self, n_cams: int) -> list[float]:
        """The risk factor of each camera."""
        d = [float(self.delta)] * n_cams if np.ndim(self.delta) == 0 else [float(v) for v in self.delta]
        if len(d) != n_cams:
            raise ValueError(f"{len(d)} risk factors for {n_cams} cameras")
        return d


class MapBuilder:
    """Builds :class:`FrameMaps` for one capture's cameras.

    Parameters
    ----------
    cameras : sequence of Camera
    backgrounds : sequence of BackgroundModel
        One per camera, at its working resolution: the calibrated size reduced by
        an integer factor (:meth:`MapParams.work_factors` for the constructors below).
    volume : CaptureVolume, optional
        The box the subject is in (default :meth:`CaptureVolume.from_cameras`:
        2.5 x 2.5 x 2.2 m on the floor below the point nearest to every optical
        axis). For the first frame the tracker keeps the default or passes
        ``CaptureVolume.around`` the intersection of the silhouette rays; later it
        moves the box with :meth:`set_volume` (``CaptureVolume.around`` the tracked
        root). ``set_volume(None)`` or ``MapParams(use_volume=False)``: no volume.
    params : MapParams
    threads : int or None
        Cameras built at once (None: one per usable core; 1: serially); the attribute
        :attr:`threads` may be changed between builds.

    Attributes
    ----------
    factors : list of int
        Each camera's working-resolution factor (that of its background).
    last_timings : dict of str to float
        ms spent per step in the last :meth:`build`, summed over cameras (with
        threads, more than the wall time ``total``).
    """

    def __init__(self, cameras, backgrounds: Sequence[BackgroundModel], volume: CaptureVolume | None = None,
                 params: MapParams | None = None, threads: int | None = None):
        self.cameras = list(cameras)
        self.params = params or MapParams()
        self.threads = threads
        if len(backgrounds) != len(self.cameras):
            raise ValueError(f"{len(backgrounds)} background models for {len(self.cameras)} cameras")
        deltas = self.params.deltas(len(self.cameras))
        self.factors = silhouette_factors(self.cameras, [bg.shape for bg in backgrounds])
        self.backgrounds = [bg if bg.delta == d else bg.with_delta(d) for bg, d in zip(backgrounds, deltas)]
        self._prepared = [PreparedBackground.of(bg) for bg in self.backgrounds]
        # fill_holes=None: fill the holes a learned background leaves, not those of plates.
        r = self.params.refine
        self._refine = [r if r.fill_holes is not None else
                        replace(r, fill_holes=FILL_HOLES_LEARNED if bg.source == "learned" else 0.0)
                        for bg in self.backgrounds]
        self._masks: list[np.ndarray | None] = []
        self._rois: list[tuple[slice, slice] | None] = []
        self._floors: list[np.ndarray | None] = []
        self.volume = None
        self.set_volume(volume if volume is not None else CaptureVolume.from_cameras(self.cameras))
        self.last_timings: dict[str, float] = {}

    # ----------------------------------------------------------------- construction

    @classmethod
    def from_plates(cls, cameras, plates, volume: CaptureVolume | None = None,
                    params: MapParams | None = None, threads: int | None = None) -> MapBuilder:
        """A builder from clean plates: ``plates[c]`` is one image or a list of images of camera c.

        The working resolutions are :meth:`MapParams.work_factors` for ``volume``.
        """
        params = params or MapParams()
        per_cam = [[p] if isinstance(p, np.ndarray) else list(p) for p in plates]
        factors = params.work_factors(cameras, volume)
        models = map_in_threads(lambda c: background_from_plates(per_cam[c], params.deltas(len(per_cam))[c],
                                                                 factor=factors[c]), range(len(per_cam)), threads)
        return cls(cameras, models, volume, params, threads)

    @classmethod
    def from_frames(cls, cameras, frames, volume: CaptureVolume | None = None,
                    params: MapParams | None = None, threads: int | None = None) -> MapBuilder:
        """A builder whose backgrounds are learned from sample frames: an iterable of
        per-camera image lists (:func:`~hmcpso_dist.imaging.learned.learn_backgrounds`)."""
        params = params or MapParams()
        models = learn_backgrounds(frames, delta=params.deltas(len(cameras)),
                                   factors=params.work_factors(cameras, volume), threads=threads)
        return cls(cameras, models, volume, params, threads)

    @classmethod
    def from_capture(cls, capture, volume: CaptureVolume | None = None, params: MapParams | None = None,
                     use_plates: bool = True, threads: int | None = None) -> MapBuilder:
        """A builder for a :class:`~hmcpso_dist.capture.reader.Capture`: its plates, or a background learned once.

        Without plates (or with ``use_plates=False``), ``params.n_learn`` frames
        spread over the whole footage are read once, in increasing order, to
        learn the backgrounds: each camera's decoded, reduced and learned in a
        thread of its own (up to ``threads``), as the cameras' videos are
        independent files. The models are learned once per open capture
        (:mod:`hmcpso_dist.imaging.capture_backgrounds`): a second builder of the same
        capture and settings gets them at once.
        """
        params = params or MapParams()
        if use_plates and capture.background is not None:
            return cls.from_plates(capture.cameras, capture.background, volume, params, threads)
        models = learned_backgrounds(capture, params.work_factors(capture.cameras, volume),
                                     params.deltas(len(capture.cameras)), params.n_learn, threads)
        return cls(capture.cameras, models, volume, params, threads)

    # ----------------------------------------------------------------- volume

    def set_volume(self, volume: CaptureVolume | None) -> None:
        """Use another capture volume (None: none, every pixel may be foreground).

        Also sets the floor slab whose image the shadow test is limited to
        (``params.shadows.floor_only``): the bottom ``floor_height_m`` of the box.
        Without a volume, shadows are tested everywhere.
        """
        self.volume = volume
        self._masks, self._rois, self._floors = [], [], []
        sp = self.params.shadows
        floor = None
        if volume is not None and sp.floor_only:
            (x, y, z), (hx, hy, hz) = volume.centre, volume.half_extents
            slab = min(sp.floor_height_m, 2 * hz) / 2
            floor = CaptureVolume((x, y, z - hz + slab), (hx, hy, slab))
        for cam, bg in zip(self.cameras, self.backgrounds):
            shape = bg.shape
            self._floors.append(volume_mask(cam, floor, shape=shape) if floor is not None else None)
            if volume is None or not self.params.use_volume:
                self._masks.append(None)
                self._rois.append(None)
                continue
            mask = volume_mask(cam, volume, shape=shape)
            self._masks.append(mask)
            rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
            self._rois.append((slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)) if rows.size
                              else (slice(0, 0), slice(0, 0)))

    def volume_mask(self, c: int) -> np.ndarray | None:
        """(h', w') bool at the working resolution: camera c's image of the capture volume (None: no volume)."""
        return self._masks[c]

    # ----------------------------------------------------------------- one view

    def view(self, c: int, image: np.ndarray, stages: bool = False,
             mask: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Camera ``c``'s maps from its image.

        Parameters
        ----------
        c : int
        image : np.ndarray, (h, w, 3) uint8 BGR
            At the camera's calibrated size.
        stages : bool
            Also return the intermediate masks (for the debug view).
        mask : np.ndarray, (h, w) bool, optional
            The view's learned person mask; used as ``params.silhouettes`` says
            (ignored for "subtracted"; without it the silhouette is the subtraction's).

        Returns
        -------
        dict
            ``silhouette`` and ``edge``: (h, w) uint8 levels; with ``stages``,
            also, at the working resolution (h', w'): ``foreground`` (eq 11),
            ``shadow`` (eq 12), ``volume`` (bool masks) and ``gain`` (a 0-d or
            (h', w') float32 array). Its step times are added to :attr:`last_timings`.
        """
        out, timings, _ = self._view(c, image, stages, mask)
        for key, ms in timings.items():
            self.last_timings[key] = self.last_timings.get(key, 0.0) + ms
        return out

    def _view(self, c: int, image: np.ndarray, stages: bool,
              mask: np.ndarray | None) -> tuple[dict[str, np.ndarray], dict[str, float], tuple | None]:
        """:meth:`view`, its step times (ms) and the silhouette's bounding box ``(x, y, w, h)`` where it
        is known without a search (None otherwise); touches no state: the cameras run in threads."""
        image = np.asarray(image)
        cam = self.cameras[c]
        full = (int(cam.size[1]), int(cam.size[0]))
        if image.shape != full + (3,) or image.dtype != np.uint8:
            raise ValueError(f"camera {cam.name}: image must be {full + (3,)} uint8, got {image.shape} {image.dtype}")
        source = self.params.silhouettes
        if mask is not None and source != "subtracted":
            if np.shape(mask) != full:
                raise ValueError(f"camera {cam.name}: person mask must be {full}, got {np.shape(mask)}")
        else:
            mask = None
        clock = time.perf_counter
        out, sil, timings, box = {}, None, {}, None
        if mask is None or source != "learned" or stages:  # "learned" with a mask needs no subtraction
            out, timings = subtracted_silhouette(image, self._prepared[c], self.factors[c], self._rois[c],
                                                 self._masks[c], self._floors[c], self.params.gain,
                                                 self.params.shadows, self._refine[c], stages)
            t0 = clock()
            # Back to full size: bilinear then threshold at half, a smoother outline than repeating pixels.
            sil, box = full_silhouette_and_box(out.pop("silhouette"), self.factors[c], full)
            timings["refine"] += 1e3 * (clock() - t0)
        t0 = clock()
        if mask is not None:
            # The capture volume clears the mask as it clears the subtraction: its working-resolution
            # image, scaled up.
            volume = self._masks[c]
            sil = person_silhouette(mask, None if volume is None else _mask_resized_to(volume, full), source, sil)
            box = None
            timings["masks"] = 1e3 * (clock() - t0)
            t0 = clock()
        edge = edge_map(image, sil, self.params.edge_dilate_px, PB_KERNEL, self.params.edge_sigma, box=box)
        timings["edges"] = 1e3 * (clock() - t0)
        return {**(out if stages else {}), "silhouette": sil, "edge": edge}, timings, box

    # ----------------------------------------------------------------- one frame

    def build(self, frame_index: int, images: Sequence[np.ndarray],
              masks: Sequence[np.ndarray | None] | None = None) -> FrameMaps:
        """One frame's :class:`FrameMaps`.

        Parameters
        ----------
        frame_index : int
        images : sequence of np.ndarray, (h_c, w_c, 3) uint8 BGR
            One per camera, at the calibrated sizes (``Capture.frame``).
        masks : sequence of (np.ndarray (h_c, w_c) bool or None), optional
            The frame's learned person masks, one per camera, None where a view has
            none (``CaptureMasks.frame``); see :meth:`view`.

        Returns
        -------
        FrameMaps
            With ``build_ms`` set; :attr:`last_timings` holds the split.
        """
        started = time.perf_counter()
        if len(images) != len(self.cameras):
            raise ValueError(f"{len(images)} images for {len(self.cameras)} cameras")
        if masks is not None and len(masks) != len(self.cameras):
            raise ValueError(f"{len(masks)} person masks for {len(self.cameras)} cameras")
        k = int(self.params.fg_samples)

        def one_view(c: int):
            maps, timings, box = self._view(c, images[c], False, None if masks is None else masks[c])
            return maps, timings, _foreground_sample(maps["silhouette"], k, box)

        views = map_in_threads(one_view, range(len(self.cameras)), self.threads)
        points = np.full((len(self.cameras), k, 2), -1, np.int32)
        counts = np.zeros(len(self.cameras), np.int32)
        pixels = np.zeros(len(self.cameras), np.int64)
        self.last_timings = {}
        for c, (_, timings, (pts, n)) in enumerate(views):
            for key, ms in timings.items():
                self.last_timings[key] = self.last_timings.get(key, 0.0) + ms
            points[c, : len(pts)] = pts
            counts[c] = len(pts)
            pixels[c] = n
        ms = 1e3 * (time.perf_counter() - started)
        self.last_timings["total"] = ms
        return FrameMaps(frame=int(frame_index), camera_names=tuple(cam.name for cam in self.cameras),
                         silhouettes=tuple(_frozen(v["silhouette"]) for v, _, _ in views),
                         edges=tuple(_frozen(v["edge"]) for v, _, _ in views), fg_points=_frozen(points),
                         fg_counts=_frozen(counts), fg_pixels=_frozen(pixels), build_ms=ms)


def _foreground_sample(silhouette: np.ndarray, k: int, box: tuple | None = None) -> tuple[np.ndarray, int]:
    """:func:`~hmcpso_dist.likelihood.inputs.subsample_points` of a 0 / 255 silhouette, looked for in its
    bounding box ``box`` (x, y, w, h; None: found here) only: the same points (the box holds every
    foreground pixel, in the same raster order; in a 0 / 255 map, nonzero is >= 128)."""
    x, y, w, h = cv2.boundingRect(silhouette) if box is None else box
    pts, n = pick_points(np.flatnonzero(silhouette[y:y + h, x:x + w]), w, k)
    pts += np.array([x, y], np.int32)
    return pts, n


def _mask_resized_to(mask: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A bool mask resized (nearest) to ``shape`` (h, w)."""
    if mask.shape == shape:
        return mask
    return cv2.resize(mask.astype(np.uint8), shape[::-1], interpolation=cv2.INTER_NEAREST) > 0
