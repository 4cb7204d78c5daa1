"""Files that leave the tracker: atomic writes, TRC marker files, pose CSV files.

TRC files follow Pose2Sim's convention (docs/formats.md, "TRC styles") so that
Pose2Sim and OpenSim users can open ours and we can read theirs:

* metres, Y up: a TRC row ``(X, Y, Z)`` is the world point ``(x, y, z) = (Z, X, Y)``
  (the world frame is the calibration's, Z up);
* the five header lines are exactly Pose2Sim's (``PathFileType``, the key line,
  the value line, the marker-name line with three tabs after every name, the
  ``X1 Y1 Z1 ...`` line), data from line 6 on (OpenSim's ``TRCFileAdapter``
  reads data from line 6 as well);
* a missing value is an empty cell.

Frame numbering (``TRC_STYLES``), for capture frame index ``k`` (0 = the
capture's first frame) and ``OrigDataStartFrame`` = the first row's ``k``:

==================  ==========  ================  ===================================
style               ``Frame#``  ``Time``          who writes it
==================  ==========  ================  ===================================
``pose2sim``        ``k``       ``k / fps``       Pose2Sim 0.10 (our default)
``pose2sim-0.8``    ``k + 1``   ``(k + 1) / fps`` Pose2Sim 0.8 (the demo's reference)
(read only)         ``k + 1``   ``k / fps``       hmcpso before 0.2
==================  ==========  ================  ===================================

So a time-aligned signal (force plates, EMG) lines up with the style its own
software wrote. :func:`read_trc` reads all three: the first row's ``Frame#``
minus ``OrigDataStartFrame`` (0 or 1) says whether ``Frame#`` counts from 0 or
from 1, and :attr:`TrcData.frame_indices` are capture frame indices either way.

Pose CSV files (``poses.csv`` of a result, ``gt/poses.csv`` of a capture) hold
``frame,time,<dof names...>``; floats are written with ``repr``, the shortest
text that reads back as the same float64, so a round trip is bit-exact.

Every write goes through :func:`atomic_write_bytes`: a temporary file in the
same folder, flushed and fsynced, then ``os.replace`` -- an interrupted run never
leaves a half-written file behind.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from hmcpso_dist.errors import ResultError

log = logging.getLogger(__name__)

__all__ = [
    "TRC_STYLES",
    "TrcData",
    "atomic_write_bytes",
    "atomic_write_text",
    "read_poses_csv",
    "read_trc",
    "write_poses_csv",
    "write_trc",
]

#: TRC frame-numbering styles :func:`write_trc` writes: name -> (Frame# of frame index 0,
#: Time of frame index 0 in frames). See the module docstring.
TRC_STYLES: dict[str, tuple[int, int]] = {"pose2sim": (0, 0), "pose2sim-0.8": (1, 1)}
DEFAULT_TRC_STYLE = "pose2sim"

# Units a TRC may declare, as a factor to metres (mocap exports are often mm).
_UNIT_TO_METRES = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}


# --------------------------------------------------------------------------- atomic writes


def _umask() -> int:
    # os.umask can only be read by setting it; put it straight back.
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` so that readers see the old file or the new, never half.

    The bytes go to a temporary file in the same folder (so the final rename
    stays on one file system), which is flushed and fsynced, given the usual
    permissions (``0o666`` less the umask) and renamed over ``path`` with
    ``os.replace``. On any error the temporary file is removed and ``path`` is
    left as it was.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file; its folder must exist.
    data : bytes
        Content.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ResultError
        The folder does not exist or cannot be written (one line, names the file).
    """
    path = Path(path)
    try:
        fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise ResultError(f"{path}: cannot write ({exc.strerror or exc})") from None
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        # mkstemp makes the file 0600; a result should be readable like any other file.
        os.chmod(tmp_name, 0o666 & ~_umask())
        os.replace(tmp_name, path)
    except BaseException as exc:
        try:
            os.unlink(tmp_name)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise ResultError(f"{path}: cannot write ({exc.strerror or exc})") from None
        raise
    try:
        # Make the rename itself durable; not every file system allows opening a folder.
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError:
        pass
    return path


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` atomically (see :func:`atomic_write_bytes`); newlines are kept as given.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file; its folder must exist.
    text : str
        Content; ``"\\n"`` is written as ``"\\n"`` on every platform.
    encoding : str
        Text encoding, UTF-8 by default.

    Returns
    -------
    Path
        ``path``.
    """
    return atomic_write_bytes(path, text.encode(encoding))


# --------------------------------------------------------------------------- TRC


@dataclass
class TrcData:
    """The content of a TRC file, in the world frame.

    Attributes
    ----------
    marker_names : list of str
        ``n_markers`` names, in file order.
    positions : np.ndarray
        ``(n_frames, n_markers, 3)`` float64 world points (Z up), metres; NaN where missing.
    frame_numbers : np.ndarray
        ``(n_frames,)`` int64 ``Frame#`` column, as written in the file.
    times : np.ndarray
        ``(n_frames,)`` float64 ``Time`` column, seconds, as written in the file.
    fps : float
        ``DataRate`` of the header, frames per second.
    frame_base : int
        ``Frame#`` of capture frame index 0: 0 (Pose2Sim 0.10) or 1 (Pose2Sim
        0.8, older hmcpso files); see the module docstring.
    """

    marker_names: list[str]
    positions: np.ndarray
    frame_numbers: np.ndarray
    times: np.ndarray
    fps: float
    frame_base: int = 1

    @property
    def frame_indices(self) -> np.ndarray:
        """``(n_frames,)`` int64 capture frame indices (``Frame# - frame_base``)."""
        return self.frame_numbers - self.frame_base

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_markers(self) -> int:
        return len(self.marker_names)


def _world_to_trc(points: np.ndarray) -> np.ndarray:
    # World (x, y, z) = TRC (Z, X, Y)  =>  TRC (X, Y, Z) = world (y, z, x).
    return points[..., [1, 2, 0]]


def _trc_to_world(points: np.ndarray) -> np.ndarray:
    # TRC (X, Y, Z) -> world (x, y, z) = (Z, X, Y).
    return points[..., [2, 0, 1]]


def _format_rate(value: float) -> str:
    # Pose2Sim writes integral rates as integers ("60"); keep that, else the exact float.
    value = float(value)
    return str(int(value)) if value.is_integer() else repr(value)


def _format_cell(value: float) -> str:
    # repr is the shortest text that reads back as the same float64; NaN is an empty cell.
    return "" if math.isnan(value) else repr(value)


def write_trc(
    path: str | os.PathLike,
    marker_names: Sequence[str],
    positions_world: np.ndarray,
    fps: float,
    frame_indices: Sequence[int] | np.ndarray | None = None,
    style: str = DEFAULT_TRC_STYLE,
) -> Path:
    """Write markers as a TRC file the way Pose2Sim writes it (atomically).

    Parameters
    ----------
    path : str or os.PathLike
        Destination ``.trc`` file; its folder must exist.
    marker_names : sequence of str
        ``n_markers`` names (no tabs or newlines).
    positions_world : array_like
        ``(n_frames, n_markers, 3)`` world points (Z up), metres; NaN for a missing marker.
    fps : float
        Frame rate, frames per second (> 0).
    frame_indices : array_like of int, optional
        ``(n_frames,)`` capture frame indices of the rows (default ``0 .. n_frames-1``).
    style : {"pose2sim", "pose2sim-0.8"}
        Frame numbering (``TRC_STYLES``): ``Frame# = index``, ``Time = index / fps``
        as Pose2Sim 0.10, or ``Frame# = index + 1``, ``Time = (index + 1) / fps``
        as Pose2Sim 0.8.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    names = [str(name) for name in marker_names]
    positions = np.asarray(positions_world, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[2] != 3 or positions.shape[1] != len(names):
        raise ValueError(
            f"positions_world must be (n_frames, {len(names)}, 3), got {positions.shape}"
        )
    for name in names:
        if not name or any(c in name for c in "\t\r\n"):
            raise ValueError(f"marker name {name!r} must be non-empty, without tabs or newlines")
    fps = float(fps)
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    if style not in TRC_STYLES:
        raise ValueError(f"TRC style {style!r} is unknown (known: {', '.join(TRC_STYLES)})")
    frame_base, time_base = TRC_STYLES[style]
    n_frames, n_markers = positions.shape[:2]
    if frame_indices is None:
        indices = np.arange(n_frames, dtype=np.int64)
    else:
        indices = np.asarray(frame_indices, dtype=np.int64).reshape(-1)
        if indices.shape != (n_frames,):
            raise ValueError(f"frame_indices must be ({n_frames},), got {indices.shape}")
        if n_frames and indices.min() < 0:
            raise ValueError("frame_indices must be >= 0")
    start = int(indices[0]) if n_frames else 0
    rate = _format_rate(fps)
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate"
        "\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate}\t{rate}\t{n_frames}\t{n_markers}\tm\t{rate}\t{start}\t{n_frames}",
        "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t\t",
        "\t\t" + "\t".join(f"{axis}{i + 1}" for i in range(n_markers) for axis in "XYZ") + "\t",
    ]
    rows = _world_to_trc(positions).reshape(n_frames, 3 * n_markers).tolist()
    for index, row in zip(indices.tolist(), rows):
        cells = [str(index + frame_base), repr((index + time_base) / fps)]
        cells.extend(_format_cell(value) for value in row)
        lines.append("\t".join(cells))
    return atomic_write_text(path, "\n".join(lines) + "\n")


def _read_lines(path: Path) -> list[str]:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ResultError(f"{path}: file not found") from None
    except OSError as exc:
        raise ResultError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise ResultError(f"{path}: not a text file (not UTF-8)") from None
    return text.splitlines()


def _parse_float(text: str, path: Path, line_no: int) -> float:
    text = text.strip()
    if not text:
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise ResultError(f"{path}: line {line_no}: {text!r} is not a number") from None


def read_trc(path: str | os.PathLike) -> TrcData:
    """Read a TRC marker file (ours or Pose2Sim's) into world coordinates.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.trc`` file: the five header lines of the Pose2Sim/OpenSim layout,
        then one tab-separated row per frame (blank lines are skipped). Units
        ``m``, ``mm`` or ``cm``; values are returned in metres.

    Returns
    -------
    TrcData
        ``positions`` ``(n_frames, n_markers, 3)`` world points (Z up, metres),
        NaN for empty cells or cells missing at the end of a row.

    Raises
    ------
    ResultError
        Not a TRC file, a header that contradicts itself, a row that is not
        numbers (one line naming the file, the line and the fault).
    """
    path = Path(path)
    lines = _read_lines(path)
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise ResultError(f"{path}: not a TRC file (the first line must start with PathFileType)")
    keys = lines[1].rstrip("\r\n").split("\t")
    values = lines[2].rstrip("\r\n").split("\t")
    header = {k.strip(): v.strip() for k, v in zip(keys, values) if k.strip()}
    for key in ("DataRate", "NumFrames", "NumMarkers"):
        if key not in header:
            raise ResultError(f"{path}: line 2-3: the header has no {key}")
    try:
        fps = float(header["DataRate"])
        n_frames_header = int(float(header["NumFrames"]))
        n_markers = int(float(header["NumMarkers"]))
    except ValueError:
        raise ResultError(f"{path}: line 3: DataRate/NumFrames/NumMarkers are not numbers") from None
    if not fps > 0 or n_markers < 0 or n_frames_header < 0:
        raise ResultError(f"{path}: line 3: DataRate must be > 0 and counts >= 0")
    units = header.get("Units", "m").strip().lower()
    if units not in _UNIT_TO_METRES:
        raise ResultError(f"{path}: line 3: Units {header.get('Units')!r} is not m, cm or mm")
    scale = _UNIT_TO_METRES[units]

    label_cells = lines[3].rstrip("\r\n").split("\t")
    if len(label_cells) < 2 or label_cells[0].strip() != "Frame#":
        raise ResultError(f"{path}: line 4: expected 'Frame#\\tTime\\t<marker names>'")
    names = [cell.strip() for cell in label_cells[2:] if cell.strip()]
    if len(names) != n_markers:
        raise ResultError(
            f"{path}: line 4: {len(names)} marker names but NumMarkers is {n_markers}"
        )

    n_cells = 2 + 3 * n_markers
    frame_numbers: list[int] = []
    times: list[float] = []
    rows: list[list[float]] = []
    for line_no, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        cells = line.rstrip("\r\n").split("\t")
        if len(cells) > n_cells:
            if any(cell.strip() for cell in cells[n_cells:]):
                raise ResultError(
                    f"{path}: line {line_no}: {len(cells)} cells, more than the {n_cells} "
                    f"of {n_markers} markers"
                )
            cells = cells[:n_cells]
        frame_text = cells[0].strip()
        try:
            frame_value = float(frame_text)
        except ValueError:
            raise ResultError(f"{path}: line {line_no}: Frame# {frame_text!r} is not a number") from None
        if not frame_value.is_integer():
            raise ResultError(f"{path}: line {line_no}: Frame# {frame_text!r} is not an integer")
        frame_numbers.append(int(frame_value))
        times.append(_parse_float(cells[1], path, line_no) if len(cells) > 1 else math.nan)
        row = [_parse_float(cell, path, line_no) for cell in cells[2:]]
        row.extend([math.nan] * (3 * n_markers - len(row)))
        rows.append(row)
    frame_base = _frame_base(header, frame_numbers)
    if len(rows) != n_frames_header:
        raise ResultError(
            f"{path}: the header says NumFrames {n_frames_header} but {len(rows)} rows follow "
            "(truncated file?)"
        )
    trc = np.asarray(rows, dtype=np.float64).reshape(len(rows), n_markers, 3) * scale
    return TrcData(
        marker_names=names,
        positions=_trc_to_world(trc),
        frame_numbers=np.asarray(frame_numbers, dtype=np.int64),
        times=np.asarray(times, dtype=np.float64),
        fps=fps,
        frame_base=frame_base,
    )


def _frame_base(header: dict[str, str], frame_numbers: list[int]) -> int:
    # Pose2Sim 0.10 numbers rows from OrigDataStartFrame, Pose2Sim 0.8 and older
    # hmcpso files from OrigDataStartFrame + 1; anything else is read as from 1.
    try:
        start = int(float(header.get("OrigDataStartFrame", "")))
    except ValueError:
        return 1
    return 0 if frame_numbers and frame_numbers[0] == start else 1


# --------------------------------------------------------------------------- pose CSV


def write_poses_csv(
    path: str | os.PathLike,
    dof_names: Sequence[str],
    poses: np.ndarray,
    frame_indices: Sequence[int] | np.ndarray,
    fps: float,
) -> Path:
    """Write poses, one row per frame, as ``frame,time,<dof names...>`` (atomically).

    Parameters
    ----------
    path : str or os.PathLike
        Destination ``.csv`` file; its folder must exist.
    dof_names : sequence of str
        ``n_dof`` column names (e.g. ``body.DOF_NAMES_34``); no commas or newlines.
    poses : array_like
        ``(n_frames, n_dof)`` float64 poses (metres, radians).
    frame_indices : array_like of int
        ``(n_frames,)`` capture frame indices (the ``frame`` column).
    fps : float
        Frame rate; ``time = frame / fps`` seconds.

    Returns
    -------
    Path
        ``path``. Values are written with ``repr``: reading back gives the same float64 bits.
    """
    names = [str(name) for name in dof_names]
    for name in names:
        if not name or any(c in name for c in ',"\r\n'):
            raise ValueError(f"dof name {name!r} must be non-empty, without commas, quotes or newlines")
    values = np.asarray(poses, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != len(names):
        raise ValueError(f"poses must be (n_frames, {len(names)}), got {values.shape}")
    indices = np.asarray(frame_indices, dtype=np.int64).reshape(-1)
    if indices.shape != (values.shape[0],):
        raise ValueError(f"frame_indices must be ({values.shape[0]},), got {indices.shape}")
    fps = float(fps)
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    lines = [",".join(["frame", "time", *names])]
    for index, row in zip(indices.tolist(), values.tolist()):
        lines.append(",".join([str(index), repr(index / fps), *map(repr, row)]))
    return atomic_write_text(path, "\n".join(lines) + "\n")


def read_poses_csv(
    path: str | os.PathLike,
) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """Read a pose CSV written by :func:`write_poses_csv`.

    Parameters
    ----------
    path : str or os.PathLike
        CSV file with the header ``frame,time,<dof names...>``.

    Returns
    -------
    dof_names : list of str
        ``n_dof`` names.
    frame_indices : np.ndarray
        ``(n_frames,)`` int64 capture frame indices.
    times : np.ndarray
        ``(n_frames,)`` float64 seconds.
    poses : np.ndarray
        ``(n_frames, n_dof)`` float64, bit-identical to what was written.

    Raises
    ------
    ResultError
        Wrong header, a row with the wrong number of cells or a cell that is not a number.
    """
    path = Path(path)
    lines = _read_lines(path)
    if not lines:
        raise ResultError(f"{path}: empty file (expected the header frame,time,<dof names>)")
    header = [cell.strip() for cell in lines[0].split(",")]
    if len(header) < 2 or header[0] != "frame" or header[1] != "time":
        raise ResultError(f"{path}: line 1: the header must start with 'frame,time'")
    names = header[2:]
    if any(not name for name in names):
        raise ResultError(f"{path}: line 1: an empty column name")
    frames: list[int] = []
    times: list[float] = []
    rows: list[list[float]] = []
    for line_no, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != len(header):
            raise ResultError(
                f"{path}: line {line_no}: {len(cells)} cells, the header has {len(header)}"
            )
        try:
            frames.append(int(cells[0]))
        except ValueError:
            raise ResultError(f"{path}: line {line_no}: frame {cells[0]!r} is not an integer") from None
        numbers = [_parse_float(cell, path, line_no) for cell in cells[1:]]
        times.append(numbers[0])
        rows.append(numbers[1:])
    poses = np.asarray(rows, dtype=np.float64).reshape(len(rows), len(names))
    return (
        names,
        np.asarray(frames, dtype=np.int64),
        np.asarray(times, dtype=np.float64),
        poses,
    )
