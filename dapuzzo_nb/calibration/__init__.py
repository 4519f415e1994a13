"""Calibration and orientation (thesis 8.1.1, 8.2.1, A.2.2, B.4): coded reference field, ChArUco boards,
chessboards, reference bar, automatic approximations, self-calibrating bundle adjustment with covariances,
stereo quantities (baseline, relative orientation, epipolar error) and the pose jackknife.

Entry points: :func:`calibrate_session` (a session folder → :class:`CalibrationResult`),
:func:`calibrate_chessboard` (a session and a :class:`Chessboard`), :func:`calibrate_rigid` /
:func:`calibrate_bar` (from observations), :func:`adjust` (the bundle), :func:`leave_one_pose_out`,
the smart change of orientation :func:`pan`, :func:`zoom`, :func:`rotate` (eq. A.1–A.3).
"""

from .bundle import DEFAULT_FREE, INTERIOR, BundleProblem, BundleResult, adjust
from .chessboard import Chessboard, ChessboardOptions, calibrate_chessboard, measure_chessboard
from .core import CalibrationResult, Observations, calibrate_bar, calibrate_rigid, session_images
from .export import residual_figure, write_opencv, write_openptv_all, write_report, write_result_toml
from .measure import (
    FieldPoints,
    detect_bright_blobs,
    detect_charuco,
    detect_markers,
    measure_circle,
    read_reference_field,
)
from .session import TargetSpec, calibrate_session, parse_target
from .smart import pan, rotate, zoom
from .stereo import epipolar_distances_px, relative_orientation
from .validate import leave_one_pose_out, truth_projection_error

__all__ = [
    "DEFAULT_FREE",
    "INTERIOR",
    "BundleProblem",
    "BundleResult",
    "CalibrationResult",
    "Chessboard",
    "ChessboardOptions",
    "FieldPoints",
    "Observations",
    "TargetSpec",
    "adjust",
    "calibrate_bar",
    "calibrate_chessboard",
    "calibrate_rigid",
    "calibrate_session",
    "detect_bright_blobs",
    "detect_charuco",
    "detect_markers",
    "epipolar_distances_px",
    "leave_one_pose_out",
    "measure_chessboard",
    "measure_circle",
    "pan",
    "parse_target",
    "read_reference_field",
    "relative_orientation",
    "residual_figure",
    "rotate",
    "session_images",
    "truth_projection_error",
    "write_opencv",
    "write_openptv_all",
    "write_report",
    "write_result_toml",
    "zoom",
]
