"""Surface step: forward intersection with covariance, point clouds, 2.5-D meshes, export (thesis 5.1, 6.2)."""

from .cloud import COV_NAMES, PointCloud, cloud_from_intersection, colour_from_image
from .from_matches import cloud_from_matches, observations_from_matches
from .intersection import STATUS_NAMES, Intersection, IntersectionStatus, forward_intersection, pack_cameras
from .io import PointCloudWriter, read_point_cloud, write_point_cloud
from .mesh import Mesh, edge_lengths_mm, mesh_from_cloud, mesh_to_polydata, write_obj, write_vrml
from .stats import precision_row, precision_table

__all__ = [
    "COV_NAMES",
    "STATUS_NAMES",
    "Intersection",
    "IntersectionStatus",
    "Mesh",
    "PointCloud",
    "PointCloudWriter",
    "cloud_from_intersection",
    "cloud_from_matches",
    "colour_from_image",
    "edge_lengths_mm",
    "forward_intersection",
    "mesh_from_cloud",
    "mesh_to_polydata",
    "observations_from_matches",
    "pack_cameras",
    "precision_row",
    "precision_table",
    "read_point_cloud",
    "write_obj",
    "write_point_cloud",
    "write_vrml",
]
