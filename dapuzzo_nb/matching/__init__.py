"""matching step: adaptive least squares matching, approximation searches, multi-image matching.

Kernel interface for other numba code: :mod:`dapuzzo_nb.matching.lsm_kernels` (docs/lsm.md).
"""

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
from dapuzzo_nb.matching.multi import MultiResult, match_multi, match_multi_cameras
from dapuzzo_nb.matching.search import SearchResult, epipolar_paths, ncc_search_box, ncc_search_epipolar
from dapuzzo_nb.matching.status import LSMStatus, status_names

__all__ = [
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
