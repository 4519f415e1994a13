"""Camera models and conversions (thesis ch. 3; anchors.md §2).

Public entry points: :class:`Camera`, :func:`read_calibration`, :func:`write_calibration`,
:func:`epipolar_curve`, :func:`undistort_image`, OpenCV conversion :func:`to_opencv` / :func:`from_opencv`.
"""

from .calibration_file import CalibrationError, ConversionWarning, read_calibration, write_calibration
from .model import (
    Camera,
    angles_from_rotation,
    epipolar_curve,
    epipolar_line,
    look_at_rotation,
    rotation_from_angles,
    undistort_image,
)
from .opencv import OpenCVCamera, from_opencv, opencv_skew_residual_px, to_opencv
from .openptv import (
    ConversionReport,
    camera_to_openptv,
    openptv_to_camera,
    pixels_from_openptv,
    pixels_to_openptv,
    read_openptv,
    write_openptv,
)

__all__ = [
    "Camera",
    "CalibrationError",
    "ConversionReport",
    "ConversionWarning",
    "camera_to_openptv",
    "openptv_to_camera",
    "pixels_from_openptv",
    "pixels_to_openptv",
    "read_openptv",
    "write_openptv",
    "OpenCVCamera",
    "angles_from_rotation",
    "epipolar_curve",
    "epipolar_line",
    "from_opencv",
    "look_at_rotation",
    "opencv_skew_residual_px",
    "read_calibration",
    "rotation_from_angles",
    "to_opencv",
    "undistort_image",
    "write_calibration",
]
