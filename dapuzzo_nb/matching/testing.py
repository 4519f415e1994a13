"""Exact synthetic image pairs for proving the matcher (ground truth not from interpolation).

The pattern is a sum of isotropic Gaussian blobs (σ_blob ≥ 1.5 px, hence band-limited to better than
1e-5 at the Nyquist frequency) evaluated *analytically* at every pixel centre, in the template frame
and at affinely warped coordinates in the search frame, then optional Gaussian noise is added.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching.lsm import LSMParams, match_points


@njit(cache=True, nogil=True, fastmath=False)
def _render_blobs(h, w, cx, cy, amp, sigma, m, t, base):
    """img[v, u] = base + Σ amp_k exp(-|M (u, v) + t - c_k|² / 2σ²): pattern coordinates X = M u + t.

    Returns (img, d img / du, d img / dv), all analytic.
    """
    img = np.full((h, w), base)
    gu = np.zeros((h, w))
    gv = np.zeros((h, w))
    # inverse map pattern -> image to find each blob's footprint
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    i00 = m[1, 1] / det
    i01 = -m[0, 1] / det
    i10 = -m[1, 0] / det
    i11 = m[0, 0] / det
    smax = np.sqrt(max(i00 * i00 + i10 * i10, i01 * i01 + i11 * i11))
    rad = 6.0 * sigma * smax * 1.5 + 2.0
    inv2s2 = 0.5 / (sigma * sigma)
    for k in range(cx.shape[0]):
        px = cx[k] - t[0]
        py = cy[k] - t[1]
        uc = i00 * px + i01 * py
        vc = i10 * px + i11 * py
        u0 = max(0, int(np.floor(uc - rad)))
        u1 = min(w - 1, int(np.ceil(uc + rad)))
        v0 = max(0, int(np.floor(vc - rad)))
        v1 = min(h - 1, int(np.ceil(vc + rad)))
        for v in range(v0, v1 + 1):
            for u in range(u0, u1 + 1):
                X = m[0, 0] * u + m[0, 1] * v + t[0] - cx[k]
                Y = m[1, 0] * u + m[1, 1] * v + t[1] - cy[k]
                r2 = (X * X + Y * Y) * inv2s2
                if r2 < 18.0:
                    e = amp[k] * np.exp(-r2)
                    img[v, u] += e
                    # d/du of exp(-(X² + Y²)/2σ²) with dX/du = m00, dY/du = m10
                    gu[v, u] -= e * 2.0 * inv2s2 * (X * m[0, 0] + Y * m[1, 0])
                    gv[v, u] -= e * 2.0 * inv2s2 * (X * m[0, 1] + Y * m[1, 1])
    return img, gu, gv


@njit(cache=True, nogil=True, fastmath=False)
def _render_at(X, Y, cx, cy, amp, sigma, base, cell, order, starts, ncol, nrow, x0, y0):
    """Blob sum at arbitrary pattern coordinates (X, Y) (same shape), blobs bucketed in square cells."""
    h, w = X.shape
    img = np.full((h, w), base)
    inv2s2 = 0.5 / (sigma * sigma)
    for i in range(h):
        for j in range(w):
            x = X[i, j]
            y = Y[i, j]
            if not (np.isfinite(x) and np.isfinite(y)):
                img[i, j] = np.nan
                continue
            ci = int(np.floor((x - x0) / cell))
            cj = int(np.floor((y - y0) / cell))
            acc = 0.0
            for a in range(ci - 1, ci + 2):
                for b in range(cj - 1, cj + 2):
                    if a < 0 or b < 0 or a >= ncol or b >= nrow:
                        continue
                    c = b * ncol + a
                    for q in range(starts[c], starts[c + 1]):
                        k = order[q]
                        dx = x - cx[k]
                        dy = y - cy[k]
                        r2 = (dx * dx + dy * dy) * inv2s2
                        if r2 < 18.0:
                            acc += amp[k] * np.exp(-r2)
            img[i, j] += acc
    return img


@dataclass(frozen=True)
class SpecklePattern:
    """Random Gaussian-blob pattern on a plane [pattern px]: centres (k, 2), amplitudes (k,), σ [px]."""

    centres: np.ndarray
    amplitudes: np.ndarray
    sigma_px: float
    base: float

    def render(self, shape, affine=None, gradients=False):
        """Image (h, w) whose pixel (u, v) shows the pattern at X = M (u, v) + t.

        ``affine`` = (M (2, 2), t (2,)) maps image pixels to pattern coordinates (None = identity).
        ``gradients=True`` returns (image, d/du, d/dv), the exact derivatives [grey levels / px].
        """
        h, w = shape
        if affine is None:
            m, t = np.eye(2), np.zeros(2)
        else:
            m = np.asarray(affine[0], float).reshape(2, 2)
            t = np.asarray(affine[1], float).reshape(2)
        img, gu, gv = _render_blobs(
            int(h),
            int(w),
            self.centres[:, 0].copy(),
            self.centres[:, 1].copy(),
            self.amplitudes,
            self.sigma_px,
            m,
            t,
            self.base,
        )
        return (img, gu, gv) if gradients else img

    def render_at(self, X, Y) -> np.ndarray:
        """Pattern at arbitrary pattern coordinates X, Y (arrays of one shape) [pattern px]; NaN stays NaN."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        Y = np.ascontiguousarray(Y, dtype=np.float64)
        if X.shape != Y.shape or X.ndim != 2:
            raise InputError(f"render_at: X and Y must be 2-D arrays of one shape, got {X.shape}, {Y.shape}")
        cell = 6.0 * self.sigma_px
        x0, y0 = self.centres.min(axis=0) - 1e-9
        ncol = int((self.centres[:, 0].max() - x0) // cell) + 1
        nrow = int((self.centres[:, 1].max() - y0) // cell) + 1
        ci = ((self.centres[:, 0] - x0) // cell).astype(np.int64)
        cj = ((self.centres[:, 1] - y0) // cell).astype(np.int64)
        key = cj * ncol + ci
        order = np.argsort(key, kind="stable")
        starts = np.searchsorted(key[order], np.arange(ncol * nrow + 1))
        return _render_at(
            X,
            Y,
            self.centres[:, 0].copy(),
            self.centres[:, 1].copy(),
            self.amplitudes,
            self.sigma_px,
            self.base,
            cell,
            order,
            starts,
            ncol,
            nrow,
            x0,
            y0,
        )


def speckle_pattern(extent_px, *, density=0.12, sigma_px=1.6, contrast=40.0, base=128.0, seed=0) -> SpecklePattern:
    """Random pattern covering [-20, extent+20]² pattern pixels; ``density`` blobs per px²."""
    if sigma_px < 1.0:
        raise InputError(f"speckle_pattern: sigma_px={sigma_px} < 1 px would alias")
    rng = np.random.default_rng(seed)
    lo, hi = -20.0, float(extent_px) + 20.0
    k = int(density * (hi - lo) ** 2)
    centres = rng.uniform(lo, hi, size=(k, 2))
    # zero-mean amplitudes; image std ≈ contrast
    amp = rng.normal(0.0, 1.0, size=k)
    var_per_blob = density * np.pi * sigma_px**2  # ∫ exp(-r²/σ²) = π σ²
    amp *= contrast / np.sqrt(var_per_blob)
    return SpecklePattern(centres, amp, float(sigma_px), float(base))


def warp_from_search(A, t):
    """Search-image affine u_s = A X + t (X template px) → the image-to-pattern map (A^-1, -A^-1 t)."""
    A = np.asarray(A, float)
    Ai = np.linalg.inv(A)
    return Ai, -Ai @ np.asarray(t, float)


def shift_bound_px(grad, points, half: int, noise: float) -> np.ndarray:
    """Cramér-Rao bound of a shift, noise σ in both images (anchors.md §3; Wang et al. 2009).

    grad: exact gradient image along the shift direction [grey/px]; points (n, 2) integer template
    pixels; half: half patch size [px]. Returns (n,) σ = √2 σ / √Σ g² [px].
    """
    out = np.empty(len(points))
    for k, (u, v) in enumerate(np.asarray(points, int)):
        g = grad[v - half : v + half + 1, u - half : u + half + 1]
        out[k] = np.sqrt(2.0) * noise / np.sqrt((g * g).sum())
    return out


def render_plane_view(
    pattern: SpecklePattern, camera, plane_point_mm, plane_u_mm, plane_v_mm, px_per_mm: float
) -> np.ndarray:
    """Exact image of a speckle-textured plane seen by ``camera`` (distortion included via its rays).

    The plane is X = P + s·eu + t·ev [mm] (eu, ev orthonormal); the pattern coordinate of (s, t) is
    (s, t) · px_per_mm. Pixels whose ray misses the plane (or hits it behind the camera) are NaN.
    """
    w, h = camera.size
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    rays = camera.rays(np.column_stack([uu.ravel(), vv.ravel()]))
    P = np.asarray(plane_point_mm, float)
    eu = np.asarray(plane_u_mm, float)
    ev = np.asarray(plane_v_mm, float)
    nrm = np.cross(eu, ev)
    C = camera.projection_centre_mm
    den = rays @ nrm
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = ((P - C) @ nrm) / den
    lam[~(lam > 0)] = np.nan
    X = C[None, :] + lam[:, None] * rays - P[None, :]
    s = (X @ eu) * px_per_mm
    t = (X @ ev) * px_per_mm
    return pattern.render_at(s.reshape(h, w), t.reshape(h, w))


def _grid_points(size: int, step: int, margin: int) -> np.ndarray:
    g = np.arange(margin, size - margin + 1, step, dtype=float)
    uu, vv = np.meshgrid(g, g)
    return np.column_stack([uu.ravel(), vv.ravel()])


def bias_curve(
    pattern: SpecklePattern,
    size=160,
    fractions=None,
    interpolations=("bilinear", "bicubic", "bspline3"),
    params=None,
    step=16,
):
    """Mean matching error [px] vs sub-pixel shift (noise-free, exact pair): dict interp -> (m, 2).

    The search image is the pattern shifted by (2 + f, -1 + f/2) for each fraction f in ``fractions``.
    """
    fr = np.linspace(0.0, 1.0, 11) if fractions is None else np.asarray(fractions, float)
    T = pattern.render((size, size))
    tp = _grid_points(size, step, 24)
    out = {k: np.full((len(fr), 2), np.nan) for k in interpolations}
    for i, f in enumerate(fr):
        t = np.array([2.0 + f, -1.0 + f / 2])
        S = pattern.render((size, size), warp_from_search(np.eye(2), t))
        for interp in interpolations:
            r = match_points(T, S, tp, tp + np.round(t), params=(params or LSMParams()).replace(interpolation=interp))
            ok = r.accepted
            if ok.any():
                out[interp][i] = (r.points[ok] - (tp[ok] + t)).mean(axis=0)
    return fr, out


def precision_study(
    pattern: SpecklePattern,
    noises=(0.5, 1.0, 2.0, 4.0),
    params_sets=None,
    size=160,
    n_real=2,
    seed=0,
    interpolation="bilinear",
):
    """Empirical std of u [px] vs the Cramér-Rao bound and the reported σ̂u, per noise level and parameter set.

    Integer shift (3, -2), approximations within ±1 px, noise in both images. Returns a list of dicts
    (noise, params, empirical_std_px, bound_px (RMS of per-point bounds), mean_sigma_px, accepted).
    """
    if params_sets is None:
        params_sets = {
            "shift": LSMParams(use_affine=False, use_radiometric_shift=False, use_radiometric_scale=False),
            "all 8": LSMParams(),
        }
    T0, gu, _ = pattern.render((size, size), gradients=True)
    t = np.array([3.0, -2.0])
    S0 = pattern.render((size, size), warp_from_search(np.eye(2), t))
    tp = _grid_points(size, 14, 24)
    rows = []
    for noise in noises:
        crb = shift_bound_px(gu, tp, 6, noise)
        for name, p in params_sets.items():
            errs, sig, acc = [], [], []
            for r in range(n_real):
                rng = np.random.default_rng(seed + 1000 * r + int(noise * 100))
                T = T0 + rng.normal(0, noise, T0.shape)
                S = S0 + rng.normal(0, noise, S0.shape)
                res = match_points(
                    T,
                    S,
                    tp,
                    tp + t + rng.uniform(-1, 1, tp.shape),
                    params=p.replace(max_sigma_xy=10.0, interpolation=interpolation),
                )
                ok = res.accepted
                errs.append(res.points[ok, 0] - (tp[ok, 0] + t[0]))
                sig.append(res.sigma_xy[ok, 0])
                acc.append(ok.mean())
            e = np.concatenate(errs)
            rows.append(
                dict(
                    noise=noise,
                    params=name,
                    empirical_std_px=float(e.std()),
                    bound_px=float(np.sqrt(np.mean(crb**2))),
                    mean_sigma_px=float(np.sqrt(np.mean(np.concatenate(sig) ** 2))),
                    accepted=float(np.mean(acc)),
                )
            )
    return rows


def affine_bound_px(image, grad_u, grad_v, points, half: int, noise: float, radiometric: bool = True) -> np.ndarray:
    """Cramér-Rao bound of the u shift in the full model (affine [+ radiometric]), noise σ in both images.

    Exact image and gradients (e.g. from ``SpecklePattern.render(..., gradients=True)``); (n,) [px]:
    √(2σ² (JᵀJ)⁻¹₀₀) with J = [g_u, g_v, g_u x, g_u y, g_v x, g_v y (, f, 1)].
    """
    yy, xx = np.mgrid[-half : half + 1, -half : half + 1]
    x = xx.ravel().astype(float)
    y = yy.ravel().astype(float)
    out = np.empty(len(points))
    for k, (u, v) in enumerate(np.asarray(points, int)):
        sl = (slice(v - half, v + half + 1), slice(u - half, u + half + 1))
        a = grad_u[sl].ravel()
        b = grad_v[sl].ravel()
        cols = [a, b, a * x, a * y, b * x, b * y]
        if radiometric:
            cols += [image[sl].ravel(), np.ones_like(a)]
        J = np.column_stack(cols)
        out[k] = np.sqrt(2.0 * noise**2 * np.linalg.inv(J.T @ J)[0, 0])
    return out


def translation_study(
    pattern: SpecklePattern,
    size: int = 240,
    shift=(3.37, -2.61),
    noise: float = 2.0,
    n_points: int = 3000,
    seed: int = 0,
    with_lk: bool = True,
) -> list[dict]:
    """Pure sub-pixel translation, bilinear resampling: 8-parameter LSM without / with matched smoothing,
    the shift-only model, the cubic B-spline and (``with_lk``) OpenCV's LK with the same 13 × 13 window.

    Analytic pair, noise σ [grey] in both images, 8-bit, starts within ±0.7 px. Rows: method, RMS of the
    error per axis [px], mean error in u [px] and the scatter (RMS about the mean) [px] on the noise-free
    8-bit pair (what remains is resampling error and quantization).
    """
    t = np.asarray(shift, float)
    T0 = pattern.render((size, size))
    S0 = pattern.render((size, size), warp_from_search(np.eye(2), t))
    rng = np.random.default_rng(seed)
    T8 = np.clip(np.rint(T0 + rng.normal(0, noise, T0.shape)), 0, 255).astype(np.uint8)
    S8 = np.clip(np.rint(S0 + rng.normal(0, noise, S0.shape)), 0, 255).astype(np.uint8)
    T0 = np.clip(np.rint(T0), 0, 255).astype(np.uint8)
    S0 = np.clip(np.rint(S0), 0, 255).astype(np.uint8)
    tp = rng.integers(24, size - 24, size=(int(n_points), 2)).astype(float)
    truth = tp + t
    approx = truth + rng.uniform(-0.7, 0.7, tp.shape)
    shift_only = dict(use_affine=False, use_radiometric_shift=False, use_radiometric_scale=False)
    methods = {
        "LSM 8 par., bilinear": LSMParams(matched_smoothing=False),
        "LSM 8 par., bilinear + matched smoothing": LSMParams(),
        "LSM shift only, bilinear + matched smoothing": LSMParams(**shift_only),
        "LSM 8 par., cubic B-spline": LSMParams(interpolation="bspline3"),
    }
    rows = []
    for name, p in methods.items():
        r = match_points(T8.astype(float), S8.astype(float), tp, approx, params=p)
        e = (r.points - truth)[r.accepted]
        r0 = match_points(T0.astype(float), S0.astype(float), tp, approx, params=p)
        e0 = (r0.points - truth)[r0.accepted]
        rows.append(
            dict(
                method=name,
                rms_px=float(np.sqrt(np.mean(e**2))),
                mean_error_u_px=float(e[:, 0].mean()),
                noise_free_scatter_px=float(np.sqrt(np.mean((e0 - e0.mean(axis=0)) ** 2))),
                accepted=float(r.accepted.mean()),
            )
        )
    if with_lk:
        import cv2

        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01)

        def lk(a, b):
            nxt, st, _ = cv2.calcOpticalFlowPyrLK(
                a,
                b,
                tp.astype(np.float32).reshape(-1, 1, 2),
                approx.astype(np.float32).reshape(-1, 1, 2),
                winSize=(13, 13),
                maxLevel=0,
                criteria=crit,
                flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
            )
            ok = st.ravel() == 1
            return nxt.reshape(-1, 2)[ok].astype(float) - truth[ok], ok

        e, ok = lk(T8, S8)
        e0, _ = lk(T0, S0)
        rows.append(
            dict(
                method="OpenCV LK, 13 x 13 (shift only, bilinear)",
                rms_px=float(np.sqrt(np.mean(e**2))),
                mean_error_u_px=float(e[:, 0].mean()),
                noise_free_scatter_px=float(np.sqrt(np.mean((e0 - e0.mean(axis=0)) ** 2))),
                accepted=float(ok.mean()),
            )
        )
    return rows
