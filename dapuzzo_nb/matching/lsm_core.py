"""The shared pieces of the least squares matching kernels (Gruen 1985; thesis 4.1, 4.2.3, 7.5.2; docs/lsm.md).

One skeleton serves every LSM of the toolkit: the affine and the second-order shape function (``ORDER_*``),
each in the inverse compositional (IC-GN, template gradients, constant Hessian; Baker & Matthews 2004, Gao
et al. 2015) and the forward Gruen formulation (``FORM_*``). :mod:`dapuzzo_nb.matching.lsm_kernels` builds
the four kernels (one per order × formulation) from the helpers here; the pieces that differ between the
orders (:func:`resample_residuals`, :func:`jtl`, :func:`template_rows`, :func:`compose_inverse`,
:func:`quad_change`) take the order as a flag ``quad``.

- Options reach numba as :class:`LSMConfig`, a named tuple built by ``LSMParams.kernel_config``.
- Parameters, in the order of the normal equations (a0 b0 first: judged on their own by the adaptive
  suppression; the quadratic terms last): ``a0 b0 a1 a2 b1 b2 rt rs a3 a4 a5 b3 b4 b5`` (:data:`PARAM_NAMES`).
  The warp: u = a0 + a1 x + a2 y + a3 x² + a4 xy + a5 y², v = b0 + b1 x + b2 y + b3 x² + b4 xy + b5 y²
  (x, y template offsets [px]); the radiometric model f = rs + rt g.
- Results go into a float64 vector of :data:`N_OUT` entries (indices ``OUT_*``); status codes are those of
  :mod:`dapuzzo_nb.status`.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from dapuzzo_nb import status as S

# ---- options ---------------------------------------------------------------------------------------
#: kernel options (built by :meth:`dapuzzo_nb.matching.lsm.LSMParams.kernel_config`; fields as LSMParams):
#: half_x, half_y [px]; use_* groups; max_iter; conv_shift [px], conv_affine [1]; max_sigma0 [grey],
#: max_sigma_xy [px], max_shift_xy [px]; epi_weight (× n patch pixels; 0 = off), max_epi [px]; interp
#: (INTERP_*); min_zncc (-1 = off); det_tol (Cholesky pivot / diagonal); matched_smoothing (bool);
#: adaptive_t (significance threshold |Δp|/σ_p of the adaptive parameter selection; 0 = off).
LSMConfig = namedtuple(
    "LSMConfig",
    [
        "half_x",
        "half_y",
        "use_shift",
        "use_affine",
        "use_rad_shift",
        "use_rad_scale",
        "max_iter",
        "conv_shift",
        "conv_affine",
        "max_sigma0",
        "max_sigma_xy",
        "max_shift_xy",
        "epi_weight",
        "max_epi",
        "interp",
        "min_zncc",
        "det_tol",
        "matched_smoothing",
        "adaptive_t",
    ],
)

INTERP_BILINEAR = 0
INTERP_BICUBIC = 1  # Keys cubic convolution, a = -0.5, on raw grey values
INTERP_BSPLINE3 = 2  # cubic B-spline on prefiltered coefficients (scipy.ndimage.spline_filter)

ORDER_AFFINE = 1
ORDER_QUADRATIC = 2
FORM_INVERSE_COMPOSITIONAL = 0
FORM_FORWARD = 1

#: kernel kinds (order × formulation), compile-time constants of the dispatch in lsm_kernels
KIND_AFFINE_IC = 1
KIND_AFFINE_FORWARD = 2
KIND_QUADRATIC_IC = 3
KIND_QUADRATIC_FORWARD = 4
KINDS = {
    (ORDER_AFFINE, FORM_INVERSE_COMPOSITIONAL): KIND_AFFINE_IC,
    (ORDER_AFFINE, FORM_FORWARD): KIND_AFFINE_FORWARD,
    (ORDER_QUADRATIC, FORM_INVERSE_COMPOSITIONAL): KIND_QUADRATIC_IC,
    (ORDER_QUADRATIC, FORM_FORWARD): KIND_QUADRATIC_FORWARD,
}

N_PARAMS = 14  # workspace and normal equations are sized for the second order
N_PARAMS_AFFINE = 8
PARAM_NAMES = ("a0", "b0", "a1", "a2", "b1", "b2", "rt", "rs", "a3", "a4", "a5", "b3", "b4", "b5")

# ---- output vector ---------------------------------------------------------------------------------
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
OUT_STATUS = 16  # status code (dapuzzo_nb.status) as float
OUT_SHIFT_U = 17  # displacement from the start approximation u [px]
OUT_SHIFT_V = 18  # displacement from the start approximation v [px]
OUT_N_PARAMS = 19  # parameters estimated in the last iteration (after suppression and selection)
OUT_Q0 = 20  # a3 a4 a5 b3 b4 b5 at 20..25 (second order; 0 for the affine kernels) [px⁻¹]
OUT_EXCLUDED = 26  # bit mask (bit i = PARAM_NAMES[i]) of the parameters the adaptive selection excluded
N_OUT = 27

_FAST = {"reassoc", "contract", "nsz"}  # reassociation vectorises the dot products; NaN checks stay valid


# ---- interpolation ---------------------------------------------------------------------------------
@njit(cache=True, nogil=True, inline="always")
def interp_margin(mode):
    """(low, high) margins [px] of the valid sample region: u in [low, w - 1 - high]."""
    if mode == INTERP_BILINEAR:
        return 0.0, 1e-9
    return 1.0, 2.0 + 1e-9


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


@njit(cache=True, nogil=True, inline="always")
def patch_inside(img, a0, a1, a2, b0, b1, b2, hx, hy, lo, hi):
    """True if the four corners of the affinely warped (2hx+1)x(2hy+1) patch lie in the valid sample region."""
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


@njit(cache=True, nogil=True, inline="always")
def bilinear_fast(img, u, v):
    """Bilinear grey value at (u, v) [px] that the caller knows lies inside [0, w-1) × [0, h-1)."""
    j0 = int(u)
    i0 = int(v)
    fx = u - j0
    fy = v - i0
    g00 = img[i0, j0]
    g01 = img[i0, j0 + 1]
    g10 = img[i0 + 1, j0]
    g11 = img[i0 + 1, j0 + 1]
    r0 = g00 + fx * (g01 - g00)
    r1 = g10 + fx * (g11 - g10)
    return r0 + fy * (r1 - r0)


# ---- normal equations with suppression of non-determinable parameters ------------------------------
@njit(cache=True, nogil=True)
def substitute(L, active, b, x, m):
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
def solve_adaptive(N, b, active, det_tol, L, x, m):
    """Cholesky of the active part of N (m × m) with suppression (Gruen's adaptive LSM: determinability).

    A parameter whose Cholesky pivot < det_tol · N_ii (multiple correlation with the earlier ones
    > √(1 − det_tol)) is suppressed; returns the number estimated, or −1 when a0 or b0 (indices 0, 1)
    should be estimated but is not determinable.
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
    substitute(L, active, b, x, m)
    return n_used


@njit(cache=True, nogil=True)
def cofactor_diagonal(L, active, e, y, q, m):
    """Diagonal of Q = N⁻¹ over the active parameters into ``q`` (m,), and (q00, q01, q11) of the shift."""
    q01 = 0.0
    q10 = 0.0
    for c in range(m):
        if active[c] == 0.0:
            q[c] = 0.0
            continue
        for i in range(m):
            e[i] = 1.0 if i == c else 0.0
        substitute(L, active, e, y, m)
        q[c] = y[c]
        if c == 0:
            q10 = y[1]
        elif c == 1:
            q01 = y[0]
    return q[0], 0.5 * (q01 + q10), q[1]


@njit(cache=True, nogil=True)
def shift_cofactors(L, active, e, y, m):
    """(q00, q01, q11) of Q = N⁻¹ over all m active parameters (the shift block of the full inverse)."""
    q00 = 0.0
    q01 = 0.0
    q10 = 0.0
    q11 = 0.0
    for c in range(2):
        for i in range(m):
            e[i] = 1.0 if i == c else 0.0
        substitute(L, active, e, y, m)
        if c == 0:
            q00 = y[0]
            q10 = y[1]
        else:
            q01 = y[0]
            q11 = y[1]
    return q00, 0.5 * (q01 + q10), q11


# ---- shared result pieces --------------------------------------------------------------------------
@njit(cache=True, nogil=True, inline="always")
def fail_out(out, status):
    """Fill ``out`` with NaN, 0 iterations / parameters / epipolar distance / exclusions and ``status``."""
    for k in range(N_OUT):
        out[k] = np.nan
    out[OUT_ITER] = 0.0
    out[OUT_EPI_DIST] = 0.0
    out[OUT_N_PARAMS] = 0.0
    out[OUT_EXCLUDED] = 0.0
    out[OUT_STATUS] = status


@njit(cache=True, nogil=True, inline="always")
def write_warp(out, wp, rs, rt, u_start, v_start, it):
    """The warp wp (12: a0..a5, b0..b5), radiometry and iterations into ``out``."""
    out[OUT_ITER] = it
    out[OUT_U] = wp[0]
    out[OUT_V] = wp[6]
    out[OUT_A0] = wp[0]
    out[OUT_A0 + 1] = wp[1]
    out[OUT_A0 + 2] = wp[2]
    out[OUT_A0 + 3] = wp[6]
    out[OUT_A0 + 4] = wp[7]
    out[OUT_A0 + 5] = wp[8]
    for q in range(3):
        out[OUT_Q0 + q] = wp[3 + q]
        out[OUT_Q0 + 3 + q] = wp[9 + q]
    out[OUT_RS] = rs
    out[OUT_RT] = rt
    out[OUT_SHIFT_U] = wp[0] - u_start
    out[OUT_SHIFT_V] = wp[6] - v_start


@njit(cache=True, nogil=True)
def quality_status(out, cfg, status, use_epi, u_start, v_start, n, sf, sff, sg, sgg, sfg):
    """ZNCC of the final patches from their sums (n pixels, Σf Σf² Σg Σg² Σfg) into ``out``, then the quality
    control of table C.1 on an accepted point, in order: displacement from (u_start, v_start) [px] (max x,y),
    σ0, σ of the position, epipolar distance, ZNCC. Returns the (possibly changed) status."""
    dfn = sff - sf * sf / n
    dgn = sgg - sg * sg / n
    if dfn > 0.0 and dgn > 0.0:
        out[OUT_ZNCC] = (sfg - sf * sg / n) / np.sqrt(dfn * dgn)
    else:
        out[OUT_ZNCC] = 0.0
    if status == S.OK:
        if abs(out[OUT_U] - u_start) > cfg.max_shift_xy or abs(out[OUT_V] - v_start) > cfg.max_shift_xy:
            return S.SHIFT_EXCEEDED
        if out[OUT_SIGMA0] > cfg.max_sigma0:
            return S.SIGMA0_EXCEEDED
        if out[OUT_SIGMA_U] > cfg.max_sigma_xy or out[OUT_SIGMA_V] > cfg.max_sigma_xy:
            return S.SIGMA_XY_EXCEEDED
        if use_epi and abs(out[OUT_EPI_DIST]) > cfg.max_epi:
            return S.EPIPOLAR_EXCEEDED
        if out[OUT_ZNCC] < cfg.min_zncc:
            return S.ZNCC_LOW
    return status


@njit(cache=True, nogil=True, inline="always")
def used_parameters(cfg, use, m):
    """The "used LSM parameters" groups of ``cfg`` as 1/0 flags in ``use`` (m = 8 or 14)."""
    use[0] = use[1] = 1.0 if cfg.use_shift else 0.0
    u_af = 1.0 if cfg.use_affine else 0.0
    for r in range(2, 6):
        use[r] = u_af
    use[6] = 1.0 if cfg.use_rad_scale else 0.0
    use[7] = 1.0 if cfg.use_rad_shift else 0.0
    for r in range(8, m):
        use[r] = u_af  # the quadratic terms go with the affine group


@njit(cache=True, nogil=True, inline="always")
def init_ok(tu, tv, init, rt_index=7):
    ok = np.isfinite(tu) and np.isfinite(tv)
    for k in range(init.shape[0]):
        ok = ok and np.isfinite(init[k])
    return ok and init[rt_index] != 0.0


@njit(cache=True, nogil=True, inline="always")
def warp_from_init(init, wp):
    """wp (12: a0..a5, b0..b5) from ``init`` (14: a0 a1 a2 b0 b1 b2 rs rt a3 a4 a5 b3 b4 b5)."""
    wp[0] = init[0]
    wp[1] = init[1]
    wp[2] = init[2]
    wp[6] = init[3]
    wp[7] = init[4]
    wp[8] = init[5]
    for q in range(3):
        wp[3 + q] = init[8 + q]
        wp[9 + q] = init[11 + q]


@njit(cache=True, nogil=True)
def select_parameters(dev, q, s0, active, use, t_crit, m):
    """Gruen's adaptive parameter selection: exclude every active shape or radiometric parameter (index ≥ 2)
    whose change from its start ``dev`` is not significant, |dev_i| < t_crit · s0 · √q_i. Returns the bit
    mask of the excluded parameters (0: none)."""
    mask = 0
    for r in range(2, m):
        if active[r] == 0.0 or use[r] == 0.0:
            continue
        sd = s0 * np.sqrt(max(q[r], 0.0))
        if abs(dev[r]) < t_crit * sd:
            use[r] = 0.0
            mask |= 1 << r
    return mask


# ---- pieces that differ between the orders ---------------------------------------------------------
# ``quad``: False for the affine, True for the second-order shape function. Plain compiled functions (numba's
# IR inlining costs more compile time than the branch costs at run time).
@njit(cache=True, nogil=True, inline="always")
def n_params(quad):
    """Number of parameters of the order: 8 (affine) or 14 (second order)."""
    return N_PARAMS if quad else N_PARAMS_AFFINE


@njit(cache=True, nogil=True, fastmath=_FAST)
def template_rows(quad, fr, Jm, hx, hy):
    """IC Jacobian rows of every template pixel from the patch ``fr`` (with a one-pixel frame; central
    differences) into Jm (m, n): a0 b0 a1 a2 b1 b2 → gx gy gx·x gx·y gy·x gy·y; rt → f; rs → 1; second
    order a3 a4 a5 b3 b4 b5 → gx·x² gx·xy gx·y² gy·x² gy·xy gy·y². Returns (Σf, Σf²)."""
    nx = 2 * hx + 1
    ny = 2 * hy + 1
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
            if quad:
                Jm[8, p] = gx * x * x
                Jm[9, p] = gx * x * y
                Jm[10, p] = gx * y * y
                Jm[11, p] = gy * x * x
                Jm[12, p] = gy * x * y
                Jm[13, p] = gy * y * y
            p += 1
    return sf, sff


@njit(cache=True, nogil=True, fastmath=_FAST)
def resample_residuals(quad, search, wp, alpha, beta, Fr, gv, lv, hx, hy, mode):
    """IC residuals: the search patch resampled under the warp ``wp`` into gv (n,), lv = g − α F − β.
    Returns False when the patch leaves the valid sample region (then gv, lv are incomplete)."""
    a0, a1, a2, a3, a4, a5 = wp[0], wp[1], wp[2], wp[3], wp[4], wp[5]
    b0, b1, b2, b3, b4, b5 = wp[6], wp[7], wp[8], wp[9], wp[10], wp[11]
    lo, hi = interp_margin(mode)
    nx = 2 * hx + 1
    ny = 2 * hy + 1
    p = 0
    if not quad:
        # affine: the patch is inside when its corners are
        if not patch_inside(search, a0, a1, a2, b0, b1, b2, hx, hy, lo, hi):
            return False
        if mode == INTERP_BILINEAR:
            for i in range(ny):
                y = float(i - hy)
                u_row = a0 + a2 * y - a1 * hx
                v_row = b0 + b2 * y - b1 * hx
                for j in range(nx):
                    gval = bilinear_fast(search, u_row + a1 * j, v_row + b1 * j)
                    gv[p] = gval
                    lv[p] = gval - alpha * Fr[p] - beta
                    p += 1
        else:
            for i in range(ny):
                y = float(i - hy)
                for j in range(nx):
                    x = float(j - hx)
                    gval = sample(search, a0 + a1 * x + a2 * y, b0 + b1 * x + b2 * y, mode)
                    gv[p] = gval
                    lv[p] = gval - alpha * Fr[p] - beta
                    p += 1
        return True
    h, w = search.shape
    umax = w - 1.0 - hi
    vmax = h - 1.0 - hi
    for i in range(ny):
        y = float(i - hy)
        ub = a0 + a2 * y + a5 * y * y
        vb = b0 + b2 * y + b5 * y * y
        uc = a1 + a4 * y
        vc = b1 + b4 * y
        for j in range(nx):
            x = float(j - hx)
            u = ub + (uc + a3 * x) * x
            v = vb + (vc + b3 * x) * x
            if not (u >= lo and u <= umax and v >= lo and v <= vmax):
                return False
            if mode == INTERP_BILINEAR:
                gval = sample(search, u, v, INTERP_BILINEAR)
            else:
                gval = sample(search, u, v, mode)
            gv[p] = gval
            lv[p] = gval - alpha * Fr[p] - beta
            p += 1
    return True


@njit(cache=True, nogil=True, fastmath=_FAST)
def jtl(quad, Jm, lv, acc, n):
    """acc[r] = Σ_q Jm[r, q] lv[q] for the order's m rows (row 7 is 1); returns Σ lv²."""
    # two fused passes over the pixels: the affine rows (and Σl, Σl²), then the second-order rows
    j0r, j1r, j2r, j3r, j4r, j5r, j6r = Jm[0], Jm[1], Jm[2], Jm[3], Jm[4], Jm[5], Jm[6]
    s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = 0.0
    ltl = 0.0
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
        ltl += lq * lq
    acc[0], acc[1], acc[2], acc[3], acc[4], acc[5], acc[6], acc[7] = s0, s1, s2, s3, s4, s5, s6, s7
    if quad:
        j8r, j9r, j10r, j11r, j12r, j13r = Jm[8], Jm[9], Jm[10], Jm[11], Jm[12], Jm[13]
        s8 = s9 = s10 = s11 = s12 = s13 = 0.0
        for q in range(n):
            lq = lv[q]
            s8 += j8r[q] * lq
            s9 += j9r[q] * lq
            s10 += j10r[q] * lq
            s11 += j11r[q] * lq
            s12 += j12r[q] * lq
            s13 += j13r[q] * lq
        acc[8], acc[9], acc[10], acc[11], acc[12], acc[13] = s8, s9, s10, s11, s12, s13
    return ltl


@njit(cache=True, nogil=True)
def compose_inverse(quad, wp, d, Mm, Mi):
    """wp ← W(wp) ∘ W_Δ⁻¹ for the IC update d (normal-equation order); False if W_Δ is degenerate."""
    if quad:
        return compose_inverse_quadratic(wp, d, Mm, Mi)
    m11 = 1.0 + d[2]
    m12 = d[3]
    m21 = d[4]
    m22 = 1.0 + d[5]
    mdet = m11 * m22 - m12 * m21
    if not (mdet > 0.0625):
        return False
    w11 = m22 / mdet
    w12 = -m12 / mdet
    w21 = -m21 / mdet
    w22 = m11 / mdet
    a1, a2, b1, b2 = wp[1], wp[2], wp[7], wp[8]
    na1 = a1 * w11 + a2 * w21
    na2 = a1 * w12 + a2 * w22
    nb1 = b1 * w11 + b2 * w21
    nb2 = b1 * w12 + b2 * w22
    wp[0] -= na1 * d[0] + na2 * d[1]
    wp[6] -= nb1 * d[0] + nb2 * d[1]
    wp[1], wp[2], wp[7], wp[8] = na1, na2, nb1, nb2
    return True


@njit(cache=True, nogil=True, inline="always")
def quad_change(quad, wp, prev, hs):
    """hs · max |Δ| of the second-order terms between ``prev`` and ``wp`` (0 for the affine order)."""
    d = 0.0
    if quad:
        for q in (3, 4, 5, 9, 10, 11):
            d = max(d, abs(wp[q] - prev[q]))
    return hs * d


@njit(cache=True, nogil=True)
def compose_inverse_quadratic(wp, d, Mm, Mi):
    """wp (12: a0..a5, b0..b5) ← W(wp) ∘ W_Δ⁻¹, second order (Gao et al. 2015).

    W_Δ: x → x + Δu, y → y + Δv with d = (Δa0, Δb0, Δa1, Δa2, Δb1, Δb2, ·, ·, Δa3, Δa4, Δa5, Δb3, Δb4, Δb5)
    (the normal-equation order). Second-order warps as 6×6 matrices on ξ = (x², xy, y², x, y, 1) (truncated
    to second order); exact at convergence (Δ = 0). Returns False if W_Δ is degenerate.
    """
    A1, A2, A3, A4, A5, A6 = d[8], d[9], d[10], 1.0 + d[2], d[3], d[0]
    B1, B2, B3, B4, B5, B6 = d[11], d[12], d[13], d[4], 1.0 + d[5], d[1]
    if not (A4 * B5 - A5 * B4 > 0.0625):
        return False
    Mm[0, 0] = A4 * A4 + 2.0 * A1 * A6
    Mm[0, 1] = 2.0 * A4 * A5 + 2.0 * A2 * A6
    Mm[0, 2] = A5 * A5 + 2.0 * A3 * A6
    Mm[0, 3] = 2.0 * A4 * A6
    Mm[0, 4] = 2.0 * A5 * A6
    Mm[0, 5] = A6 * A6
    Mm[1, 0] = A4 * B4 + A1 * B6 + B1 * A6
    Mm[1, 1] = A4 * B5 + A5 * B4 + A2 * B6 + B2 * A6
    Mm[1, 2] = A5 * B5 + A3 * B6 + B3 * A6
    Mm[1, 3] = A4 * B6 + B4 * A6
    Mm[1, 4] = A5 * B6 + B5 * A6
    Mm[1, 5] = A6 * B6
    Mm[2, 0] = B4 * B4 + 2.0 * B1 * B6
    Mm[2, 1] = 2.0 * B4 * B5 + 2.0 * B2 * B6
    Mm[2, 2] = B5 * B5 + 2.0 * B3 * B6
    Mm[2, 3] = 2.0 * B4 * B6
    Mm[2, 4] = 2.0 * B5 * B6
    Mm[2, 5] = B6 * B6
    Mm[3, 0], Mm[3, 1], Mm[3, 2], Mm[3, 3], Mm[3, 4], Mm[3, 5] = A1, A2, A3, A4, A5, A6
    Mm[4, 0], Mm[4, 1], Mm[4, 2], Mm[4, 3], Mm[4, 4], Mm[4, 5] = B1, B2, B3, B4, B5, B6
    for c in range(5):
        Mm[5, c] = 0.0
    Mm[5, 5] = 1.0
    # Gauss-Jordan inverse with partial pivoting
    for i in range(6):
        for j in range(6):
            Mi[i, j] = 1.0 if i == j else 0.0
    for c in range(6):
        piv = c
        best = abs(Mm[c, c])
        for r in range(c + 1, 6):
            if abs(Mm[r, c]) > best:
                best = abs(Mm[r, c])
                piv = r
        if not (best > 1e-12):
            return False
        if piv != c:
            for j in range(6):
                t = Mm[c, j]
                Mm[c, j] = Mm[piv, j]
                Mm[piv, j] = t
                t = Mi[c, j]
                Mi[c, j] = Mi[piv, j]
                Mi[piv, j] = t
        inv = 1.0 / Mm[c, c]
        for j in range(6):
            Mm[c, j] *= inv
            Mi[c, j] *= inv
        for r in range(6):
            if r != c:
                f = Mm[r, c]
                if f != 0.0:
                    for j in range(6):
                        Mm[r, j] -= f * Mm[c, j]
                        Mi[r, j] -= f * Mi[c, j]
    # new rows: (a3 a4 a5 a1 a2 a0) · Mi and (b3 b4 b5 b1 b2 b0) · Mi
    ru0, ru1, ru2, ru3, ru4, ru5 = wp[3], wp[4], wp[5], wp[1], wp[2], wp[0]
    rv0, rv1, rv2, rv3, rv4, rv5 = wp[9], wp[10], wp[11], wp[7], wp[8], wp[6]
    for j in range(6):  # Mm (now the identity) holds the new rows
        Mm[0, j] = ru0 * Mi[0, j] + ru1 * Mi[1, j] + ru2 * Mi[2, j] + ru3 * Mi[3, j] + ru4 * Mi[4, j] + ru5 * Mi[5, j]
        Mm[1, j] = rv0 * Mi[0, j] + rv1 * Mi[1, j] + rv2 * Mi[2, j] + rv3 * Mi[3, j] + rv4 * Mi[4, j] + rv5 * Mi[5, j]
    wp[3], wp[4], wp[5], wp[1], wp[2], wp[0] = Mm[0, 0], Mm[0, 1], Mm[0, 2], Mm[0, 3], Mm[0, 4], Mm[0, 5]
    wp[9], wp[10], wp[11], wp[7], wp[8], wp[6] = Mm[1, 0], Mm[1, 1], Mm[1, 2], Mm[1, 3], Mm[1, 4], Mm[1, 5]
    return True


# ---- workspace -------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def workspace_size(hx, hy):
    """float64 workspace length of every kernel kind for half patch sizes hx, hy [px]."""
    n = (2 * hx + 1) * (2 * hy + 1)
    nf = (2 * hx + 3) * (2 * hy + 3)
    m = N_PARAMS
    return 2 * nf + (m + 5) * n + 3 * m * m + 10 * m + 2 * 36 + 2 * 12 + 16 + (2 * hy + 3) * (2 * hx + 1)


@njit(cache=True, nogil=True, inline="always")
def workspace_views(ws, hx, hy):
    """The workspace as named views (persistent between the template side and the matches of a point):
    fr / gw (patch with a one-pixel frame, template / search), Jm (m, n) Jacobian rows (row 6 = template
    grey values F), gv, lv, F2 (n), H0, N, L (m, m), vec (10, m) small vectors, Mm, Mi (6, 6), wp, wp_prev
    (12), sc (16: sc[0] Σf, sc[1] Σf², sc[2] 1 when prepared, sc[3] 1 for a template on pixel centres),
    tmp ((ny+2), nx)."""
    m = N_PARAMS
    nx = 2 * hx + 1
    ny = 2 * hy + 1
    n = nx * ny
    nf = (nx + 2) * (ny + 2)
    o = 0
    fr = ws[o : o + nf].reshape((ny + 2, nx + 2))
    o += nf
    gw = ws[o : o + nf].reshape((ny + 2, nx + 2))
    o += nf
    Jm = ws[o : o + m * n].reshape((m, n))
    o += m * n
    gv = ws[o : o + n]
    o += n
    lv = ws[o : o + n]
    o += n
    F2 = ws[o : o + n]
    o += n
    o += 2 * n  # spare
    H0 = ws[o : o + m * m].reshape((m, m))
    o += m * m
    N = ws[o : o + m * m].reshape((m, m))
    o += m * m
    L = ws[o : o + m * m].reshape((m, m))
    o += m * m
    vec = ws[o : o + 10 * m].reshape((10, m))
    o += 10 * m
    Mm = ws[o : o + 36].reshape((6, 6))
    o += 36
    Mi = ws[o : o + 36].reshape((6, 6))
    o += 36
    wp = ws[o : o + 12]
    o += 12
    wp_prev = ws[o : o + 12]
    o += 12
    sc = ws[o : o + 16]
    o += 16
    tmp = ws[o : o + (ny + 2) * nx].reshape((ny + 2, nx))
    return fr, gw, Jm, gv, lv, F2, H0, N, L, vec, Mm, Mi, wp, wp_prev, sc, tmp


@njit(cache=True, nogil=True)
def fill_template_patch(template, tu, tv, hx, hy, mode, fr):
    """The template patch with a one-pixel frame into fr ((2hy+3), (2hx+3)); copies on pixel centres, else
    samples. Returns 0, TEMPLATE_BORDER or INVALID_INPUT."""
    if not (np.isfinite(tu) and np.isfinite(tv)) or hx < 1 or hy < 1:
        return S.INVALID_INPUT
    lo, hi = interp_margin(mode)
    if not patch_inside(template, tu, 1.0, 0.0, tv, 0.0, 1.0, hx + 1, hy + 1, lo, hi):
        return S.TEMPLATE_BORDER
    nx = 2 * hx + 1
    ny = 2 * hy + 1
    if tu == np.floor(tu) and tv == np.floor(tv) and mode != INTERP_BSPLINE3:
        iu = int(tu) - hx - 1
        iv = int(tv) - hy - 1
        for i in range(ny + 2):
            for j in range(nx + 2):
                fr[i, j] = template[iv + i, iu + j]
    else:
        for i in range(ny + 2):
            for j in range(nx + 2):
                fr[i, j] = sample(template, tu + (j - hx - 1), tv + (i - hy - 1), mode)
    return S.OK


@njit(cache=True, nogil=True)
def matched_smoothing(fr, hx, hy, wp, tmp, out):
    """Template patch values (n,) into ``out``, smoothed from ``fr`` (patch with a one-pixel frame) as
    bilinear resampling smooths the search patch under the warp's affine part: per pixel and axis the kernel
    [a, 1 − 2a, a], a = f(1 − f)/2, f the fraction of that pixel's search position (|H_f|² = 1 − 2f(1 − f)
    (1 − cos ω) for the two-tap [1 − f, f]). Without it the template is sharper than the resampled search
    patch by an amount that depends on f: a systematic error of a few 0.01 px (docs/lsm.md)."""
    a0, a1, a2, b0, b1, b2 = wp[0], wp[1], wp[2], wp[6], wp[7], wp[8]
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
