"""Calibration and orientation (thesis 8.1.1, 8.2.1, A.2.2, B.4): coded reference field, ChArUco boards,
reference bar, automatic approximations, self-calibrating bundle adjustment with covariances.

Entry points: :func:`calibrate_session` (a session folder → :class:`CalibrationResult`),
:func:`calibrate_rigid` / :func:`calibrate_bar` (from observations), :func:`adjust` (the bundle),
the smart change of orientation :func:`pan`, :func:`zoom`, :func:`rotate` (eq. A.1–A.3).
"""

from .bundle import DEFAULT_FREE, INTERIOR, BundleProblem, BundleResult, adjust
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

__all__ = [
    "DEFAULT_FREE",
    "INTERIOR",
    "BundleProblem",
    "BundleResult",
    "CalibrationResult",
    "FieldPoints",
    "Observations",
    "TargetSpec",
    "adjust",
    "calibrate_bar",
    "calibrate_rigid",
    "calibrate_session",
    "detect_bright_blobs",
    "detect_charuco",
    "detect_markers",
    "measure_circle",
    "pan",
    "parse_target",
    "read_reference_field",
    "residual_figure",
    "rotate",
    "session_images",
    "write_opencv",
    "write_openptv_all",
    "write_report",
    "write_result_toml",
    "zoom",
]
