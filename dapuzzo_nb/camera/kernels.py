"""Numba kernels of the collinearity camera model (thesis ch. 3; anchors.md §2).

Every kernel takes the camera packed into one float64 vector (see :data:`P_*` indices and
:meth:`dapuzzo_nb.camera.Camera.packed`) so that it can be called from other numba kernels
(matching, intersection, bundle adjustment) without Python objects.

Conventions
-----------
- Object space: millimetres, right-handed.
- Camera frame: x right, y up, z backwards (the camera looks along -z); ``rotation`` R maps camera
  axes to object axes (columns are the camera axes in object space); R = Rx(ω) Ry(φ) Rz(κ).
- Image metric coordinates [mm] on the sensor: origin at the sensor centre, x right, y up.
- Pixels: OpenCV convention, column u right, row v down, *integers are pixel centres*; the sensor
  centre is at ((w - 1) / 2, (h - 1) / 2).
- Distortion (Brown 1971 as in Beyer 1992 / OpenPTV ``ap_52``) is a function of the ideal image
  coordinates relative to the principal point: x_d = x̄ + Δx(x̄, ȳ), then affinity sc and shear sh:
  x' = sc·x_d − sin(sh)·y_d, y' = cos(sh)·y_d.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# indices into the packed camera vector
P_C, P_XH, P_YH, P_PX, P_PY, P_W, P_H = 0, 1, 2, 3, 4, 5, 6
P_K1, P_K2, P_K3, P_P1, P_P2, P_SC, P_SH = 7, 8, 9, 10, 11, 12, 13
P_X0 = 14  # X0, Y0, Z0 at 14, 15, 16
P_R = 17  # r11 r12 r13 r21 ... r33 (row-major) at 17..25
N_PACKED = 26


@njit(cache=True, nogil=True, fastmath=False)
def distort_metric(cam, xb, yb):
    """Ideal (x̄, ȳ) relative to the principal point [mm] → distorted, affine-sheared [mm]."""
    r2 = xb * xb + yb * yb
    radial = cam[P_K1] * r2 + cam[P_K2] * r2 * r2 + cam[P_K3] * r2 * r2 * r2
    p1 = cam[P_P1]
    p2 = cam[P_P2]
    xd = xb + xb * radial + p1 * (r2 + 2.0 * xb * xb) + 2.0 * p2 * xb * yb
    yd = yb + yb * radial + 2.0 * p1 * xb * yb + p2 * (r2 + 2.0 * yb * yb)
    sh = cam[P_SH]
    return cam[P_SC] * xd - np.sin(sh) * yd, np.cos(sh) * yd


@njit(cache=True, nogil=True, fastmath=False)
def distort_metric_jac(cam, xb, yb):
    """Jacobian d(x', y') / d(x̄, ȳ) of :func:`distort_metric` (2×2, row-major tuple)."""
    r2 = xb * xb + yb * yb
    k1 = cam[P_K1]
    k2 = cam[P_K2]
    k3 = cam[P_K3]
    p1 = cam[P_P1]
    p2 = cam[P_P2]
    radial = k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    drad = k1 + 2.0 * k2 * r2 + 3.0 * k3 * r2 * r2  # d radial / d r2
    # d r2/dx = 2x
    dxd_dx = 1.0 + radial + xb * drad * 2.0 * xb + p1 * 6.0 * xb + 2.0 * p2 * yb
    dxd_dy = xb * drad * 2.0 * yb + p1 * 2.0 * yb + 2.0 * p2 * xb
    dyd_dx = yb * drad * 2.0 * xb + 2.0 * p1 * yb + p2 * 2.0 * xb
    dyd_dy = 1.0 + radial + yb * drad * 2.0 * yb + 2.0 * p1 * xb + p2 * 6.0 * yb
    sc = cam[P_SC]
    s = np.sin(cam[P_SH])
    c = np.cos(cam[P_SH])
    return (
        sc * dxd_dx - s * dyd_dx,
        sc * dxd_dy - s * dyd_dy,
        c * dyd_dx,
        c * dyd_dy,
    )


@njit(cache=True, nogil=True, fastmath=False)
def metric_to_pixel(cam, x, y):
    """Sensor metric coordinates [mm] (centre origin, y up) → pixel (u, v)."""
    u = (cam[P_W] - 1.0) * 0.5 + x / cam[P_PX]
    v = (cam[P_H] - 1.0) * 0.5 - y / cam[P_PY]
    return u, v


@njit(cache=True, nogil=True, fastmath=False)
def pixel_to_metric(cam, u, v):
    """Pixel (u, v) → sensor metric coordinates [mm] (centre origin, y up)."""
    x = (u - (cam[P_W] - 1.0) * 0.5) * cam[P_PX]
    y = -(v - (cam[P_H] - 1.0) * 0.5) * cam[P_PY]
    return x, y


@njit(cache=True, nogil=True, fastmath=False)
def camera_frame(cam, X, Y, Z):
    """Object point [mm] → camera-frame coordinates R^T (X − X0) [mm]."""
    dx = X - cam[P_X0]
    dy = Y - cam[P_X0 + 1]
    dz = Z - cam[P_X0 + 2]
    r = P_R
    xc = cam[r + 0] * dx + cam[r + 3] * dy + cam[r + 6] * dz
    yc = cam[r + 1] * dx + cam[r + 4] * dy + cam[r + 7] * dz
    zc = cam[r + 2] * dx + cam[r + 5] * dy + cam[r + 8] * dz
    return xc, yc, zc


@njit(cache=True, nogil=True, fastmath=False)
def project_point(cam, X, Y, Z):
    """Collinearity: object point [mm] → pixel (u, v); (nan, nan) behind the camera."""
    xc, yc, zc = camera_frame(cam, X, Y, Z)
    if zc >= 0.0:
        return np.nan, np.nan
    c = cam[P_C]
    xb = -c * xc / zc
    yb = -c * yc / zc
    xd, yd = distort_metric(cam, xb, yb)
    return metric_to_pixel(cam, xd + cam[P_XH], yd + cam[P_YH])


@njit(cache=True, nogil=True, fastmath=False)
def project_point_jac(cam, X, Y, Z):
    """Pixel (u, v) and Jacobian d(u, v)/d(X, Y, Z) [px/mm] as (u, v, j00, j01, j02, j10, j11, j12)."""
    xc, yc, zc = camera_frame(cam, X, Y, Z)
    if zc >= 0.0:
        n = np.nan
        return n, n, n, n, n, n, n, n
    c = cam[P_C]
    xb = -c * xc / zc
    yb = -c * yc / zc
    xd, yd = distort_metric(cam, xb, yb)
    u, v = metric_to_pixel(cam, xd + cam[P_XH], yd + cam[P_YH])
    a00, a01, a10, a11 = distort_metric_jac(cam, xb, yb)
    r = P_R
    # d xb / d(camera frame) = -c/zc * (1, 0, -xc/zc)
    f = -c / zc
    out = np.empty(6)
    for k in range(3):
        # column k of R^T wrt object coordinate k: d(xc,yc,zc)/dX_k = (R[k,0], R[k,1], R[k,2])
        dxc = cam[r + 3 * k + 0]
        dyc = cam[r + 3 * k + 1]
        dzc = cam[r + 3 * k + 2]
        dxb = f * (dxc - xc / zc * dzc)
        dyb = f * (dyc - yc / zc * dzc)
        dxm = a00 * dxb + a01 * dyb
        dym = a10 * dxb + a11 * dyb
        out[k] = dxm / cam[P_PX]
        out[3 + k] = -dym / cam[P_PY]
    return u, v, out[0], out[1], out[2], out[3], out[4], out[5]


@njit(cache=True, nogil=True, fastmath=False)
def undistort_metric(cam, xd, yd, tol_mm, max_iter):
    """Distorted (x', y') relative to the principal point [mm] → ideal (x̄, ȳ) by Newton iteration."""
    # invert affinity/shear exactly, then Newton on the full model
    xb = xd
    yb = yd
    for _ in range(max_iter):
        fx, fy = distort_metric(cam, xb, yb)
        ex = fx - xd
        ey = fy - yd
        if abs(ex) < tol_mm and abs(ey) < tol_mm:
            break
        a00, a01, a10, a11 = distort_metric_jac(cam, xb, yb)
        det = a00 * a11 - a01 * a10
        if det == 0.0:
            break
        xb -= (a11 * ex - a01 * ey) / det
        yb -= (-a10 * ex + a00 * ey) / det
    return xb, yb


@njit(cache=True, nogil=True, fastmath=False)
def pixel_to_ray_point(cam, u, v, tol_px):
    """Pixel → unit ray direction in object space (projection centre is the origin of the ray)."""
    x, y = pixel_to_metric(cam, u, v)
    tol_mm = tol_px * min(cam[P_PX], cam[P_PY])
    xb, yb = undistort_metric(cam, x - cam[P_XH], y - cam[P_YH], tol_mm, 50)
    # camera-frame direction (xb, yb, -c)
    dc0 = xb
    dc1 = yb
    dc2 = -cam[P_C]
    r = P_R
    d0 = cam[r + 0] * dc0 + cam[r + 1] * dc1 + cam[r + 2] * dc2
    d1 = cam[r + 3] * dc0 + cam[r + 4] * dc1 + cam[r + 5] * dc2
    d2 = cam[r + 6] * dc0 + cam[r + 7] * dc1 + cam[r + 8] * dc2
    n = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return d0 / n, d1 / n, d2 / n


# --- many points: a serial kernel per operation over [lo, hi), run in chunks by one parallel driver ---
OP_PROJECT, OP_PROJECT_JAC, OP_RAYS, OP_DISTORT, OP_UNDISTORT = 0, 1, 2, 3, 4
PARALLEL_MIN_POINTS = 4096  # below this, threads cost more than they save (measured: ~14 ms a call under load)
_CHUNK = 1024


@njit(cache=True, nogil=True, fastmath=False)
def _many_range(op, cam, src, out, jac, tol_px, lo, hi):
    """Apply operation ``op`` to rows lo..hi of ``src`` (points (n, 3) or pixels (n, 2))."""
    tol_mm = tol_px * min(cam[P_PX], cam[P_PY])
    for i in range(lo, hi):
        if op == OP_PROJECT:
            u, v = project_point(cam, src[i, 0], src[i, 1], src[i, 2])
            out[i, 0] = u
            out[i, 1] = v
        elif op == OP_PROJECT_JAC:
            res = project_point_jac(cam, src[i, 0], src[i, 1], src[i, 2])
            out[i, 0] = res[0]
            out[i, 1] = res[1]
            for k in range(3):
                jac[i, 0, k] = res[2 + k]
                jac[i, 1, k] = res[5 + k]
        elif op == OP_RAYS:
            d0, d1, d2 = pixel_to_ray_point(cam, src[i, 0], src[i, 1], tol_px)
            out[i, 0] = d0
            out[i, 1] = d1
            out[i, 2] = d2
        else:
            x, y = pixel_to_metric(cam, src[i, 0], src[i, 1])
            if op == OP_DISTORT:
                xd, yd = distort_metric(cam, x - cam[P_XH], y - cam[P_YH])
            else:
                xd, yd = undistort_metric(cam, x - cam[P_XH], y - cam[P_YH], tol_mm, 50)
            u, v = metric_to_pixel(cam, xd + cam[P_XH], yd + cam[P_YH])
            out[i, 0] = u
            out[i, 1] = v


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def _many_parallel(op, cam, src, out, jac, tol_px):
    n = src.shape[0]
    nchunks = (n + _CHUNK - 1) // _CHUNK
    for c in prange(nchunks):
        _many_range(op, cam, src, out, jac, tol_px, c * _CHUNK, min(n, (c + 1) * _CHUNK))


def many(op: int, cam, src, tol_px: float = 1e-7):
    """Run operation ``op`` (OP_*) over all rows of ``src``; threads only for large inputs.

    Returns ``out`` ((n, 2) pixels or (n, 3) ray directions) and, for OP_PROJECT_JAC, the Jacobians (n, 2, 3).
    """
    n = src.shape[0]
    out = np.empty((n, 3 if op == OP_RAYS else 2))
    jac = np.empty((n if op == OP_PROJECT_JAC else 0, 2, 3))
    if n >= PARALLEL_MIN_POINTS:
        _many_parallel(op, cam, src, out, jac, tol_px)
    else:
        _many_range(op, cam, src, out, jac, tol_px, 0, n)
    return (out, jac) if op == OP_PROJECT_JAC else out


@njit(cache=True, nogil=True, fastmath=False)
def bilinear(img, u, v):
    """Bilinear grey value at pixel (u, v) (integers are pixel centres); nan outside."""
    h, w = img.shape
    if u < 0.0 or v < 0.0 or u > w - 1.0 or v > h - 1.0:
        return np.nan
    i0 = int(np.floor(v))
    j0 = int(np.floor(u))
    if i0 >= h - 1:
        i0 = h - 2
    if j0 >= w - 1:
        j0 = w - 2
    fy = v - i0
    fx = u - j0
    return (
        img[i0, j0] * (1 - fx) * (1 - fy)
        + img[i0, j0 + 1] * fx * (1 - fy)
        + img[i0 + 1, j0] * (1 - fx) * fy
        + img[i0 + 1, j0 + 1] * fx * fy
    )


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def undistort_image_kernel(cam, img):
    """Appendix A.2.2 / fig. A.8: for each pixel of the new image, add the distortion and resample."""
    h, w = img.shape
    out = np.zeros((h, w))
    for i in prange(h):
        for j in range(w):
            x, y = pixel_to_metric(cam, float(j), float(i))
            xd, yd = distort_metric(cam, x - cam[P_XH], y - cam[P_YH])
            u, v = metric_to_pixel(cam, xd + cam[P_XH], yd + cam[P_YH])
            g = bilinear(img, u, v)
            if not np.isnan(g):
                out[i, j] = g
    return out


# ---- two-camera ray geometry (the grower's and the tracker's depth predictions) ------------------------
@njit(cache=True, nogil=True, fastmath=False)
def unit_ray(cam, u, v):
    """Unit direction of the ray through pixel (u, v)."""
    return pixel_to_ray_point(cam, u, v, 1e-4)


@njit(cache=True, nogil=True, fastmath=False)
def ray_depth(tcam, scam, tu, tv, su, sv):
    """Distance [mm] along the template ray of the midpoint of the two rays (NaN if parallel)."""
    d1x, d1y, d1z = unit_ray(tcam, tu, tv)
    d2x, d2y, d2z = unit_ray(scam, su, sv)
    wx = tcam[P_X0] - scam[P_X0]
    wy = tcam[P_X0 + 1] - scam[P_X0 + 1]
    wz = tcam[P_X0 + 2] - scam[P_X0 + 2]
    b = d1x * d2x + d1y * d2y + d1z * d2z
    d = d1x * wx + d1y * wy + d1z * wz
    e = d2x * wx + d2y * wy + d2z * wz
    den = 1.0 - b * b
    if den < 1e-12:
        return np.nan
    t = (b * e - d) / den
    if t <= 0.0:
        return np.nan
    return t


@njit(cache=True, nogil=True, fastmath=False)
def epipolar_line_at_depth(tcam, scam, tu, tv, t, epi):
    """Local epipolar line (u, v, du, dv) in the search image at depth t [mm] along the template ray."""
    if not np.isfinite(t):
        return False
    dx, dy, dz = unit_ray(tcam, tu, tv)
    cx, cy, cz = tcam[P_X0], tcam[P_X0 + 1], tcam[P_X0 + 2]
    u1, v1 = project_point(scam, cx + t * dx, cy + t * dy, cz + t * dz)
    t2 = t * 1.002
    u2, v2 = project_point(scam, cx + t2 * dx, cy + t2 * dy, cz + t2 * dz)
    du = u2 - u1
    dv = v2 - v1
    n = np.sqrt(du * du + dv * dv)
    if not (np.isfinite(n) and n > 1e-9):
        return False
    epi[0] = u1
    epi[1] = v1
    epi[2] = du / n
    epi[3] = dv / n
    return True
