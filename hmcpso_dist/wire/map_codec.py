"""A frame's maps as they travel to the workers: each view's non-zero box, compressed.

Every worker needs the whole frame's silhouette and edge maps (docs/protocol.md,
"Maps on the wire"), but most of each map is zero: the silhouettes are cleared
outside the projected capture volume, and the edge map is the image's edges
AND the dilated silhouette (docs/method.md §3-4). So the master sends, for each
view, only the smallest box that holds all its non-zero pixels, with the box's
offset, and compresses it:

* ``"up-zlib"`` (the default): each row minus the row above, modulo 256 (PNG's
  "Up" filter), then zlib. The maps are smooth vertically (binary silhouettes;
  blurred edges), so the differences are mostly zero; on the real 4 x 1088x1920
  capture a frame's maps are about 260 KB this way against 16.7 MB in full, and
  on a 4 x 656x490 render about 55 KB against 2.6 MB (docs/benchmarks.md).
* ``"raw"``: the box's bytes as they are (for a fast link and a busy master).

The worker pastes each box into zeros, which gives the master's map back byte
for byte, so the poses do not depend on how the maps travelled.

The decoder trusts nothing in the message: sizes are bounded and must match
the worker's cameras, boxes must lie inside their maps, and a payload must
inflate to exactly its box (never more: a zlib bomb stops at the box's size).
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping, Sequence

import numpy as np

from hmcpso_dist.imaging.maps import FrameMaps

__all__ = ["MAP_CODECS", "DEFAULT_MAP_CODEC", "MAX_MAP_SIDE", "encode_frame_maps", "decode_frame_maps", "nonzero_box",
           "with_keypoints_encoded", "wire_nbytes"]

#: How a view's box may travel.
MAP_CODECS = ("up-zlib", "raw")
DEFAULT_MAP_CODEC = "up-zlib"
#: The longest image side a worker accepts, px (bounds what one frame may make it allocate).
MAX_MAP_SIDE = 16384
#: zlib level: 6 compresses the edge maps 10 % better than 1 at twice the time; both are
#: well under the maps' build time (docs/benchmarks.md, "Maps on the wire").
ZLIB_LEVEL = 6
#: The arrays that are per-view maps (the rest of a FrameMaps travels as it is).
_VIEW_PREFIXES = ("silhouette_", "edge_")


def _is_view(name: str) -> bool:
    return name.startswith(_VIEW_PREFIXES)


def nonzero_box(image: np.ndarray) -> tuple[int, int, int, int]:
    """The smallest box holding every non-zero pixel of ``image`` (h, w).

    Returns
    -------
    (top, left, height, width) : tuple of int
        ``(0, 0, 0, 0)`` for an image without a non-zero pixel.
    """
    rows = np.flatnonzero(image.any(axis=1))
    if rows.size == 0:
        return 0, 0, 0, 0
    cols = np.flatnonzero(image.any(axis=0))
    return int(rows[0]), int(cols[0]), int(rows[-1] - rows[0] + 1), int(cols[-1] - cols[0] + 1)


def _up_filter(box: np.ndarray) -> np.ndarray:
    """Each row minus the row above, modulo 256; the first row as it is. (h, w) uint8."""
    filtered = box.copy()
    np.subtract(box[1:], box[:-1], out=filtered[1:])  # uint8 arithmetic wraps modulo 256
    return filtered


def _undo_up_filter(filtered: np.ndarray) -> np.ndarray:
    """Inverse of :func:`_up_filter`: a running sum down the columns, modulo 256."""
    return np.cumsum(filtered, axis=0, dtype=np.uint8)


def encode_frame_maps(maps: FrameMaps, codec: str = DEFAULT_MAP_CODEC) -> tuple[dict, dict[str, np.ndarray]]:
    """The wire form of one frame's maps: :meth:`FrameMaps.to_buffers`, each view boxed and packed.

    Parameters
    ----------
    maps : FrameMaps
    codec : {"up-zlib", "raw"}

    Returns
    -------
    description : dict
        ``FrameMaps.to_buffers()``'s description with ``"wire": codec``; each view's
        entry keeps its full ``shape`` and gains ``"box": [top, left, height, width]``.
    arrays : dict of str to np.ndarray
        The views' packed boxes as uint8 (n,) arrays, the other arrays as they are.
    """
    if codec not in MAP_CODECS:
        raise ValueError(f"map codec {codec!r}: expected one of {', '.join(MAP_CODECS)}")
    description, arrays = maps.to_buffers()
    specs = []
    packed: dict[str, np.ndarray] = {}
    for spec in description["arrays"]:
        name = spec["name"]
        if not _is_view(name):
            specs.append(spec)
            packed[name] = arrays[name]
            continue
        top, left, height, width = nonzero_box(arrays[name])
        box = np.ascontiguousarray(arrays[name][top:top + height, left:left + width])
        payload = box.tobytes() if codec == "raw" else zlib.compress(_up_filter(box).tobytes(), ZLIB_LEVEL)
        specs.append({**spec, "box": [top, left, height, width]})
        packed[name] = np.frombuffer(payload, dtype=np.uint8)
    return {**description, "arrays": specs, "wire": codec}, packed


def with_keypoints_encoded(description: Mapping, arrays: Mapping[str, np.ndarray],
                           keypoints: np.ndarray) -> tuple[dict, dict[str, np.ndarray]]:
    """The wire form of encoded maps once they carry ``keypoints``, without packing the views again.

    The master's maps child encodes each frame's maps (it has no keypoints: they
    are the master's, chosen with the tracked body); the master adds the frame's
    keypoints here. The result is what :func:`encode_frame_maps` gives for the
    same maps with those keypoints, description and arrays alike.

    Parameters
    ----------
    description : mapping
        :func:`encode_frame_maps`' description of maps without keypoints.
    arrays : mapping of str to np.ndarray
    keypoints : np.ndarray, (n_cams, K, 3) float64
        As ``FrameMaps.keypoints`` holds them (already checked there).

    Returns
    -------
    (description, arrays) : tuple of dict
    """
    if any(spec.get("name") == "keypoints" for spec in description["arrays"]):
        raise ValueError("maps: the encoding already carries keypoints")
    points = np.ascontiguousarray(keypoints)
    spec = {"name": "keypoints", "dtype": points.dtype.str, "shape": list(points.shape)}
    return {**description, "arrays": [*description["arrays"], spec]}, {**arrays, "keypoints": points}


def _checked_box(name: str, spec: Mapping, image_size: tuple[int, int] | None) -> tuple[tuple[int, int], list[int]]:
    shape, box = spec.get("shape"), spec.get("box")
    if (not isinstance(shape, list) or len(shape) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and 0 < v <= MAX_MAP_SIDE for v in shape)):
        raise ValueError(f"map {name!r}: shape {shape!r} is not two sides of 1-{MAX_MAP_SIDE} px")
    if spec.get("dtype") != "|u1":
        raise ValueError(f"map {name!r}: dtype {spec.get('dtype')!r}, expected uint8")
    if image_size is not None and tuple(shape) != tuple(image_size):
        raise ValueError(f"map {name!r}: {shape[1]}x{shape[0]} px, its camera is {image_size[1]}x{image_size[0]}")
    if (not isinstance(box, list) or len(box) != 4
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in box)):
        raise ValueError(f"map {name!r}: box {box!r} is not four non-negative integers")
    top, left, height, width = box
    if top + height > shape[0] or left + width > shape[1]:
        raise ValueError(f"map {name!r}: box {box} reaches outside its {shape[1]}x{shape[0]} px map")
    return (shape[0], shape[1]), box


def _inflate(name: str, payload: np.ndarray, codec: str, size: int) -> np.ndarray:
    """A view's box bytes from its payload: exactly ``size`` bytes, or ValueError."""
    if payload.dtype != np.uint8 or payload.ndim != 1:
        raise ValueError(f"map {name!r}: payload is {payload.dtype} {payload.shape}, expected uint8 bytes")
    if codec == "raw":
        data = payload.tobytes()
    else:
        inflater = zlib.decompressobj()
        try:
            data = inflater.decompress(payload.tobytes(), size)
        except zlib.error as exc:
            raise ValueError(f"map {name!r}: payload does not inflate ({exc})") from None
        if not inflater.eof or inflater.unconsumed_tail or inflater.unused_data:
            raise ValueError(f"map {name!r}: payload inflates to more than its {size}-byte box, or is cut short")
    if len(data) != size:
        raise ValueError(f"map {name!r}: payload holds {len(data)} bytes, its box {size}")
    return np.frombuffer(data, dtype=np.uint8)


def decode_frame_maps(description: Mapping, arrays: Mapping[str, np.ndarray],
                      image_sizes: Sequence[tuple[int, int]] | None = None) -> FrameMaps:
    """A FrameMaps from :func:`encode_frame_maps`' output, equal byte for byte to the one encoded.

    Parameters
    ----------
    description : mapping
    arrays : mapping of str to np.ndarray
    image_sizes : sequence of (height, width), optional
        The receiving side's cameras, in order: every view must have its camera's size.

    Raises
    ------
    ValueError
        Anything in the message that is not a well-formed encoding: one line naming the array.
    """
    codec = description.get("wire")
    if codec not in MAP_CODECS:
        raise ValueError(f"maps: wire codec {codec!r}, expected one of {', '.join(MAP_CODECS)}")
    specs = description.get("arrays")
    if not isinstance(specs, list) or not all(isinstance(s, Mapping) for s in specs):
        raise ValueError("maps: 'arrays' is not a list of array descriptions")
    views = [s for s in specs if _is_view(str(s.get("name")))]
    if image_sizes is not None and len(views) != 2 * len(image_sizes):
        raise ValueError(f"maps: {len(views)} views for {len(image_sizes)} cameras")
    plain_specs = []
    rebuilt: dict[str, np.ndarray] = {}
    for spec in specs:
        name = str(spec.get("name"))
        if name not in arrays:
            raise ValueError(f"maps: array {name!r} is missing")
        if not _is_view(name):
            plain_specs.append(spec)
            rebuilt[name] = arrays[name]
            continue
        suffix = name.rsplit("_", 1)[1]
        camera = int(suffix) if suffix.isdigit() else -1
        size = None
        if image_sizes is not None:
            if not 0 <= camera < len(image_sizes):
                raise ValueError(f"maps: view {name!r} names no camera of this run")
            size = tuple(image_sizes[camera])
        shape, (top, left, height, width) = _checked_box(name, spec, size)
        box = _inflate(name, np.asarray(arrays[name]), codec, height * width).reshape(height, width)
        image = np.zeros(shape, dtype=np.uint8)
        image[top:top + height, left:left + width] = box if codec == "raw" else _undo_up_filter(box)
        plain_specs.append({k: v for k, v in spec.items() if k != "box"})
        rebuilt[name] = image
    plain = {k: v for k, v in description.items() if k != "wire"}
    return FrameMaps.from_buffers({**plain, "arrays": plain_specs}, rebuilt)


def wire_nbytes(arrays: Mapping[str, np.ndarray]) -> int:
    """Bytes of array data one frame message carries (the msgpack header aside)."""
    return sum(int(np.asarray(a).nbytes) for a in arrays.values())
