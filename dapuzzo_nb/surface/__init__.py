"""Surface step: forward intersection with covariance, point clouds, 2.5-D meshes, export (thesis 5.1, 6.2)."""

from .cloud import COV_NAMES, PointCloud, cloud_from_intersection
from .intersection import STATUS_NAMES, Intersection, IntersectionStatus, forward_intersection, pack_cameras
from .io import PointCloudWriter, read_point_cloud, write_point_cloud

__all__ = [
    "COV_NAMES",
    "STATUS_NAMES",
    "Intersection",
    "IntersectionStatus",
    "PointCloud",
    "PointCloudWriter",
    "cloud_from_intersection",
    "forward_intersection",
    "pack_cameras",
    "read_point_cloud",
    "write_point_cloud",
]
