"""Per-point status codes of least squares matching and the approximation searches (docs/lsm.md).

Every per-point result carries one of these codes; 0 is the only accepted value. A position that is
NaN always has a non-zero status.
"""

from __future__ import annotations

from enum import IntEnum


class LSMStatus(IntEnum):
    """Outcome of one point (thesis 4.2.3 / 7.5.2 quality control; Gruen 1985)."""

    ACCEPTED = 0  #: converged and passed every quality check
    NOT_CONVERGED = 1  #: max_iterations reached without meeting the convergence thresholds
    SINGULAR = 2  #: the shift is not determinable (no texture in some direction): normal matrix singular
    LEFT_IMAGE = 3  #: the search patch left the search image during the iterations
    TEMPLATE_BORDER = 4  #: the template patch is not entirely inside the template image
    SIGMA0_EXCEEDED = 5  #: sigma0 > max_sigma0 (grey levels)
    SIGMA_XY_EXCEEDED = 6  #: sigma_x or sigma_y > max_sigma_xy (pixels)
    SHIFT_EXCEEDED = 7  #: |displacement from the start| > max_shift_xy in x or y (pixels)
    EPIPOLAR_EXCEEDED = 8  #: distance to the epipolar line > max_epipolar_px (pixels)
    ZNCC_LOW = 9  #: ZNCC of the final patches < min_zncc
    DIVERGED = 10  #: the affine warp degenerated (det <= 0, scale outside 1/4..4) or NaN appeared
    INVALID_INPUT = 11  #: NaN/inf approximation or template point
    SEARCH_FAILED = 12  #: approximation search: no correlation peak above the threshold / inside the image


def status_names(codes) -> list[str]:
    """Names of an array of status codes (unknown codes → 'UNKNOWN_<code>')."""
    out = []
    for c in codes:
        try:
            out.append(LSMStatus(int(c)).name)
        except ValueError:
            out.append(f"UNKNOWN_{int(c)}")
    return out
