"""A result folder on disk (docs/formats.md, "A result folder"): journal, resume, final files.

::

    RESULT/
      joints.trc      the virtual markers per frame (Pose2Sim TRC; markers.py, ``--markers``)
      poses.csv       frame, time, one column per DOF
      body.toml       the body tracked with (every dimension; ``--body`` reads it back)
      run.json        version, command line, configuration, seed, a summary of the frames
      journal/        one JSON record per finished frame, written atomically (for --resume)

A run refuses to start over an existing result unless told ``force`` (start
again) or ``resume`` (continue after the last journaled frame). The final files
are written atomically only when the run ends; until then the folder holds the
journal, so an interrupted run never leaves half a result and never replaces a
good one. Floats go through JSON with ``repr``, which reads back bit-exact, so a
resumed run continues from exactly the numbers an uninterrupted one had.

The per-frame records stay in the journal (one small file a frame); run.json
holds a summary of them whose size does not grow with the frame count
(:class:`FramesSummary`), and :meth:`ResultFolder.finish` streams the records
into joints.trc and poses.csv a fixed-size chunk at a time, the frame count
for the TRC header coming from the journal's file names (:func:`journal_frames`),
so a long recording (108,000 frames for half an hour at 60 Hz) keeps a flat
footprint to the last byte written.
"""

from __future__ import annotations

import array
import contextlib
import itertools
import json
import math
import os
import shutil
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hmcpso_dist import __version__
from hmcpso_dist._util.atomic_files import atomic_write_text, write_atomically
from hmcpso_dist.body.markers import DEFAULT_MARKER_SET, marker_names, marker_positions
from hmcpso_dist.body.model import BodyModel
from hmcpso_dist.body.shape import BodySpec
from hmcpso_dist.errors import ResultError
from hmcpso_dist.formats.pose_csv import PoseCsvWriter
from hmcpso_dist.formats.trc import DEFAULT_TRC_STYLE, TrcWriter

JOURNAL = "journal"
FINAL_FILES = ("joints.trc", "poses.csv", "body.toml", "run.json")
#: Frames the final files are computed and written in at a time (the most :meth:`ResultFolder.finish` holds).
FINISH_CHUNK = 16  # about 13 kB a frame while converted (the markers' FK); 64 held 0.85 MB, no faster


def journal_frames(journal: Path) -> np.ndarray:
    """The frame indices a ``journal/`` folder holds records of, from the file names alone.

    The journal's index: 8 bytes a frame, no record read (empty when the
    folder does not exist).

    Returns
    -------
    np.ndarray
        ``(n_records,)`` int64 capture frame indices, ascending.

    Raises
    ------
    ResultError
        A ``frame_*.json`` file whose name is not ``frame_NNNNNN.json``.
    """
    journal = Path(journal)
    found = array.array("q")
    if not journal.is_dir():
        return np.zeros(0, dtype=np.int64)
    with os.scandir(journal) as entries:
        for entry in entries:
            name = entry.name
            if not (name.startswith("frame_") and name.endswith(".json")):
                continue
            digits = name[len("frame_"):-len(".json")]
            if not (digits.isascii() and digits.isdigit()) or name != _record_name(int(digits)):
                raise ResultError(f"{journal / name}: not a frame record's name (frame_NNNNNN.json)")
            found.append(int(digits))
    return np.sort(np.frombuffer(found, dtype=np.int64)) if found else np.zeros(0, dtype=np.int64)


def _record_name(frame: int) -> str:
    return f"frame_{frame:06d}.json"


def read_journal(journal: str | os.PathLike, frames: np.ndarray | None = None):
    """The frame records of a result's ``journal/`` folder one at a time, in frame order (a generator).

    Parameters
    ----------
    journal : str or Path
        The ``journal/`` folder.
    frames : np.ndarray, optional
        ``(n,)`` its index (:func:`journal_frames`), when the caller has it already.

    Raises
    ------
    ResultError
        When a record is unreadable, or a file holds another frame than its name says.
    """
    journal = os.fspath(journal)
    for k in map(int, journal_frames(journal) if frames is None else frames):  # not a list: flat
        file = os.path.join(journal, _record_name(k))  # a str: write_atomically says why no Path a frame
        with open(file, encoding="utf-8") as handle:
            text = handle.read()
        record = FrameRecord.from_json(text, file)
        if record.frame != k:
            raise ResultError(f"{file}: holds frame {record.frame}, not {k}")
        yield record


class JournalRecords:
    """A journal's frame records, read one at a time as they are iterated (flat memory).

    ``len()`` and :attr:`frames` come from the journal's index
    (:func:`journal_frames`), taken when this is made; each iteration reads the
    records afresh.

    Parameters
    ----------
    journal : Path
        The ``journal/`` folder.
    """

    def __init__(self, journal: Path):
        self.journal = Path(journal)
        self.frames = journal_frames(self.journal)

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self):
        return read_journal(self.journal, self.frames)


@dataclass
class FrameRecord:
    """One finished frame, as journaled and as listed in run.json.

    Attributes
    ----------
    frame : int
        Capture frame index.
    pose : list of float
        The best pose (n_dof values).
    cost : float
    evaluations, extra_evaluations : int
        Fitness evaluations of the frame, and those beyond the regular budget
        (initialisation, recovery).
    initialised, lost : bool
    wall_s : float
        Wall time of the frame's search (s).
    maps_s : float
        Wall time spent building the frame's maps (s; 0 when prepared ahead).
    workers : list of str
        Workers that ran the frame's sub-swarms (distributed runs).
    failures : list of str
        Failures seen during the frame (lost workers, reassignments).
    runtime : dict
        Distributed runs: the frame's split (``trackers.stages.FrameEnd.runtime``;
        docs/formats.md). Empty in process.
    """

    frame: int
    pose: list
    cost: float
    evaluations: int
    extra_evaluations: int = 0
    initialised: bool = False
    lost: bool = False
    wall_s: float = 0.0
    maps_s: float = 0.0
    workers: list = field(default_factory=list)
    failures: list = field(default_factory=list)
    runtime: dict = field(default_factory=dict)

    @property
    def pose_array(self) -> np.ndarray:
        return np.asarray(self.pose, dtype=np.float64)

    def to_json(self) -> str:
        data = asdict(self)
        data["cost"] = _finite_or_none(self.cost)
        return json.dumps(data, sort_keys=True)

    @classmethod
    def from_json(cls, text: str, where: str | os.PathLike) -> FrameRecord:
        try:
            data = json.loads(text)
            if not isinstance(data, dict):
                raise TypeError(f"a JSON {type(data).__name__}, not an object")
            if data.get("cost") is None:
                data["cost"] = math.inf
            return cls(**data)
        except (ValueError, TypeError) as exc:
            raise ResultError(f"{where}: not a frame record ({exc})") from None


def _finite_or_none(value: float):
    return float(value) if math.isfinite(value) else None


@contextlib.contextmanager
def _writing(path: Path):
    """Turn a failed write (disk full, read-only, permission) into one line naming the file."""
    try:
        yield
    except OSError as exc:
        raise ResultError(f"{exc.filename or path}: cannot write the result there "
                          f"({exc.strerror or exc})") from None


class ResultFolder:
    """Writes one run's result folder.

    Parameters
    ----------
    path : str or Path
        The RESULT folder.
    force : bool
        Remove an existing result (final files and journal) and start again.
    resume : bool
        Keep the journal of an interrupted (or finished) run and continue after it.
    """

    def __init__(self, path, *, force: bool = False, resume: bool = False):
        self.path = Path(path)
        self.journal = self.path / JOURNAL
        self._journal_name = os.fspath(self.journal)
        existing = self.check(self.path, force=force, resume=resume)
        with _writing(self.path):
            if force and existing:
                for name in FINAL_FILES:
                    (self.path / name).unlink(missing_ok=True)
                if self.journal.exists():
                    shutil.rmtree(self.journal)
            self.journal.mkdir(parents=True, exist_ok=True)

    @staticmethod
    def check(path, *, force: bool = False, resume: bool = False) -> bool:
        """Refuse a result folder that cannot be used, before any work starts; create nothing.

        Parameters
        ----------
        path : str or Path
            The RESULT folder.
        force, resume : bool
            As for :class:`ResultFolder`.

        Returns
        -------
        bool
            Whether ``path`` already holds something (a result or a journal).

        Raises
        ------
        ResultError
            One line: both ``force`` and ``resume``; ``path`` or a parent is a
            file; a result is there and neither ``force`` nor ``resume`` was
            given; ``path`` (or the folder it would be made in) is not writable,
            e.g. on a read-only file system or under an immutable folder.
        """
        path = Path(path)
        if force and resume:
            raise ResultError(f"{path}: choose --force or --resume, not both")
        if path.exists() and not path.is_dir():
            raise ResultError(f"{path}: exists and is not a folder")
        # The nearest folder that exists: where the result folder would be made.
        base = path
        while not base.exists() and not base.is_symlink() and base != base.parent:
            base = base.parent
        if not base.is_dir():
            reason = "a dangling link" if base.is_symlink() and not base.exists() else "a file, not a folder"
            raise ResultError(f"{path}: cannot be made, {base} is {reason}")
        existing = base == path and any(path.iterdir())
        if existing and not (force or resume):
            if not any((path / name).exists() for name in FINAL_FILES) and (path / JOURNAL).is_dir():
                raise ResultError(f"{path}: holds the journal of an unfinished run; pass --resume to "
                                  "continue it or --force to start again")
            raise ResultError(f"{path}: a result is already there; pass --force to replace it "
                              "or --resume to continue it")
        # access(2) refuses writes on a read-only file system or an immutable folder even to root.
        journal = path / JOURNAL
        for folder in (base, journal) if existing and journal.is_dir() else (base,):
            if not os.access(folder, os.W_OK | os.X_OK):
                raise ResultError(f"{path}: cannot write the result there ({folder} is not writable: "
                                  "a read-only file system, an immutable folder or no permission)")
        return existing

    def journaled(self) -> list[FrameRecord]:
        """The frames an earlier run finished, in frame order (empty for a new run)."""
        return list(self.iter_journal())

    def iter_journal(self) -> JournalRecords:
        """The journaled frame records, read one at a time in frame order as they are iterated (flat memory).

        Raises
        ------
        ResultError
            When a record is unreadable, or frames repeat or are out of order.
        """
        return JournalRecords(self.journal)

    def check_run(self, description: dict) -> None:
        """Refuse to resume a journal made with other settings (``journal/run.json``)."""
        file = self.journal / "run.json"
        if file.exists():
            earlier = json.loads(file.read_text(encoding="utf-8"))
            if earlier != description:
                changed = sorted(k for k in set(earlier) | set(description) if earlier.get(k) != description.get(k))
                raise ResultError(f"{file}: the journal was made with other settings ({', '.join(changed)}); "
                                  "use --force to start again")
        else:
            with _writing(file):
                atomic_write_text(file, json.dumps(description, sort_keys=True, indent=1))

    def keep_body(self, body: BodySpec) -> None:
        """Journal the run's body (``journal/body.toml``), so that --resume tracks with the same one."""
        file = self.journal / "body.toml"
        if not file.exists():
            atomic_write_text(file, BodySpec.from_model(body.model()).to_toml("The body of this run (for --resume)."))

    def record(self, record: FrameRecord) -> None:
        """Journal one finished frame atomically (before the next frame starts)."""
        with _writing(self.journal):
            # A str path: write_atomically says why no Path is made a frame.
            write_atomically(os.path.join(self._journal_name, _record_name(record.frame)),
                             record.to_json().encode("utf-8"))

    def finish(self, model: BodyModel, records: Sequence[FrameRecord] | Iterable[FrameRecord] | None, fps: float,
               run_record: dict) -> None:
        """Write joints.trc, poses.csv, body.toml and run.json (each atomically).

        The records are read, turned into markers and written :data:`FINISH_CHUNK`
        frames at a time, so the footprint does not grow with the frame count.
        Each file appears complete or not at all: an interruption leaves the
        journal and whatever final files were there before.

        Parameters
        ----------
        model : BodyModel
            The body tracked with.
        records : JournalRecords, sequence of FrameRecord, iterable or None
            The frame records in frame order. :meth:`iter_journal` (or None, the
            same) streams them from the journal, whose index gives the TRC
            header's frame count first; any other iterable is read into a list.
        fps : float
            Frame rate.
        run_record : dict
            Entries for run.json. ``run_record["markers"]`` names the marker set
            of joints.trc (``markers.MARKER_SETS``) and ``run_record["trc_style"]``
            its frame numbering (``trc.TRC_STYLES``); both default to Pose2Sim's.

        Raises
        ------
        ResultError
            No frame, or a file that cannot be written or read (one line).
        """
        records = self.iter_journal() if records is None else records
        if isinstance(records, JournalRecords):
            n_frames, first = len(records), int(records.frames[0]) if len(records) else None
        else:
            records = records if isinstance(records, Sequence) else list(records)
            n_frames, first = len(records), records[0].frame if len(records) else None
        if not n_frames:
            raise ResultError(f"{self.path}: no frame was tracked")
        run_record = {"markers": DEFAULT_MARKER_SET, "trc_style": DEFAULT_TRC_STYLE, **run_record}
        marker_set = run_record["markers"]
        summary = FramesSummary()
        with TrcWriter(self.path / "joints.trc", marker_names(marker_set), n_frames, fps, first,
                       style=run_record["trc_style"]) as trc, \
                PoseCsvWriter(self.path / "poses.csv", model.dof_names, fps) as csv:
            iterator = iter(records)
            while chunk := list(itertools.islice(iterator, FINISH_CHUNK)):
                for r in chunk:
                    summary.add(r)
                frames = np.array([r.frame for r in chunk], dtype=np.int64)
                poses = np.stack([r.pose_array for r in chunk])
                trc.write(frames, marker_positions(model, poses, marker_set))
                csv.write(frames, poses)
        body = BodySpec.from_model(model, source=str(self.path / "body.toml"))
        atomic_write_text(self.path / "body.toml", body.to_toml(
            "The body this result was tracked with (hmcpso track --body reads it back)."))
        info = {
            "body": body.to_dict(),
            "version": __version__,
            **run_record,
            "frames_summary": summary.to_dict(),  # bounded: each frame's record is in journal/
        }
        atomic_write_text(self.path / "run.json", json.dumps(info, indent=1, sort_keys=True))


class FramesSummary:
    """A summary of the frame records whose size does not grow with their number (run.json).

    Totals, extremes and means; the frame numbers of the first :attr:`KEEP` initialised,
    lost and failure-seeing frames (each with its total count). Every frame's full
    record stays in ``journal/frame_NNNNNN.json``.
    """

    KEEP = 20

    def __init__(self):
        self.n = 0
        self.first = self.last = None
        self.evaluations = self.extra_evaluations = 0
        self.evaluations_min = self.evaluations_max = None
        self.cost_sum, self.cost_n, self.cost_min, self.cost_max = 0.0, 0, math.inf, -math.inf
        self.wall_s = self.wall_s_max = self.maps_s = 0.0
        self.marked = {"initialised": [0, []], "lost": [0, []], "with_failures": [0, []]}
        self.workers: set[str] = set()

    def add(self, r: FrameRecord) -> None:
        """Count one frame."""
        self.n += 1
        self.first = r.frame if self.first is None else self.first
        self.last = r.frame
        self.evaluations += r.evaluations
        self.extra_evaluations += r.extra_evaluations
        self.evaluations_min = r.evaluations if self.evaluations_min is None else min(self.evaluations_min,
                                                                                      r.evaluations)
        self.evaluations_max = r.evaluations if self.evaluations_max is None else max(self.evaluations_max,
                                                                                      r.evaluations)
        if math.isfinite(r.cost):
            self.cost_sum += r.cost
            self.cost_n += 1
            self.cost_min, self.cost_max = min(self.cost_min, r.cost), max(self.cost_max, r.cost)
        self.wall_s += r.wall_s
        self.wall_s_max = max(self.wall_s_max, r.wall_s)
        self.maps_s += r.maps_s
        for key, flag in (("initialised", r.initialised), ("lost", r.lost), ("with_failures", bool(r.failures))):
            if flag:
                entry = self.marked[key]
                entry[0] += 1
                if len(entry[1]) < self.KEEP:
                    entry[1].append(r.frame)
        if len(self.workers) < 64:  # names of the workers that ran sub-swarms (a few, normally)
            self.workers.update(r.workers[:64])

    def to_dict(self) -> dict:
        """Plain data for run.json."""
        return {
            "count": self.n, "first": self.first, "last": self.last,
            "evaluations": {"total": self.evaluations, "extra": self.extra_evaluations,
                            "min": self.evaluations_min, "max": self.evaluations_max},
            "cost": {"mean": self.cost_sum / self.cost_n if self.cost_n else None,
                     "min": _finite_or_none(self.cost_min), "max": _finite_or_none(self.cost_max)},
            "wall_s": {"total": self.wall_s, "mean": self.wall_s / self.n if self.n else None,
                       "max": self.wall_s_max},
            "maps_s": self.maps_s,
            **{key: {"count": n, "first_frames": frames} for key, (n, frames) in self.marked.items()},
            "workers": sorted(self.workers),
            "details": f"{JOURNAL}/frame_NNNNNN.json",
        }
