""" "Smart change of orientation" (thesis appendix A.2.2, fig. A.5; equations A.1–A.3 of A.2.5).

The user moves the back-projected control points; the camera's exterior orientation follows. R
(camera → object) has the camera axes as columns: r_·1 = image x (right), r_·2 = image y (up),
r_·3 = backwards (the camera looks along −r_·3). Distances in mm, angles in radians.
"""

from __future__ import annotations

import numpy as np

from dapuzzo_nb.camera import Camera
from dapuzzo_nb.errors import InputError


def zoom(camera: Camera, d_zoom_mm: float) -> Camera:
    """Eq. A.1: move the projection centre along the viewing axis, ΔX0 = r_·3 · Δzoom (positive: away)."""
    return camera.replace(projection_centre_mm=camera.projection_centre_mm + camera.rotation[:, 2] * float(d_zoom_mm))


def pan(camera: Camera, d_hor_mm: float, d_vert_mm: float) -> Camera:
    """Eq. A.2: move the projection centre in the image plane, ΔX0 = r_·1 Δhor + r_·2 Δvert."""
    R = camera.rotation
    return camera.replace(
        projection_centre_mm=camera.projection_centre_mm + R[:, 0] * float(d_hor_mm) + R[:, 1] * float(d_vert_mm)
    )


def rotate(camera: Camera, alpha1: float, alpha2: float, centre_mm) -> Camera:
    """Eq. A.3: orbit the camera about ``centre_mm`` by α1 about its vertical axis, then α2 about its
    (new) horizontal axis [rad]; the direction turns with it, so the centre keeps its image position.

    The rotation matrix follows eq. A.3 (r'' from r'); the projection centre is rotated about the
    centre exactly, which is eq. A.3's ΔX0 when one of the angles is zero and the centre lies on the
    optical axis at distance d.
    """
    R = camera.rotation
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    c1, s1 = np.cos(alpha1), np.sin(alpha1)
    c2, s2 = np.cos(alpha2), np.sin(alpha2)
    x2 = x * c1 - z * s1
    z1 = x * s1 + z * c1
    y2 = y * c2 + z1 * s2
    z2 = -y * s2 + z1 * c2
    R2 = np.column_stack([x2, y2, z2])
    centre = np.asarray(centre_mm, float).reshape(3)
    if not np.isfinite(centre).all():
        raise InputError("rotation centre must be finite [mm]")
    # rotation (object frame) taking the old axes to the new ones
    Q = R2 @ R.T
    X0 = centre + Q @ (camera.projection_centre_mm - centre)
    return camera.replace(rotation=R2, projection_centre_mm=X0)


def rotate_thesis_delta(camera: Camera, alpha1: float, alpha2: float, d_mm: float) -> np.ndarray:
    """ΔX0 of eq. A.3 literally (for comparison with :func:`rotate`): distance d to the centre [mm]."""
    R = camera.rotation
    s1, c1 = np.sin(alpha1 / 2), np.cos(alpha1 / 2)
    s2, c2 = np.sin(alpha2 / 2), np.cos(alpha2 / 2)
    return 2 * d_mm * (R[:, 0] * s1 * c1 - R[:, 2] * s1**2 - R[:, 1] * s2 * c2 - R[:, 2] * s2**2)


def drag_to_pan(camera: Camera, du_px: float, dv_px: float, distance_mm: float) -> tuple[float, float]:
    """Object-space pan (Δhor, Δvert) [mm] that moves points at ``distance_mm`` by (du, dv) pixels.

    Moving the camera right moves the points left, so the signs are opposite; v is down in pixels.
    """
    sx = camera.pixel_mm[0] * distance_mm / camera.c_mm
    sy = camera.pixel_mm[1] * distance_mm / camera.c_mm
    return -du_px * sx, dv_px * sy


def drag_to_rotation(camera: Camera, du_px: float, dv_px: float) -> tuple[float, float]:
    """Angles (α1, α2) [rad] of :func:`rotate` that roughly follow a drag of (du, dv) pixels."""
    fx, fy = camera.focal_px
    return float(np.arctan(du_px / fx)), float(np.arctan(dv_px / fy))
