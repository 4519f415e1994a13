"""matching step: adaptive least squares matching, approximation searches, multi-image matching."""

from dapuzzo_nb.matching.lsm import LSM_PRESETS, LSMParams, LSMResult, epipolar_lines, match_points, prepare_image
from dapuzzo_nb.matching.status import LSMStatus, status_names

__all__ = [
    "LSM_PRESETS",
    "LSMParams",
    "LSMResult",
    "LSMStatus",
    "epipolar_lines",
    "match_points",
    "prepare_image",
    "status_names",
]
