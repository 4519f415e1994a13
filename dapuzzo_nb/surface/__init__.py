"""Surface step: forward intersection with covariance, point clouds, 2.5-D meshes, export (thesis 5.1, 6.2)."""

from .intersection import STATUS_NAMES, Intersection, IntersectionStatus, forward_intersection, pack_cameras

__all__ = [
    "STATUS_NAMES",
    "Intersection",
    "IntersectionStatus",
    "forward_intersection",
    "pack_cameras",
]
