"""Validation against a CMM reference (thesis chapter 6): ICP alignment, point-to-surface
distances and the statistics of tables 6.1–6.4 (the HTML/JSON reports: :mod:`dapuzzo_nb.viz.report`).

See docs/compare.md. Lengths in mm; transforms map reference → cloud frame.
"""

from dapuzzo_nb.compare.distances import (
    METHODS,
    STATUS_DEGENERATE,
    STATUS_OK,
    STATUS_OUTSIDE,
    Mesh25D,
    PointDistances,
    cloud_spacing_mm,
    estimate_normals,
    facet_error_mm,
    mesh_25d,
    point_distances,
    viewing_side,
)
from dapuzzo_nb.compare.icp import (
    Alignment,
    align,
    apply_transform,
    coarse_alignment,
    detect_unit_mismatch,
    icp_point_to_plane,
    rotation_angle_deg,
)
from dapuzzo_nb.compare.pipeline import ComparisonResult, SurfaceStats, compare_cloud_to_reference, surface_to_surface
from dapuzzo_nb.compare.stats import (
    DistanceStats,
    consistency_table,
    distance_stats,
    table_6_1,
    table_6_2,
    table_6_3,
    table_6_4,
    tolerance_bands,
)

__all__ = [
    "METHODS",
    "STATUS_DEGENERATE",
    "STATUS_OK",
    "STATUS_OUTSIDE",
    "Alignment",
    "ComparisonResult",
    "DistanceStats",
    "Mesh25D",
    "PointDistances",
    "SurfaceStats",
    "align",
    "apply_transform",
    "cloud_spacing_mm",
    "coarse_alignment",
    "compare_cloud_to_reference",
    "consistency_table",
    "detect_unit_mismatch",
    "distance_stats",
    "estimate_normals",
    "facet_error_mm",
    "icp_point_to_plane",
    "mesh_25d",
    "point_distances",
    "rotation_angle_deg",
    "surface_to_surface",
    "table_6_1",
    "table_6_2",
    "table_6_3",
    "table_6_4",
    "tolerance_bands",
    "viewing_side",
]
