"""Serial numba helpers for many small camera-model calls (calibration and target rendering).

``Camera.project`` / ``Camera.rays`` use parallel kernels whose thread start costs ~10–15 ms per call on
a loaded 2-core machine whatever the number of points; calibration calls them thousands of times with
a handful of points (eccentricity, triangulation), so these serial versions call the same packed
kernels (:mod:`dapuzzo_nb.camera.kernels`) in a plain loop.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dapuzzo_nb.camera import kernels as K


@njit(cache=True, nogil=True)
def _project_serial(cam, pts):
    n = pts.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        u, v = K.project_point(cam, pts[i, 0], pts[i, 1], pts[i, 2])
        out[i, 0] = u
        out[i, 1] = v
    return out


@njit(cache=True, nogil=True)
def _rays_serial(cam, uv, tol_px):
    n = uv.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        d0, d1, d2 = K.pixel_to_ray_point(cam, uv[i, 0], uv[i, 1], tol_px)
        out[i, 0] = d0
        out[i, 1] = d1
        out[i, 2] = d2
    return out


def project(cam, xyz_mm) -> np.ndarray:
    """Like :meth:`Camera.project` (n, 3) [mm] → (n, 2) [px], serial."""
    return _project_serial(cam.packed(), np.ascontiguousarray(np.asarray(xyz_mm, float).reshape(-1, 3)))


def rays(cam, uv, tol_px: float = 1e-7) -> np.ndarray:
    """Like :meth:`Camera.rays` (n, 2) [px] → unit directions (n, 3), serial."""
    return _rays_serial(cam.packed(), np.ascontiguousarray(np.asarray(uv, float).reshape(-1, 2)), float(tol_px))
