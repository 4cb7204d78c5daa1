"""The truncated pose's old import path: it lives in :mod:`hmcpso_dist.trackers.initialisation`."""

from hmcpso_dist.trackers.initialisation import nearest_point_to_rays, pixel_rays, silhouette_centroids, truncated_pose

__all__ = ["nearest_point_to_rays", "pixel_rays", "silhouette_centroids", "truncated_pose"]
