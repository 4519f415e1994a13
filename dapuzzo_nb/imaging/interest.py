"""Förstner interest operator for automatic seed points (Förstner & Gülch 1987; anchors.md §3).

N = Σ_window [gx² gx·gy; gx·gy gy²] (gradients by central differences); weight w = det N / tr N
[grey²/px²], roundness q = 4 det N / (tr N)² in [0, 1]. Points: q > min_roundness, w above
weight_factor × mean w, local maxima of w (non-maximum suppression in a (2r+1)² neighbourhood). Each point is then
located to sub-pixel by
Förstner's optimal point estimation: the point nearest (least squares, weights g²) to all the edge
lines through the pixels of the window, x̂ = N⁻¹ Σ g gᵀ x (corner model).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from dapuzzo_nb.errors import InputError


@dataclass(frozen=True)
class InterestPoints:
    """points (m, 2) [px] (u, v), weight (m,) [grey²/px²], roundness (m,), sorted by weight (strongest first)."""

    points: np.ndarray
    weight: np.ndarray
    roundness: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def _grey(image, name="image") -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 2:
        raise InputError(f"{name}: expected a 2-D grey image, got shape {img.shape}")
    if min(img.shape) < 3:
        raise InputError(f"{name}: image of shape {img.shape} is too small")
    img = img.astype(np.float64)
    if not np.isfinite(img).all():
        raise InputError(f"{name}: contains NaN or inf grey values")
    return img


def forstner(image, window: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Weight w and roundness q images (same shape as ``image``); 0 where tr N = 0."""
    img = _grey(image)
    if window < 1 or window % 2 == 0:
        raise InputError(f"forstner: window = {window} must be odd and >= 1")
    gx = np.zeros_like(img)
    gy = np.zeros_like(img)
    gx[:, 1:-1] = 0.5 * (img[:, 2:] - img[:, :-2])
    gy[1:-1, :] = 0.5 * (img[2:, :] - img[:-2, :])
    area = float(window * window)
    nxx = ndimage.uniform_filter(gx * gx, window, mode="constant") * area
    nxy = ndimage.uniform_filter(gx * gy, window, mode="constant") * area
    nyy = ndimage.uniform_filter(gy * gy, window, mode="constant") * area
    det = nxx * nyy - nxy * nxy
    tr = nxx + nyy
    ok = tr > 1e-12 * max(1.0, float(tr.max()))
    w = np.zeros_like(img)
    q = np.zeros_like(img)
    w[ok] = det[ok] / tr[ok]
    q[ok] = 4.0 * det[ok] / (tr[ok] * tr[ok])
    return np.maximum(w, 0.0), np.clip(q, 0.0, 1.0)


def forstner_points(
    image,
    *,
    window: int = 5,
    min_roundness: float = 0.5,
    weight_factor: float = 1.0,
    nms_radius: int = 3,
    border: int = 8,
    max_points: int | None = None,
    mask=None,
    refine: bool = True,
) -> InterestPoints:
    """Interest points: q > min_roundness, w > weight_factor · mean(w), local maxima of w.

    border [px]: points closer to the image edge are dropped (LSM needs a patch around them);
    mask: optional boolean image (True = allowed, e.g. the ROI); max_points: keep the strongest;
    refine: Förstner's sub-pixel corner location (:func:`refine_corners`), else the integer maxima.
    """
    if not (0.0 <= min_roundness <= 1.0):
        raise InputError(f"forstner_points: min_roundness = {min_roundness} must be in [0, 1]")
    if weight_factor < 0 or nms_radius < 1 or border < 0:
        raise InputError("forstner_points: weight_factor >= 0, nms_radius >= 1 and border >= 0 required")
    w, q = forstner(image, window)
    h, wd = w.shape
    keep = (q > min_roundness) & (w > weight_factor * w.mean()) & (w > 0)
    keep &= w == ndimage.maximum_filter(w, size=2 * nms_radius + 1, mode="constant")
    edge = np.zeros_like(keep)
    edge[border : h - border, border : wd - border] = True
    keep &= edge
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != w.shape:
            raise InputError(f"forstner_points: mask shape {m.shape} differs from image shape {w.shape}")
        keep &= m
    vv, uu = np.nonzero(keep)
    order = np.argsort(-w[vv, uu], kind="stable")
    if max_points is not None:
        order = order[: int(max_points)]
    vv, uu = vv[order], uu[order]
    pts = _refine(_grey(image), uu, vv, window) if refine else np.column_stack([uu, vv]).astype(np.float64)
    return InterestPoints(pts, w[vv, uu], q[vv, uu])


def refine_corners(image, points_uv, window: int = 5) -> np.ndarray:
    """Förstner's optimal corner location (m, 2) [px] near integer points ``points_uv`` (m, 2) [px]
    (at most one window away; a point without a determinable location stays where it is)."""
    p = np.rint(np.asarray(points_uv, float).reshape(-1, 2)).astype(int)
    return _refine(_grey(image), p[:, 0], p[:, 1], window)


def _refine(img, uu, vv, window):
    """Förstner's optimal corner location in the window around each integer point (max 1 window away)."""
    gx = np.zeros_like(img)
    gy = np.zeros_like(img)
    gx[:, 1:-1] = 0.5 * (img[:, 2:] - img[:, :-2])
    gy[1:-1, :] = 0.5 * (img[2:, :] - img[:-2, :])
    r = window // 2 + 1
    h, w = img.shape
    out = np.column_stack([uu, vv]).astype(np.float64)
    for k, (u_int, v_int) in enumerate(zip(uu, vv)):
        u, v = int(u_int), int(v_int)
        for _ in range(3):  # re-centre the window on the estimate
            v0, v1, u0, u1 = max(0, v - r), min(h, v + r + 1), max(0, u - r), min(w, u + r + 1)
            a = gx[v0:v1, u0:u1]
            b = gy[v0:v1, u0:u1]
            yy, xx = np.mgrid[v0:v1, u0:u1]
            N = np.array([[(a * a).sum(), (a * b).sum()], [(a * b).sum(), (b * b).sum()]])
            rhs = np.array([(a * a * xx + a * b * yy).sum(), (a * b * xx + b * b * yy).sum()])
            if not np.linalg.det(N) > 1e-9 * max(1.0, np.trace(N)) ** 2:
                break
            x = np.linalg.solve(N, rhs)
            if not (abs(x[0] - u_int) <= r and abs(x[1] - v_int) <= r):
                break
            out[k] = x
            u, v = int(round(x[0])), int(round(x[1]))
    return out
