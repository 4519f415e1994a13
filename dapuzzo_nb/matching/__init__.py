"""matching step: adaptive least squares matching (affine and second-order shape functions, inverse
compositional and forward), approximation searches, multi-image matching, and the dense matching strategy of
thesis chapter 4 (seeds, ROI, region growing, filters).

Kernel interfaces for other numba code: :mod:`dapuzzo_nb.matching.lsm_kernels` and
:mod:`dapuzzo_nb.matching.lsm_core` (docs/lsm.md). Dense matching: docs/matching.md.
"""

from dapuzzo_nb.matching.dense import DenseResult, MatchingWarning, match_dense, status_summary
from dapuzzo_nb.matching.filters import grid_regularization, neighbourhood_filter
from dapuzzo_nb.matching.growing import GrowResult, grow
from dapuzzo_nb.matching.lsm import LSMParams, LSMResult, epipolar_lines, lsm_rows, match_points, prepare_image
from dapuzzo_nb.matching.lsm_trace import LSMTrace, resample_patch, trace_point
from dapuzzo_nb.matching.multi import MultiResult, match_multi, match_multi_cameras
from dapuzzo_nb.matching.presets import DenseParams, dense_preset, dense_preset_names, lsm_preset, lsm_preset_names
from dapuzzo_nb.matching.roi import overlap_mask, polygon_mask, voronoi_labels
from dapuzzo_nb.matching.search import SearchResult, epipolar_paths, ncc_search_box, ncc_search_epipolar
from dapuzzo_nb.matching.seeds import SeedMatches, match_seeds

__all__ = [
    "DenseParams",
    "DenseResult",
    "GrowResult",
    "MatchingWarning",
    "SeedMatches",
    "dense_preset",
    "dense_preset_names",
    "grid_regularization",
    "grow",
    "match_dense",
    "match_seeds",
    "neighbourhood_filter",
    "overlap_mask",
    "polygon_mask",
    "status_summary",
    "voronoi_labels",
    "LSMParams",
    "LSMResult",
    "LSMTrace",
    "MultiResult",
    "SearchResult",
    "epipolar_lines",
    "epipolar_paths",
    "lsm_preset",
    "lsm_preset_names",
    "lsm_rows",
    "match_multi",
    "match_multi_cameras",
    "match_points",
    "ncc_search_box",
    "ncc_search_epipolar",
    "prepare_image",
    "resample_patch",
    "trace_point",
]
