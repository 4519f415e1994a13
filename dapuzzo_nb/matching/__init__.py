"""matching step: adaptive least squares matching (affine and second order), approximation searches,
multi-image matching, and the dense matching strategy of thesis chapter 4 (seeds, ROI, region growing,
filters).

Kernel interfaces for other numba code: :mod:`dapuzzo_nb.matching.lsm_kernels` (docs/lsm.md) and
:mod:`dapuzzo_nb.matching.lsm_quadratic` (docs/lsm_quadratic.md). Dense matching: docs/matching.md.
"""

from dapuzzo_nb.matching.dense import (
    DenseResult,
    MatchingWarning,
    cloud_from_dense,
    match_dense,
    measure_session,
    status_summary,
)
from dapuzzo_nb.matching.filters import grid_regularization, neighbourhood_filter
from dapuzzo_nb.matching.growing import GrowResult, grow
from dapuzzo_nb.matching.lsm import (
    LSM_PRESETS,
    LSMParams,
    LSMResult,
    LSMTrace,
    epipolar_lines,
    match_points,
    prepare_image,
    resample_patch,
    trace_point,
)
from dapuzzo_nb.matching.lsm_quadratic import match_points_quadratic
from dapuzzo_nb.matching.multi import MultiResult, match_multi, match_multi_cameras
from dapuzzo_nb.matching.presets import DENSE_PRESETS, DenseParams, dense_preset
from dapuzzo_nb.matching.roi import overlap_mask, polygon_mask, voronoi_labels
from dapuzzo_nb.matching.search import SearchResult, epipolar_paths, ncc_search_box, ncc_search_epipolar
from dapuzzo_nb.matching.seeds import SeedMatches, match_seeds
from dapuzzo_nb.matching.status import LSMStatus, status_names

__all__ = [
    "DENSE_PRESETS",
    "DenseParams",
    "DenseResult",
    "GrowResult",
    "MatchingWarning",
    "SeedMatches",
    "cloud_from_dense",
    "dense_preset",
    "grid_regularization",
    "grow",
    "match_dense",
    "match_points_quadratic",
    "match_seeds",
    "measure_session",
    "neighbourhood_filter",
    "overlap_mask",
    "polygon_mask",
    "status_summary",
    "voronoi_labels",
    "LSM_PRESETS",
    "LSMParams",
    "LSMResult",
    "LSMStatus",
    "LSMTrace",
    "MultiResult",
    "SearchResult",
    "epipolar_lines",
    "epipolar_paths",
    "match_multi",
    "match_multi_cameras",
    "match_points",
    "ncc_search_box",
    "ncc_search_epipolar",
    "prepare_image",
    "resample_patch",
    "status_names",
    "trace_point",
]
