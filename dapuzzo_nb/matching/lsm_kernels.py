"""Numba kernels of adaptive least squares matching (Gruen 1985; thesis 4.2.3, 7.5.2; anchors.md §3).

The numba-callable interface (stable; documented in docs/lsm.md) is :func:`lsm_point`::

    status = lsm_point(template, search, tu, tv, init, cfg, epi, out)

- ``template``, ``search``: 2-D float64 images indexed [v, u] (integers are pixel centres), both in the
  representation named by ``cfg[CFG_INTERP]`` (raw grey values for bilinear / bicubic, cubic B-spline
  coefficients for ``INTERP_BSPLINE3``; see :func:`dapuzzo_nb.matching.lsm.prepare_image`).
- ``tu``, ``tv``: template point [px]. ``init`` float64[8]: a0 a1 a2 b0 b1 b2 rs rt, the start of the
  affine map u = a0 + a1 x + a2 y, v = b0 + b1 x + b2 y (x, y: template pixel offsets from (tu, tv)) and
  of the radiometric model f = rs + rt g (identity: a1 = b2 = rt = 1, others 0; a0, b0 the approximation).
- ``cfg`` float64[N_CFG] (indices ``CFG_*``), ``epi`` float64[4]: (u_e, v_e, du, dv) point on the
  epipolar line and unit direction in the search image [px] (ignored when cfg[CFG_EPI_WEIGHT] == 0).
- ``out`` float64[N_OUT] (indices ``OUT_*``) is filled; the status code (:class:`LSMStatus`) is also
  returned.

Two formulations share the helpers: inverse compositional Gauss-Newton (IC-GN, template gradients,
constant Hessian; Baker & Matthews 2004, Pan 2010 for DIC) and the forward Gruen formulation
(search-image gradients re-computed every iteration, additive update).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# ---- configuration vector ------------------------------------------------------------------
CFG_HALF_X = 0  # half patch width [px]: patch width = 2 * half + 1
CFG_HALF_Y = 1  # half patch height [px]
CFG_USE_SHIFT = 2  # 1/0: estimate a0, b0
CFG_USE_AFFINE = 3  # 1/0: estimate a1 a2 b1 b2
CFG_USE_RAD_SHIFT = 4  # 1/0: estimate rs (radiometric shift)
CFG_USE_RAD_SCALE = 5  # 1/0: estimate rt (radiometric scale)
CFG_MAX_ITER = 6  # maximum iterations
CFG_CONV_SHIFT = 7  # convergence: |change of a0, b0| < this [px]
CFG_CONV_AFFINE = 8  # convergence: |change of a1 a2 b1 b2| < this [1]
CFG_MAX_SIGMA0 = 9  # quality: sigma0 <= this [grey levels of the template]
CFG_MAX_SIGMA_XY = 10  # quality: sigma_u, sigma_v <= this [px]
CFG_MAX_SHIFT_XY = 11  # quality: |displacement from the start| <= this in u and v [px]
CFG_EPI_WEIGHT = 12  # epipolar pseudo-observation weight as a multiple of n patch pixels (0 = off)
CFG_MAX_EPI = 13  # quality: |distance to the epipolar line| <= this [px] (inf = no check)
CFG_INTERP = 14  # INTERP_BILINEAR, INTERP_BICUBIC or INTERP_BSPLINE3
CFG_MIN_ZNCC = 15  # quality: ZNCC >= this (-1 = no check)
CFG_DET_TOL = 16  # determinability: suppress a parameter whose Cholesky pivot < tol * diagonal
CFG_FORMULATION = 17  # FORM_INVERSE_COMPOSITIONAL or FORM_FORWARD
CFG_RESERVED_18 = 18
CFG_MATCHED_SMOOTHING = (
    19  # 1/0: IC + bilinear: second stage with the template smoothed like the resampled search patch
)
N_CFG = 20

INTERP_BILINEAR = 0
INTERP_BICUBIC = 1  # Keys cubic convolution, a = -0.5, on raw grey values
INTERP_BSPLINE3 = 2  # cubic B-spline on prefiltered coefficients (scipy.ndimage.spline_filter)

FORM_INVERSE_COMPOSITIONAL = 0
FORM_FORWARD = 1

# ---- output vector -------------------------------------------------------------------------
OUT_U = 0  # matched position u [px] (= a0)
OUT_V = 1  # matched position v [px] (= b0)
OUT_SIGMA0 = 2  # a-posteriori sigma0 [grey levels of the template]
OUT_SIGMA_U = 3  # standard deviation of u [px]
OUT_SIGMA_V = 4  # standard deviation of v [px]
OUT_ZNCC = 5  # ZNCC between template patch and final resampled search patch
OUT_ITER = 6  # iterations done
OUT_A0 = 7  # a0 a1 a2 b0 b1 b2 at 7..12
OUT_RS = 13  # radiometric shift rs (f = rs + rt g) [grey levels]
OUT_RT = 14  # radiometric scale rt [1]
OUT_EPI_DIST = 15  # signed distance to the epipolar line [px] (0 when no epipolar constraint)
OUT_STATUS = 16  # status code (LSMStatus) as float
OUT_SHIFT_U = 17  # displacement from the start approximation u [px]
OUT_SHIFT_V = 18  # displacement from the start approximation v [px]
OUT_N_PARAMS = 19  # parameters estimated in the last iteration (after suppression)
N_OUT = 20

# status codes (mirror of status.LSMStatus; numba cannot use IntEnum members cheaply)
ST_ACCEPTED = 0
ST_NOT_CONVERGED = 1
ST_SINGULAR = 2
ST_LEFT_IMAGE = 3
ST_TEMPLATE_BORDER = 4
ST_SIGMA0 = 5
ST_SIGMA_XY = 6
ST_SHIFT = 7
ST_EPIPOLAR = 8
ST_ZNCC = 9
ST_DIVERGED = 10
ST_INVALID = 11


# ---- interpolation ------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def interp_margin(mode):
    """(low, high) margins [px] of the valid sample region: u in [low, w - 1 - high]."""
    if mode == INTERP_BILINEAR:
        return 0.0, 1e-9
    return 1.0, 2.0 + 1e-9


@njit(cache=True, nogil=True)
def sample(img, u, v, mode):
    """Grey value at (u, v) [px] by ``mode``; the caller guarantees (u, v) is inside the valid region."""
    h, w = img.shape
    j0 = int(np.floor(u))
    i0 = int(np.floor(v))
    fx = u - j0
    fy = v - i0
    if mode == INTERP_BILINEAR:
        if j0 >= w - 1:
            j0 = w - 2
            fx = u - j0
        if i0 >= h - 1:
            i0 = h - 2
            fy = v - i0
        r0 = img[i0, j0] + fx * (img[i0, j0 + 1] - img[i0, j0])
        r1 = img[i0 + 1, j0] + fx * (img[i0 + 1, j0 + 1] - img[i0 + 1, j0])
        return r0 + fy * (r1 - r0)
    if j0 >= w - 2:
        j0 = w - 3
        fx = u - j0
    if i0 >= h - 2:
        i0 = h - 3
        fy = v - i0
    if mode == INTERP_BICUBIC:
        wx0, wx1, wx2, wx3 = _keys_weights(fx)
        wy0, wy1, wy2, wy3 = _keys_weights(fy)
    else:
        wx0, wx1, wx2, wx3 = _bspline_weights(fx)
        wy0, wy1, wy2, wy3 = _bspline_weights(fy)
    acc = 0.0
    for k in range(4):
        i = i0 - 1 + k
        row = wx0 * img[i, j0 - 1] + wx1 * img[i, j0] + wx2 * img[i, j0 + 1] + wx3 * img[i, j0 + 2]
        if k == 0:
            acc += wy0 * row
        elif k == 1:
            acc += wy1 * row
        elif k == 2:
            acc += wy2 * row
        else:
            acc += wy3 * row
    return acc


@njit(cache=True, nogil=True)
def _keys_weights(t):
    a = -0.5
    t1 = 1.0 + t
    t2 = 1.0 - t
    t3 = 2.0 - t
    w0 = ((a * t1 - 5.0 * a) * t1 + 8.0 * a) * t1 - 4.0 * a
    w1 = ((a + 2.0) * t - (a + 3.0)) * t * t + 1.0
    w2 = ((a + 2.0) * t2 - (a + 3.0)) * t2 * t2 + 1.0
    w3 = ((a * t3 - 5.0 * a) * t3 + 8.0 * a) * t3 - 4.0 * a
    return w0, w1, w2, w3


@njit(cache=True, nogil=True)
def _bspline_weights(t):
    s = 1.0 - t
    t2 = t * t
    return (
        s * s * s / 6.0,
        (3.0 * t2 * t - 6.0 * t2 + 4.0) / 6.0,
        (-3.0 * t2 * t + 3.0 * t2 + 3.0 * t + 1.0) / 6.0,
        t2 * t / 6.0,
    )


@njit(cache=True, nogil=True)
def _patch_inside(img, a0, a1, a2, b0, b1, b2, hx, hy, lo, hi):
    """True if the four corners of the warped (2hx+1)x(2hy+1) patch lie in the valid sample region."""
    h, w = img.shape
    umax = w - 1.0 - hi
    vmax = h - 1.0 - hi
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            x = sx * hx
            y = sy * hy
            u = a0 + a1 * x + a2 * y
            v = b0 + b1 * x + b2 * y
            if not (u >= lo and u <= umax and v >= lo and v <= vmax):
                return False
    return True


# ---- normal equations with suppression of non-determinable parameters ----------------------
@njit(cache=True, nogil=True)
def _substitute_m(L, active, b, x, m):
    """Solve L Lᵀ x = b on the active set (x = 0 for suppressed parameters)."""
    for i in range(m):
        if active[i] != 0.0:
            s = b[i]
            for k in range(i):
                s -= L[i, k] * x[k]
            x[i] = s / L[i, i]
        else:
            x[i] = 0.0
    for i in range(m - 1, -1, -1):
        if active[i] != 0.0:
            s = x[i]
            for k in range(i + 1, m):
                s -= L[k, i] * x[k]
            x[i] = s / L[i, i]
        else:
            x[i] = 0.0


@njit(cache=True, nogil=True)
def _solve_adaptive_m(N, b, active, det_tol, L, x, m):
    """Cholesky of the active part of N (m × m) with suppression (Gruen's adaptive LSM).

    A parameter whose Cholesky pivot < det_tol · N_ii is suppressed; returns the number estimated, or
    −1 when a0 or b0 (indices 0, 1) should be estimated but is not determinable.
    """
    for i in range(m):
        for j in range(m):
            L[i, j] = 0.0
    n_used = 0
    for i in range(m):
        if active[i] == 0.0:
            continue
        d = N[i, i]
        for k in range(i):
            d -= L[i, k] * L[i, k]
        if not (N[i, i] > 1e-12 and d > det_tol * N[i, i]):
            if i < 2:
                return -1
            active[i] = 0.0
            continue
        lii = np.sqrt(d)
        L[i, i] = lii
        n_used += 1
        for j in range(i + 1, m):
            if active[j] != 0.0:
                s = N[j, i]
                for k in range(i):
                    s -= L[j, k] * L[i, k]
                L[j, i] = s / lii
    _substitute_m(L, active, b, x, m)
    return n_used


@njit(cache=True, nogil=True)
def _shift_cofactors_m(L, active, e, y, m):
    """(q00, q01, q11) of Q = N⁻¹ over all m active parameters (the full cofactor matrix)."""
    q00 = 0.0
    q01 = 0.0
    q10 = 0.0
    q11 = 0.0
    for c in range(2):
        for i in range(m):
            e[i] = 1.0 if i == c else 0.0
        _substitute_m(L, active, e, y, m)
        if c == 0:
            q00 = y[0]
            q10 = y[1]
        else:
            q01 = y[0]
            q11 = y[1]
    return q00, 0.5 * (q01 + q10), q11


@njit(cache=True, nogil=True)
def _solve_adaptive(N, b, active, det_tol, L, x):
    """:func:`_solve_adaptive_m` for the 8 parameters a0 b0 first (a0 and b0 are judged on their own):
    a parameter whose pivot falls below det_tol * N_ii (multiple correlation with the earlier ones
    > sqrt(1 - det_tol)) is suppressed (its update fixed at 0)."""
    return _solve_adaptive_m(N, b, active, det_tol, L, x, 8)


@njit(cache=True, nogil=True)
def _substitute(L, active, b, x):
    """Solve L L^T x = b on the active set of the 8 parameters (x = 0 for suppressed ones)."""
    _substitute_m(L, active, b, x, 8)


@njit(cache=True, nogil=True)
def _shift_cofactors(L, active, tmp):
    """Q = N^-1 restricted to (a0, b0) of the 8 parameters: (q00, q01, q11); tmp float64[16] scratch."""
    return _shift_cofactors_m(L, active, tmp[:8], tmp[8:16], 8)


# ---- the single-point matcher -------------------------------------------------------------
@njit(cache=True, nogil=True)
def workspace_size(hx, hy):
    """Length of the float64 workspace that :func:`lsm_point_ws` needs for half sizes hx, hy [px]."""
    n = (2 * hx + 1) * (2 * hy + 1)
    nf = (2 * hx + 3) * (2 * hy + 3)
    return 2 * nf + 10 * n + 5 * 64 + 6 * 8 + 2 * 8 + (2 * hy + 3) * (2 * hx + 1) + n


# reassociation lets LLVM vectorise the dot products; no 'nnan'/'ninf' so NaN checks stay valid
_FAST = {"reassoc", "contract", "nsz"}


@njit(cache=True, nogil=True, fastmath=_FAST)
def _ic_jacobian(fr, Jm, H0, hx, hy, hessian):
    """Jacobian rows (a0 b0 a1 a2 b1 b2 scale shift) of every patch pixel from the template patch ``fr``
    (with a one-pixel frame; central-difference gradients) into rows 0-7 of ``Jm`` (>= 8, n) and, if
    ``hessian``, H0[:8, :8] = Jm[:8] Jm[:8]ᵀ. Returns (Σf, Σf²) of the patch."""
    nx = 2 * hx + 1
    ny = 2 * hy + 1
    n = nx * ny
    sf = 0.0
    sff = 0.0
    p = 0
    for i in range(ny):
        y = float(i - hy)
        for j in range(nx):
            x = float(j - hx)
            fp = fr[i + 1, j + 1]
            gx = 0.5 * (fr[i + 1, j + 2] - fr[i + 1, j])
            gy = 0.5 * (fr[i + 2, j + 1] - fr[i, j + 1])
            Jm[0, p] = gx
            Jm[1, p] = gy
            Jm[2, p] = gx * x
            Jm[3, p] = gx * y
            Jm[4, p] = gy * x
            Jm[5, p] = gy * y
            Jm[6, p] = fp
            Jm[7, p] = 1.0
            sf += fp
            sff += fp * fp
            p += 1
    if hessian:
        for r in range(8):
            jr = Jm[r]
            for c in range(r, 8):
                jc = Jm[c]
                acc0 = 0.0
                for q in range(n):
                    acc0 += jr[q] * jc[q]
                H0[r, c] = acc0
                H0[c, r] = acc0
    return sf, sff


@njit(cache=True, nogil=True)
def _matched_smoothing(fr, hx, hy, a0, a1, a2, b0, b1, b2, tmp, out):
    """Template patch values (n,) into ``out``, smoothed from ``fr`` (patch with a one-pixel frame) as
    bilinear resampling smooths the search patch under the warp: per pixel and axis the kernel
    [a, 1 − 2a, a], a = f(1 − f)/2, f the fraction of that pixel's search position (|H_f|² = 1 − 2f(1 − f)
    (1 − cos ω) for the two-tap [1 − f, f]). Without it the template is sharper than the resampled search
    patch by an amount that depends on f: a systematic error of a few 0.01 px."""
    nx = 2 * hx + 1
    ny = 2 * hy + 1
    for i in range(ny + 2):
        y = float(i - hy - 1)
        for j in range(nx):
            x = float(j - hx)
            u = a0 + a1 * x + a2 * y
            f = u - np.floor(u)
            a = 0.5 * f * (1.0 - f)
            tmp[i, j] = a * (fr[i, j] + fr[i, j + 2]) + (1.0 - 2.0 * a) * fr[i, j + 1]
    p = 0
    for i in range(ny):
        y = float(i - hy)
        for j in range(nx):
            x = float(j - hx)
            v = b0 + b1 * x + b2 * y
            f = v - np.floor(v)
            a = 0.5 * f * (1.0 - f)
            out[p] = a * (tmp[i, j] + tmp[i + 2, j]) + (1.0 - 2.0 * a) * tmp[i + 1, j]
            p += 1


@njit(cache=True, nogil=True)
def quality_status(out, cfg, status, use_epi, u_start, v_start, n, sf, sff, sg, sgg, sfg):
    """ZNCC of the final patches from their sums (n pixels, Σf Σf² Σg Σg² Σfg) into ``out``, then the quality
    control of table C.1 on an ACCEPTED point, in order: displacement from (u_start, v_start) [px] (max x,y),
    σ0, σ of the position, epipolar distance, ZNCC. Returns the (possibly changed) status."""
    dfn = sff - sf * sf / n
    dgn = sgg - sg * sg / n
    if dfn > 0.0 and dgn > 0.0:
        out[OUT_ZNCC] = (sfg - sf * sg / n) / np.sqrt(dfn * dgn)
    else:
        out[OUT_ZNCC] = 0.0
    if status == ST_ACCEPTED:
        if abs(out[OUT_U] - u_start) > cfg[CFG_MAX_SHIFT_XY] or abs(out[OUT_V] - v_start) > cfg[CFG_MAX_SHIFT_XY]:
            return ST_SHIFT
        if out[OUT_SIGMA0] > cfg[CFG_MAX_SIGMA0]:
            return ST_SIGMA0
        if out[OUT_SIGMA_U] > cfg[CFG_MAX_SIGMA_XY] or out[OUT_SIGMA_V] > cfg[CFG_MAX_SIGMA_XY]:
            return ST_SIGMA_XY
        if use_epi and abs(out[OUT_EPI_DIST]) > cfg[CFG_MAX_EPI]:
            return ST_EPIPOLAR
        if out[OUT_ZNCC] < cfg[CFG_MIN_ZNCC]:
            return ST_ZNCC
    return status


@njit(cache=True, nogil=True)
def lsm_point(template, search, tu, tv, init, cfg, epi, out):
    """Adaptive LSM of one point; fills ``out`` (layout ``OUT_*``) and returns the status code."""
    ws = np.empty(workspace_size(max(1, int(cfg[CFG_HALF_X])), max(1, int(cfg[CFG_HALF_Y]))))
    return lsm_point_ws(template, search, tu, tv, init, cfg, epi, out, ws)


@njit(cache=True, nogil=True, fastmath=_FAST)
def lsm_point_ws(template, search, tu, tv, init, cfg, epi, out, ws):
    """:func:`lsm_point` with a caller-owned float64 workspace of length >= workspace_size(hx, hy)."""
    for k in range(N_OUT):
        out[k] = np.nan
    out[OUT_ITER] = 0.0
    out[OUT_EPI_DIST] = 0.0
    out[OUT_N_PARAMS] = 0.0
    hx = int(cfg[CFG_HALF_X])
    hy = int(cfg[CFG_HALF_Y])
    mode = int(cfg[CFG_INTERP])
    forward = int(cfg[CFG_FORMULATION]) == FORM_FORWARD
    max_iter = int(cfg[CFG_MAX_ITER])
    det_tol = cfg[CFG_DET_TOL]
    a0, a1, a2, b0, b1, b2, rs, rt = init[0], init[1], init[2], init[3], init[4], init[5], init[6], init[7]
    ok = np.isfinite(tu) and np.isfinite(tv)
    for k in range(8):
        ok = ok and np.isfinite(init[k])
    if not ok or rt == 0.0 or hx < 1 or hy < 1:
        out[OUT_STATUS] = ST_INVALID
        return ST_INVALID
    u_start = a0
    v_start = b0
    lo, hi = interp_margin(mode)
    # template patch with a one-pixel frame for the central-difference gradients
    if not _patch_inside(template, tu, 1.0, 0.0, tv, 0.0, 1.0, hx + 1, hy + 1, lo, hi):
        out[OUT_STATUS] = ST_TEMPLATE_BORDER
        return ST_TEMPLATE_BORDER
    nx = 2 * hx + 1
    ny = 2 * hy + 1
    n = nx * ny
    nf = (nx + 2) * (ny + 2)
    if ws.shape[0] < workspace_size(hx, hy):
        out[OUT_STATUS] = ST_INVALID
        return ST_INVALID
    o = 0
    fr = ws[o : o + nf].reshape((ny + 2, nx + 2))
    o += nf
    gw = ws[o : o + nf].reshape((ny + 2, nx + 2))
    o += nf
    Jm = ws[o : o + 8 * n].reshape((8, n))
    o += 8 * n
    gv = ws[o : o + n]
    o += n
    lv = ws[o : o + n]
    o += n
    H0 = ws[o : o + 64].reshape((8, 8))
    o += 64
    N = ws[o : o + 64].reshape((8, 8))
    o += 64
    L = ws[o : o + 64].reshape((8, 8))
    o += 64
    o += 128  # spare
    b = ws[o : o + 8]
    o += 8
    dx = ws[o : o + 8]
    o += 8
    acc = ws[o : o + 8]
    o += 8
    J = ws[o : o + 8]
    o += 8
    use = ws[o : o + 8]
    o += 8
    active = ws[o : o + 8]
    o += 8
    cof = ws[o : o + 16]
    o += 16
    tmp2 = ws[o : o + (ny + 2) * nx].reshape((ny + 2, nx))
    o += (ny + 2) * nx
    F2 = ws[o : o + n]
    integer_point = tu == np.floor(tu) and tv == np.floor(tv) and mode != INTERP_BSPLINE3
    if integer_point:
        iu = int(tu) - hx - 1
        iv = int(tv) - hy - 1
        for i in range(ny + 2):
            for j in range(nx + 2):
                fr[i, j] = template[iv + i, iu + j]
    else:
        for i in range(ny + 2):
            for j in range(nx + 2):
                fr[i, j] = sample(template, tu + (j - hx - 1), tv + (i - hy - 1), mode)
    # Jm[r, p]: Jacobian row r (a0 b0 a1 a2 b1 b2 scale shift) of pixel p for IC-GN (alpha = 1)
    F = Jm[6]
    sf, sff = _ic_jacobian(fr, Jm, H0, hx, hy, not forward)
    use[0] = use[1] = 1.0 if cfg[CFG_USE_SHIFT] != 0.0 else 0.0
    use[2] = use[3] = use[4] = use[5] = 1.0 if cfg[CFG_USE_AFFINE] != 0.0 else 0.0
    use[6] = 1.0 if cfg[CFG_USE_RAD_SCALE] != 0.0 else 0.0
    use[7] = 1.0 if cfg[CFG_USE_RAD_SHIFT] != 0.0 else 0.0
    # IC radiometry is g = alpha f + beta (applied to the template); Gruen's f = rs + rt g
    alpha = 1.0 / rt
    beta = -rs / rt
    epi_w = cfg[CFG_EPI_WEIGHT] * n
    use_epi = epi_w > 0.0
    nu_e = -epi[3]
    nv_e = epi[2]
    for r in range(8):
        dx[r] = 0.0
        b[r] = 0.0
        active[r] = 0.0
    status = ST_NOT_CONVERGED
    ltl = 0.0
    sg = 0.0
    sgg = 0.0
    sfg = 0.0
    n_used = 0
    it = 0
    big_shift = 3.0 * cfg[CFG_MAX_SHIFT_XY] + 2.0
    # IC without the epipolar row: N = D H0 D with D = diag(alpha x6, 1, 1), so the determinability
    # (pivot / diagonal ratios are invariant to D) and the factor of H0 are fixed: factor once
    fixed_hessian = (not forward) and (not use_epi)
    if fixed_hessian:
        for r in range(8):
            active[r] = use[r]
        n_used = _solve_adaptive(H0, b, active, det_tol, L, dx)
        if n_used < 0:
            status = ST_SINGULAR
            max_iter = 0
    # second stage (IC, bilinear): the template smoothed like the resampled search patch at the converged warp
    smooth2 = (
        (not forward)
        and mode == INTERP_BILINEAR
        and cfg[CFG_MATCHED_SMOOTHING] != 0.0
        and tu == np.floor(tu)
        and tv == np.floor(tv)
    )
    Fr = F  # template values of the residuals
    stage = 0
    # the first stage only brings the warp near the optimum of the second (25x the convergence thresholds:
    # 0.05 px, 0.025 by default); the second iterates to the thresholds
    conv_s = cfg[CFG_CONV_SHIFT] * (25.0 if smooth2 else 1.0)
    conv_a = cfg[CFG_CONV_AFFINE] * (25.0 if smooth2 else 1.0)
    while True:
        while it < max_iter:
            it += 1
            if forward:
                inside = _patch_inside(search, a0, a1, a2, b0, b1, b2, hx + 1, hy + 1, lo, hi)
            else:
                inside = _patch_inside(search, a0, a1, a2, b0, b1, b2, hx, hy, lo, hi)
            if not inside:
                status = ST_LEFT_IMAGE
                break
            for r in range(8):
                acc[r] = 0.0
                b[r] = 0.0
                if not fixed_hessian:
                    active[r] = use[r]
            ltl = 0.0
            sg = 0.0
            sgg = 0.0
            sfg = 0.0
            if not forward:
                if mode == INTERP_BILINEAR:
                    p = 0
                    for i in range(ny):
                        y = float(i - hy)
                        u_row = a0 + a2 * y - a1 * hx
                        v_row = b0 + b2 * y - b1 * hx
                        for j in range(nx):
                            u = u_row + a1 * j
                            v = v_row + b1 * j
                            j0 = int(u)
                            i0 = int(v)
                            fx = u - j0
                            fy = v - i0
                            g00 = search[i0, j0]
                            g01 = search[i0, j0 + 1]
                            g10 = search[i0 + 1, j0]
                            g11 = search[i0 + 1, j0 + 1]
                            r0 = g00 + fx * (g01 - g00)
                            r1 = g10 + fx * (g11 - g10)
                            gval = r0 + fy * (r1 - r0)
                            gv[p] = gval
                            lval = gval - alpha * Fr[p] - beta
                            lv[p] = lval
                            p += 1
                else:
                    p = 0
                    for i in range(ny):
                        y = float(i - hy)
                        for j in range(nx):
                            x = float(j - hx)
                            gval = sample(search, a0 + a1 * x + a2 * y, b0 + b1 * x + b2 * y, mode)
                            gv[p] = gval
                            lv[p] = gval - alpha * Fr[p] - beta
                            p += 1
                s0 = 0.0
                s1 = 0.0
                s2 = 0.0
                s3 = 0.0
                s4 = 0.0
                s5 = 0.0
                s6 = 0.0
                s7 = 0.0
                s8 = 0.0
                j0r = Jm[0]
                j1r = Jm[1]
                j2r = Jm[2]
                j3r = Jm[3]
                j4r = Jm[4]
                j5r = Jm[5]
                j6r = Jm[6]
                for q in range(n):
                    lq = lv[q]
                    s0 += j0r[q] * lq
                    s1 += j1r[q] * lq
                    s2 += j2r[q] * lq
                    s3 += j3r[q] * lq
                    s4 += j4r[q] * lq
                    s5 += j5r[q] * lq
                    s6 += j6r[q] * lq
                    s7 += lq
                    s8 += lq * lq
                acc[0] = s0
                acc[1] = s1
                acc[2] = s2
                acc[3] = s3
                acc[4] = s4
                acc[5] = s5
                acc[6] = s6
                acc[7] = s7
                ltl = s8
                for r in range(8):
                    sr = alpha if r < 6 else 1.0
                    b[r] = sr * acc[r]
                    if not fixed_hessian:
                        for c in range(8):
                            sc = alpha if c < 6 else 1.0
                            N[r, c] = sr * sc * H0[r, c]
                if use_epi:
                    # new point t' ~ t - A dt: constraint n.(t - A dt - x_e) = 0
                    d = nu_e * (a0 - epi[0]) + nv_e * (b0 - epi[1])
                    c0 = nu_e * a1 + nv_e * b1
                    c1 = nu_e * a2 + nv_e * b2
                    N[0, 0] += epi_w * c0 * c0
                    N[0, 1] += epi_w * c0 * c1
                    N[1, 0] += epi_w * c0 * c1
                    N[1, 1] += epi_w * c1 * c1
                    b[0] += epi_w * c0 * d
                    b[1] += epi_w * c1 * d
                    ltl += epi_w * d * d
            else:
                # Gruen: resample the search patch (with a frame) and take its gradients
                for i in range(ny + 2):
                    y = float(i - hy - 1)
                    for j in range(nx + 2):
                        x = float(j - hx - 1)
                        gw[i, j] = sample(search, a0 + a1 * x + a2 * y, b0 + b1 * x + b2 * y, mode)
                det = a1 * b2 - a2 * b1
                # d/du = A^-T d/dx
                i11 = b2 / det
                i12 = -b1 / det
                i21 = -a2 / det
                i22 = a1 / det
                for r in range(8):
                    for c in range(8):
                        N[r, c] = 0.0
                for i in range(ny):
                    y = float(i - hy)
                    for j in range(nx):
                        x = float(j - hx)
                        g = gw[i + 1, j + 1]
                        gxx = 0.5 * (gw[i + 1, j + 2] - gw[i + 1, j])
                        gyy = 0.5 * (gw[i + 2, j + 1] - gw[i, j + 1])
                        gdu = rt * (i11 * gxx + i12 * gyy)
                        gdv = rt * (i21 * gxx + i22 * gyy)
                        fp = F[i * nx + j]
                        l = fp - rs - rt * g
                        J[0] = gdu
                        J[1] = gdv
                        J[2] = gdu * x
                        J[3] = gdu * y
                        J[4] = gdv * x
                        J[5] = gdv * y
                        J[6] = g
                        J[7] = 1.0
                        for r in range(8):
                            jr = J[r]
                            b[r] += jr * l
                            for c in range(r, 8):
                                N[r, c] += jr * J[c]
                        ltl += l * l
                        sg += g
                        sgg += g * g
                        sfg += fp * g
                for r in range(8):
                    for c in range(r):
                        N[r, c] = N[c, r]
                if use_epi:
                    d = nu_e * (a0 - epi[0]) + nv_e * (b0 - epi[1])
                    N[0, 0] += epi_w * nu_e * nu_e
                    N[0, 1] += epi_w * nu_e * nv_e
                    N[1, 0] += epi_w * nu_e * nv_e
                    N[1, 1] += epi_w * nv_e * nv_e
                    b[0] -= epi_w * nu_e * d
                    b[1] -= epi_w * nv_e * d
                    ltl += epi_w * d * d
            if fixed_hessian:
                # H0 (D dx) = D^-1 b = acc
                _substitute(L, active, acc, J)
                for r in range(8):
                    dx[r] = J[r] / alpha if r < 6 else J[r]
            else:
                n_used = _solve_adaptive(N, b, active, det_tol, L, dx)
                if n_used < 0:
                    status = ST_SINGULAR
                    break
            # update
            if not forward:
                m11 = 1.0 + dx[2]
                m12 = dx[3]
                m21 = dx[4]
                m22 = 1.0 + dx[5]
                mdet = m11 * m22 - m12 * m21
                if not (mdet > 0.0625):
                    status = ST_DIVERGED
                    break
                w11 = m22 / mdet
                w12 = -m12 / mdet
                w21 = -m21 / mdet
                w22 = m11 / mdet
                na1 = a1 * w11 + a2 * w21
                na2 = a1 * w12 + a2 * w22
                nb1 = b1 * w11 + b2 * w21
                nb2 = b1 * w12 + b2 * w22
                du = na1 * dx[0] + na2 * dx[1]
                dv = nb1 * dx[0] + nb2 * dx[1]
                da = max(abs(na1 - a1), abs(na2 - a2), abs(nb1 - b1), abs(nb2 - b2))
                a0 -= du
                b0 -= dv
                a1, a2, b1, b2 = na1, na2, nb1, nb2
                alpha += dx[6]
                beta += dx[7]
                if not (alpha > 1e-3):
                    status = ST_DIVERGED
                    break
            else:
                du = dx[0]
                dv = dx[1]
                da = max(abs(dx[2]), abs(dx[3]), abs(dx[4]), abs(dx[5]))
                a0 += dx[0]
                b0 += dx[1]
                a1 += dx[2]
                a2 += dx[3]
                b1 += dx[4]
                b2 += dx[5]
                rt += dx[6]
                rs += dx[7]
                if not (rt > 1e-3):
                    status = ST_DIVERGED
                    break
            det = a1 * b2 - a2 * b1
            if not (det > 0.0625 and det < 16.0 and np.isfinite(a0) and np.isfinite(b0)):
                status = ST_DIVERGED
                break
            if abs(a0 - u_start) > big_shift or abs(b0 - v_start) > big_shift:
                status = ST_SHIFT
                break
            if abs(du) < conv_s and abs(dv) < conv_s and da < conv_a:
                status = ST_ACCEPTED
                break
        if stage == 0 and smooth2 and status == ST_ACCEPTED:
            # the residuals now compare the resampled search patch with an equally smoothed template; the
            # Jacobian and Hessian stay those of the template (second order in the smoothing)
            stage = 1
            conv_s = cfg[CFG_CONV_SHIFT]
            conv_a = cfg[CFG_CONV_AFFINE]
            _matched_smoothing(fr, hx, hy, a0, a1, a2, b0, b1, b2, tmp2, F2)
            Fr = F2
            sf = 0.0
            sff = 0.0
            for q in range(n):
                sf += F2[q]
                sff += F2[q] * F2[q]
            status = ST_NOT_CONVERGED
            max_iter = it + 5
            continue
        break
    if not forward:
        rt = 1.0 / alpha
        rs = -beta / alpha
    out[OUT_ITER] = it
    out[OUT_U] = a0
    out[OUT_V] = b0
    out[OUT_A0] = a0
    out[OUT_A0 + 1] = a1
    out[OUT_A0 + 2] = a2
    out[OUT_A0 + 3] = b0
    out[OUT_A0 + 4] = b1
    out[OUT_A0 + 5] = b2
    out[OUT_RS] = rs
    out[OUT_RT] = rt
    out[OUT_SHIFT_U] = a0 - u_start
    out[OUT_SHIFT_V] = b0 - v_start
    if use_epi:
        out[OUT_EPI_DIST] = nu_e * (a0 - epi[0]) + nv_e * (b0 - epi[1])
    if status == ST_ACCEPTED or status == ST_NOT_CONVERGED or status == ST_SHIFT:
        out[OUT_N_PARAMS] = n_used
        # a-posteriori sigma0 from v'Pv = l'Pl - x'A'Pl (last iteration)
        vtv = ltl
        for r in range(8):
            vtv -= dx[r] * b[r]
        redundancy = n + (1 if use_epi else 0) - n_used
        if vtv < 0.0:
            vtv = 0.0
        s0 = np.sqrt(vtv / redundancy) if redundancy > 0 else 0.0
        q00, q01, q11 = _shift_cofactors(L, active, cof)
        if fixed_hessian:
            q00 /= alpha * alpha
            q01 /= alpha * alpha
            q11 /= alpha * alpha
        if forward:
            cuu = q00
            cvv = q11
            out[OUT_SIGMA0] = s0
        else:
            # position covariance in the search image: A Q A^T (IC shifts live in template coords)
            cuu = a1 * a1 * q00 + 2.0 * a1 * a2 * q01 + a2 * a2 * q11
            cvv = b1 * b1 * q00 + 2.0 * b1 * b2 * q01 + b2 * b2 * q11
            out[OUT_SIGMA0] = s0 / alpha
        out[OUT_SIGMA_U] = s0 * np.sqrt(max(cuu, 0.0))
        out[OUT_SIGMA_V] = s0 * np.sqrt(max(cvv, 0.0))
        if not forward:
            sg = 0.0
            sgg = 0.0
            sfg = 0.0
            for q in range(n):
                sg += gv[q]
                sgg += gv[q] * gv[q]
                sfg += Fr[q] * gv[q]
        status = quality_status(out, cfg, status, use_epi, u_start, v_start, n, sf, sff, sg, sgg, sfg)
    out[OUT_STATUS] = status
    return status


@njit(cache=True, nogil=True, parallel=True)
def lsm_many(template, search, tpts, init, cfg, epi, out):
    """:func:`lsm_point` for every row: tpts (n, 2) [px], init (n, 8), epi (n, 4), out (n, N_OUT).

    Points are processed in chunks of 64, one workspace per chunk.
    """
    n = tpts.shape[0]
    size = workspace_size(max(1, int(cfg[CFG_HALF_X])), max(1, int(cfg[CFG_HALF_Y])))
    chunk = 64
    n_chunks = (n + chunk - 1) // chunk
    for c in prange(n_chunks):
        ws = np.empty(size)
        for k in range(c * chunk, min(n, (c + 1) * chunk)):
            lsm_point_ws(template, search, tpts[k, 0], tpts[k, 1], init[k], cfg, epi[k], out[k], ws)


@njit(cache=True, nogil=True)
def resample_patch_kernel(img, a0, a1, a2, b0, b1, b2, hx, hy, mode):
    """Patch (2hy+1, 2hx+1) at the affine positions; NaN where outside the valid sample region."""
    out = np.full((2 * hy + 1, 2 * hx + 1), np.nan)
    lo, hi = interp_margin(mode)
    h, w = img.shape
    for i in range(2 * hy + 1):
        y = float(i - hy)
        for j in range(2 * hx + 1):
            x = float(j - hx)
            u = a0 + a1 * x + a2 * y
            v = b0 + b1 * x + b2 * y
            if u >= lo and v >= lo and u <= w - 1.0 - hi and v <= h - 1.0 - hi:
                out[i, j] = sample(img, u, v, mode)
    return out
