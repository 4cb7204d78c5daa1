"""The working-resolution rules of the maps by name, as the commands and ``TrackerConfig`` offer them.

Kept apart from :mod:`hmcpso_dist.imaging.working_scale`, which applies them, so that
the commands and the tracker's settings name them without loading OpenCV.
"""

from __future__ import annotations

__all__ = ["DEFAULT_MAP_SCALE", "MAP_SCALES", "WORK_VOLUME_PX"]

#: The capture volume's height at the working resolution that the subject's rule keeps, px
#: (the real capture's 1030-1180 px pole: factor 4, a 1.72 m subject about 230 px tall).
WORK_VOLUME_PX = 250
#: Each rule's ``work_volume_px`` (:class:`~hmcpso_dist.imaging.maps.MapParams`): "sensor", the
#: long side at most 1000 px alone; "subject", reduced further while the capture volume stays
#: :data:`WORK_VOLUME_PX` tall in the view (:mod:`~hmcpso_dist.imaging.working_scale`).
MAP_SCALES = {"sensor": None, "subject": WORK_VOLUME_PX}
DEFAULT_MAP_SCALE = "sensor"
