"""Surface step: point clouds from forward intersection with covariance, 2.5-D meshes, export (thesis 5.1, 6.2).

The forward intersection itself is camera geometry (:mod:`dapuzzo_nb.camera.intersection`, also used by the
seed verification of the matching step); it is part of this step's public API."""

from dapuzzo_nb.camera.intersection import (
    BLUNDER_RULES,
    BlunderRule,
    Intersection,
    IntersectionStatus,
    find_blunders,
    forward_intersection,
    pack_cameras,
)

from .cloud import COV_NAMES, PointCloud, cloud_from_intersection, colour_from_image
from .from_matches import cloud_from_dense, cloud_from_matches, observations_from_matches
from .io import read_point_cloud, write_point_cloud
from .mesh import Mesh, edge_lengths_mm, mesh_from_cloud, mesh_to_polydata, write_obj, write_vrml
from .stats import precision_row, precision_table

__all__ = [
    "COV_NAMES",
    "Intersection",
    "IntersectionStatus",
    "Mesh",
    "PointCloud",
    "cloud_from_dense",
    "cloud_from_intersection",
    "cloud_from_matches",
    "colour_from_image",
    "edge_lengths_mm",
    "forward_intersection",
    "find_blunders",
    "BlunderRule",
    "BLUNDER_RULES",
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
