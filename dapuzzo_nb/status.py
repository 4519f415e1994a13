"""The one status space of every per-point result (LSM, growing, filters, intersection, comparison,
tracking, trajectory filters, key-points).

Every per-point (or per-node, per point-frame) result carries one of these codes; ``OK`` (0) is the only
accepted value, and a position that is NaN always has a non-zero status. Every code is distinct across
the steps, so a status column can be read without knowing which step wrote it. Numba kernels use the
module-level integer constants (compile-time constants in nopython code); Python code uses
:class:`Status` and :func:`status_name` / :func:`status_names` / :func:`status_counts`.

Ranges: 0 accepted; 1-19 least squares matching and its searches; 20-29 dense growing and its grid;
30-39 grid filters; 40-49 forward intersection; 50-59 comparison with a reference; 60-79 tracking;
80-89 trajectory filters; 90-99 key-points. The grid states ``OUTSIDE_ROI`` and ``NOT_REACHED`` are
negative (they are not results of an attempt).
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

# ---- accepted ------------------------------------------------------------------------------------
OK = 0  #: converged / measured / tracked and passed every check

# ---- least squares matching (thesis 4.1.4, 4.2.3, 7.5.2; Gruen 1985) -------------------------------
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
SEARCH_AMBIGUOUS = 13  #: approximation search: the correlation peak does not stand out (a second one nearly as high)

# ---- dense growing (thesis 4.2.3) ----------------------------------------------------------------
NO_PARENT = 20  #: the neighbour that would start this node was not matched in this search image
NOT_TRIED = 21  #: not tried in this search image: the node could no longer reach min_images
OUTSIDE_ROI = -2  #: grid state: not a grid node of the ROI
NOT_REACHED = -1  #: grid state: in the ROI, never reached by the growing

# ---- grid filters (thesis 4.3.1, 4.3.2) ----------------------------------------------------------
FILTER_GRID = 30  #: removed by the grid regularization
FILTER_NEIGHBOURHOOD = 31  #: removed by the neighbourhood filter

# ---- forward intersection (thesis 5.1.1) ---------------------------------------------------------
TOO_FEW_RAYS = 40  #: fewer than two rays
ILL_CONDITIONED = 41  #: near-parallel rays (intersection angle below min_angle_deg)
BEHIND_CAMERA = 42  #: the intersected point lies behind a camera
BLUNDER = 43  #: σ or a ray residual above the blunder rule

# ---- comparison with a reference (thesis 6.3.2) --------------------------------------------------
DEGENERATE_SUPPORT = 50  #: no well-shaped local support (e.g. all neighbours collinear)
OUTSIDE_CLOUD = 51  #: the reference point lies beyond the measured cloud's footprint

# ---- tracking (thesis 7.1.1, 7.2.1; fig. 7.4, 7.6) -----------------------------------------------
TRACK_SEARCH_FAILED = 60  #: no cross-correlation peak in the search box (twice: small/first and large box)
TRACK_TEMPORAL_REJECTED = 61  #: temporal LSM failed its quality control in both tries
TRACK_SPATIAL_REJECTED = 62  #: spatial LSM at the temporal result failed in both tries
TRACK_MAX_DIFF = 63  #: temporal and spatial LSM differ by more than max diff in both tries
TRACK_LEFT_IMAGE = 64  #: the point left the image of a camera (search box or patch outside)
TRACK_OCCLUDED = 65  #: the surface turned away from / was hidden in a camera (fewer than two rays left)
TRACK_NO_3D = 66  #: forward intersection failed (see the intersection codes) for the tracked rays
TRACK_END_OF_SEQUENCE = 67  #: the sequence (or the requested frame range) ended
TRACK_MISSING_FRAME = 68  #: a camera's image of the next frame is missing or unreadable

# ---- trajectory filters (thesis 7.2.2, 7.5.4) ----------------------------------------------------
FILTER_MIN_FRAMES = 80  #: trajectory shorter than min frame: removed
FILTER_VELOCITY = 81  #: truncated where the velocity exceeds max velocity
FILTER_ACCELERATION = 82  #: truncated where the acceleration exceeds max acceleration
FILTER_UNIFORMITY_MAGNITUDE = 83  #: truncated: |v| differs from the voxel mean by more than max difference
FILTER_UNIFORMITY_ANGLE = 84  #: truncated: the direction differs from the voxel mean by more than max angle
FILTER_UNIFORMITY_NEIGHBOURS = 85  #: truncated: velocity significantly off its neighbours' median ("neighbours")
FILTER_UNIFORMITY_DRIFT = 86  #: truncated: displacement over a window significantly off its neighbours' ("neighbours")

# ---- key-points (thesis 7.3) ---------------------------------------------------------------------
KEYPOINT_EMPTY = 90  #: no trajectory inside the key-point's cube: the key-point stops
KEYPOINT_NOT_DEFINED = 91  #: before the key-point was defined / after it stopped


class Status(IntEnum):
    """Every status code by name (values are the module constants)."""

    OK = OK
    NOT_CONVERGED = NOT_CONVERGED
    SINGULAR = SINGULAR
    LEFT_IMAGE = LEFT_IMAGE
    TEMPLATE_BORDER = TEMPLATE_BORDER
    SIGMA0_EXCEEDED = SIGMA0_EXCEEDED
    SIGMA_XY_EXCEEDED = SIGMA_XY_EXCEEDED
    SHIFT_EXCEEDED = SHIFT_EXCEEDED
    EPIPOLAR_EXCEEDED = EPIPOLAR_EXCEEDED
    ZNCC_LOW = ZNCC_LOW
    DIVERGED = DIVERGED
    INVALID_INPUT = INVALID_INPUT
    SEARCH_FAILED = SEARCH_FAILED
    SEARCH_AMBIGUOUS = SEARCH_AMBIGUOUS
    NO_PARENT = NO_PARENT
    NOT_TRIED = NOT_TRIED
    OUTSIDE_ROI = OUTSIDE_ROI
    NOT_REACHED = NOT_REACHED
    FILTER_GRID = FILTER_GRID
    FILTER_NEIGHBOURHOOD = FILTER_NEIGHBOURHOOD
    TOO_FEW_RAYS = TOO_FEW_RAYS
    ILL_CONDITIONED = ILL_CONDITIONED
    BEHIND_CAMERA = BEHIND_CAMERA
    BLUNDER = BLUNDER
    DEGENERATE_SUPPORT = DEGENERATE_SUPPORT
    OUTSIDE_CLOUD = OUTSIDE_CLOUD
    TRACK_SEARCH_FAILED = TRACK_SEARCH_FAILED
    TRACK_TEMPORAL_REJECTED = TRACK_TEMPORAL_REJECTED
    TRACK_SPATIAL_REJECTED = TRACK_SPATIAL_REJECTED
    TRACK_MAX_DIFF = TRACK_MAX_DIFF
    TRACK_LEFT_IMAGE = TRACK_LEFT_IMAGE
    TRACK_OCCLUDED = TRACK_OCCLUDED
    TRACK_NO_3D = TRACK_NO_3D
    TRACK_END_OF_SEQUENCE = TRACK_END_OF_SEQUENCE
    TRACK_MISSING_FRAME = TRACK_MISSING_FRAME
    FILTER_MIN_FRAMES = FILTER_MIN_FRAMES
    FILTER_VELOCITY = FILTER_VELOCITY
    FILTER_ACCELERATION = FILTER_ACCELERATION
    FILTER_UNIFORMITY_MAGNITUDE = FILTER_UNIFORMITY_MAGNITUDE
    FILTER_UNIFORMITY_ANGLE = FILTER_UNIFORMITY_ANGLE
    FILTER_UNIFORMITY_NEIGHBOURS = FILTER_UNIFORMITY_NEIGHBOURS
    FILTER_UNIFORMITY_DRIFT = FILTER_UNIFORMITY_DRIFT
    KEYPOINT_EMPTY = KEYPOINT_EMPTY
    KEYPOINT_NOT_DEFINED = KEYPOINT_NOT_DEFINED


#: a step that discards more than this share of its input says so in its result's messages, naming the rule
#: (seeds, filters, forward intersection; docs/matching.md "Messages")
DISCARD_REPORT_SHARE = 0.05


def discard_message(step: str, n_discarded: int, n_input: int, rule: str, share: float | None = None) -> str | None:
    """``"<step>: <n> of <m> <…> (p %) removed by <rule>"`` when more than ``share`` (default
    :data:`DISCARD_REPORT_SHARE`) of the input was discarded, else None."""
    share = DISCARD_REPORT_SHARE if share is None else float(share)
    if n_input <= 0 or n_discarded <= share * n_input:
        return None
    return f"{step}: {int(n_discarded)} of {int(n_input)} ({100.0 * n_discarded / n_input:.1f} %) removed by {rule}"


def status_name(code) -> str:
    """Lower-case name of one code ('ok', 'sigma0_exceeded', …); unknown codes → 'unknown_<code>'."""
    try:
        return Status(int(code)).name.lower()
    except ValueError:
        return f"unknown_{int(code)}"


def status_names(codes) -> list[str]:
    """Names of an array of codes (see :func:`status_name`)."""
    return [status_name(c) for c in np.asarray(codes).ravel()]


def status_counts(codes) -> dict[str, int]:
    """{name: count} of an array of codes, in increasing code order."""
    vals, counts = np.unique(np.asarray(codes).astype(np.int64).ravel(), return_counts=True)
    return {status_name(v): int(c) for v, c in zip(vals, counts)}


__all__ = ["Status", "status_name", "status_names", "status_counts", "DISCARD_REPORT_SHARE", "discard_message"]
