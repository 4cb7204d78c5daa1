"""Frame maps as comparable bytes, for the tests that hold two ways of building them to be the same."""

from __future__ import annotations

import numpy as np


def map_bytes(maps) -> tuple[dict, dict]:
    """``maps.to_buffers()`` as (description, {name: bytes}), its build time left out (a timing, not the maps)."""
    description, arrays = maps.to_buffers()
    description = {k: v for k, v in description.items() if k != "build_ms"}
    return description, {k: np.asarray(v).tobytes() for k, v in arrays.items()}
