"""Exact conversion between the thesis camera model and OpenCV's pinhole + Brown model.

OpenCV: K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]], dist = (k1, k2, p1, p2, k3) on normalized
coordinates, R, t world → camera (x right, y down, z forward), integers are pixel centres.

The two models coincide except for the shear: it maps exactly to the skew K[0, 1], but most OpenCV
functions (``cv2.projectPoints``, ``cv2.undistort``) ignore the skew. :func:`to_opencv` therefore
reports the projection residual that dropping it would cause.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dapuzzo_nb.errors import InputError

from .model import Camera

_FLIP = np.diag([1.0, -1.0, -1.0])  # thesis camera frame (y up, z back) ↔ OpenCV (y down, z fwd)
NOMINAL_PIXEL_MM = 0.001  # used when a file gives no pixel size: the geometry does not depend on it


@dataclass(frozen=True)
class OpenCVCamera:
    """OpenCV parameters: K (3×3), dist (5,), R (3×3) and t (3,) [mm] world → camera, size (w, h)."""

    name: str
    size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray

    @property
    def rvec(self) -> np.ndarray:
        return cv2.Rodrigues(self.R)[0].ravel()


def to_opencv(cam: Camera) -> OpenCVCamera:
    """Thesis camera → OpenCV parameters (exact; see the module note on the skew)."""
    c = cam.c_mm
    px, py = cam.pixel_mm
    cx, cy = cam.principal_point_px
    Kmat = np.array(
        [
            [cam.sc * c / px, np.sin(cam.sh) * c / px, cx],
            [0.0, np.cos(cam.sh) * c / py, cy],
            [0.0, 0.0, 1.0],
        ]
    )
    dist = np.array([cam.k1 * c**2, cam.k2 * c**4, -cam.p2 * c, cam.p1 * c, cam.k3 * c**6])
    R = _FLIP @ cam.rotation.T
    t = -R @ cam.projection_centre_mm
    return OpenCVCamera(cam.name, cam.size, Kmat, dist, R, t)


def from_opencv(
    name: str,
    size,
    K,
    dist,
    R=None,
    t=None,
    *,
    rvec=None,
    pixel_mm: tuple[float, float] | float | None = None,
) -> Camera:
    """OpenCV parameters → thesis camera. ``dist`` may hold 4, 5 or more terms (beyond k3 must be 0).

    ``pixel_mm`` (square pixels assumed when a float) sets the metric scale of the sensor; without it
    a nominal 1 µm pixel is used (all projections are unaffected).
    """
    Km = np.asarray(K, float).reshape(3, 3)
    d = np.zeros(5)
    dd = np.asarray(dist, float).ravel()
    if dd.size > 5 and np.any(dd[5:] != 0):
        raise InputError(f"camera {name!r}: rational/thin-prism OpenCV distortion terms are not in the thesis model")
    d[: min(5, dd.size)] = dd[:5]
    if R is None:
        if rvec is None:
            raise InputError(f"camera {name!r}: give the rotation R or rvec")
        R = cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))[0]
    R = np.asarray(R, float).reshape(3, 3)
    t = np.zeros(3) if t is None else np.asarray(t, float).reshape(3)
    if pixel_mm is None:
        pixel_mm = NOMINAL_PIXEL_MM
    if np.isscalar(pixel_mm):
        pixel_mm = (float(pixel_mm), float(pixel_mm))
    px, py = pixel_mm
    fx, s, cx, fy, cy = Km[0, 0], Km[0, 1], Km[0, 2], Km[1, 1], Km[1, 2]
    # fy = cos(sh) c / py ; s = sin(sh) c / px ; fx = sc c / px
    c_cos = fy * py
    c_sin = s * px
    c = float(np.hypot(c_cos, c_sin))
    sh = float(np.arctan2(c_sin, c_cos))
    sc = float(fx * px / c)
    w, h = int(size[0]), int(size[1])
    xh = (cx - (w - 1) * 0.5) * px
    yh = -(cy - (h - 1) * 0.5) * py
    rotation = (_FLIP @ R).T
    X0 = -R.T @ t
    k1, k2, p1cv, p2cv, k3 = d
    return Camera(
        name,
        (w, h),
        c,
        (px, py),
        X0,
        rotation,
        xh_mm=float(xh),
        yh_mm=float(yh),
        k1=k1 / c**2,
        k2=k2 / c**4,
        k3=k3 / c**6,
        p1=p2cv / c,
        p2=-p1cv / c,
        sc=sc,
        sh=sh,
    )


def opencv_skew_residual_px(cam: Camera, n: int = 10_000, seed: int = 0) -> float:
    """Max pixel difference between our projection and ``cv2.projectPoints`` (which ignores the skew)."""
    rng = np.random.default_rng(seed)
    w, h = cam.size
    uv = np.column_stack([rng.uniform(0, w - 1, n), rng.uniform(0, h - 1, n)])
    rays = cam.rays(uv)
    pts = cam.projection_centre_mm + rays * 1000.0
    ocv = to_opencv(cam)
    proj, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), ocv.rvec, ocv.t, ocv.K, ocv.dist)
    return float(np.abs(proj.reshape(-1, 2) - cam.project(pts)).max())
