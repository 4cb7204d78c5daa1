"""Atomic file writes: readers see the old file or the new one, never half of it.

Every file the tracker leaves behind (results, captures, calibrations, plots)
goes through :func:`atomic_write_bytes`, or :class:`AtomicTextFile` for a file
written piece by piece (a long result's rows): a temporary file in the same folder,
flushed and fsynced, then ``os.replace`` -- an interrupted run never leaves a
half-written file behind (docs/formats.md).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from hmcpso_dist.errors import ResultError

__all__ = ["AtomicTextFile", "ChunkedTextWriter", "atomic_write_bytes", "atomic_write_text", "write_atomically"]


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
    write_atomically(os.fspath(path), data)
    return Path(path)


def write_atomically(path: str, data: bytes) -> None:
    """:func:`atomic_write_bytes` for a file written every frame: a ``str`` path, nothing returned.

    No :class:`pathlib.Path` is made: pathlib interns every part of a path
    (``sys.intern``), and a new name every frame, freed again, uses up the
    interpreter's interned-string table until it grows in a step (0.9 MB in
    a tracking process) in the middle of a long run (docs/benchmarks.md,
    ``hmcpso bench soak``).

    Parameters
    ----------
    path : str
        Destination file; its folder must exist.
    data : bytes
        Content.

    Raises
    ------
    ResultError
        The folder does not exist or cannot be written (one line, names the file).
    """
    folder = os.path.dirname(path) or os.curdir
    try:
        fd, tmp_name = tempfile.mkstemp(dir=folder, prefix=f".{os.path.basename(path)}.", suffix=".tmp")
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
    _fsync_folder(folder)


def _fsync_folder(folder: str | os.PathLike) -> None:
    # Makes a rename in the folder durable; not every file system allows opening a folder.
    try:
        dir_fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError:
        pass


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


class AtomicTextFile:
    """A text file written piece by piece that appears at ``path`` only when complete.

    The pieces go to a temporary file in the same folder; :meth:`commit` flushes,
    fsyncs and renames it over ``path`` as :func:`atomic_write_bytes` does, and
    :meth:`discard` (or leaving a ``with`` block by an exception) removes it, so
    ``path`` is never half written and an earlier file there stays as it was.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file; its folder must exist.
    encoding : str
        Text encoding, UTF-8 by default; ``"\\n"`` is written as ``"\\n"``.

    Raises
    ------
    ResultError
        The folder does not exist or cannot be written (one line, names the file).
    """

    def __init__(self, path: str | os.PathLike, encoding: str = "utf-8"):
        self.path = Path(path)
        try:
            fd, self._tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".tmp")
        except OSError as exc:
            raise ResultError(f"{self.path}: cannot write ({exc.strerror or exc})") from None
        self._handle = os.fdopen(fd, "w", encoding=encoding, newline="\n")

    def write(self, text: str) -> None:
        """Append ``text`` to the temporary file."""
        try:
            self._handle.write(text)
        except OSError as exc:
            self.discard()
            raise ResultError(f"{self.path}: cannot write ({exc.strerror or exc})") from None

    def commit(self) -> Path:
        """Make the file appear at ``path``, complete; returns ``path``."""
        try:
            self._handle.flush()
            os.fsync(self._handle.fileno())
            self._handle.close()
            os.chmod(self._tmp, 0o666 & ~_umask())
            os.replace(self._tmp, self.path)
        except OSError as exc:
            self.discard()
            raise ResultError(f"{self.path}: cannot write ({exc.strerror or exc})") from None
        except BaseException:
            self.discard()
            raise
        _fsync_folder(self.path.parent)
        return self.path

    def discard(self) -> None:
        """Remove the temporary file; ``path`` stays as it was."""
        try:
            self._handle.close()
        except OSError:
            pass
        try:
            os.unlink(self._tmp)
        except OSError:
            pass

    def __enter__(self) -> AtomicTextFile:
        return self

    def __exit__(self, kind, value, traceback) -> None:
        if kind is None:
            self.commit()
        else:
            self.discard()


class ChunkedTextWriter:
    """The frame of a file writer that takes rows in chunks: the file appears at ``path`` only complete.

    A subclass writes its header and rows through ``self._file`` (an :class:`AtomicTextFile`) and
    counts its rows in ``self.written``. Where the header states how many rows follow
    (``expected``), :meth:`close` refuses any other count: ``ValueError``, and no file.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file; its folder must exist.
    expected : int, optional
        The rows the header promises; None: any number.
    unit : str
        What a row is, for the message ("frames", "rows").
    """

    def __init__(self, path: str | os.PathLike, expected: int | None = None, unit: str = "rows"):
        self.path = Path(path)
        self.expected = None if expected is None else int(expected)
        self.written = 0
        self._unit = unit
        self._file = AtomicTextFile(self.path)

    def close(self) -> Path:
        """Make the file appear at ``path``; ``ValueError`` (and no file) unless ``expected`` rows came."""
        if self.expected is not None and self.written != self.expected:
            self._file.discard()
            raise ValueError(f"{self.path}: {self.written} {self._unit} written, the header says {self.expected}")
        return self._file.commit()

    def discard(self) -> None:
        """Leave no file (an earlier one at ``path`` stays as it was)."""
        self._file.discard()

    def __enter__(self):
        return self

    def __exit__(self, kind, value, traceback) -> None:
        if kind is None:
            self.close()
        else:
            self._file.discard()
