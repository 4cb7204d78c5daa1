"""The file functions that ``hmcpso_dist.export`` used to hold, under their old import path.

Each now lives in a module named for what it holds; import from there:

* :mod:`hmcpso_dist.atomic_files` -- ``atomic_write_bytes``, ``atomic_write_text``;
* :mod:`hmcpso_dist.trc` -- ``TrcData``, ``read_trc``, ``write_trc``, ``TRC_STYLES``,
  ``DEFAULT_TRC_STYLE``;
* :mod:`hmcpso_dist.pose_csv` -- ``read_poses_csv``, ``write_poses_csv``.

This module only re-exports them, so code written against it keeps working.
"""

from __future__ import annotations

from hmcpso_dist.atomic_files import atomic_write_bytes, atomic_write_text
from hmcpso_dist.pose_csv import read_poses_csv, write_poses_csv
from hmcpso_dist.trc import DEFAULT_TRC_STYLE, TRC_STYLES, TrcData, read_trc, write_trc

__all__ = [
    "DEFAULT_TRC_STYLE",
    "TRC_STYLES",
    "TrcData",
    "atomic_write_bytes",
    "atomic_write_text",
    "read_poses_csv",
    "read_trc",
    "write_poses_csv",
    "write_trc",
]
