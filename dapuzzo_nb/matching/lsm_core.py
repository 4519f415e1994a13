"""The shared pieces of the least squares matching kernels (Gruen 1985; thesis 4.1, 4.2.3, 7.5.2; docs/lsm.md).

One skeleton serves every LSM of the toolkit: the affine and the second-order shape function (``ORDER_*``),
each in the inverse compositional (IC-GN, template gradients, constant Hessian; Baker & Matthews 2004, Gao
et al. 2015) and the forward Gruen formulation (``FORM_*``). :mod:`dapuzzo_nb.matching.lsm_kernels` (the
inverse compositional kernels and the dispatch) and :mod:`dapuzzo_nb.matching.lsm_forward` (the forward ones)
build the four kernels (one per order × formulation) from the helpers here and from the pieces that differ
between the orders, :mod:`dapuzzo_nb.matching.lsm_shape` (they take the order as a flag ``quad``).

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
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array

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
@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
def interp_margin(mode):
    """(low, high) margins [px] of the valid sample region: u in [low, w - 1 - high]."""
    if mode == INTERP_BILINEAR:
        return 0.0, 1e-9
    return 1.0, 2.0 + 1e-9


@njit(cache=True, nogil=True, fastmath=_FAST)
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


@njit(cache=True, nogil=True, fastmath=_FAST)
def _bspline_weights(t):
    s = 1.0 - t
    t2 = t * t
    return (
        s * s * s / 6.0,
        (3.0 * t2 * t - 6.0 * t2 + 4.0) / 6.0,
        (-3.0 * t2 * t + 3.0 * t2 + 3.0 * t + 1.0) / 6.0,
        t2 * t / 6.0,
    )


@njit(cache=True, nogil=True, fastmath=_FAST)
def sample(img, u, v, mode):
    """Grey value at (u, v) [px] by ``mode``; the caller guarantees (u, v) is inside the valid region."""
    h, w = img.shape
    j0 = int(np.floor(u))
    i0 = int(np.floor(v))
    fx = u - j0
    fy = v - i0
    one = np.uint64(1)
    if mode == INTERP_BILINEAR:
        if j0 >= w - 1:
            j0 = w - 2
            fx = u - j0
        if i0 >= h - 1:
            i0 = h - 2
            fy = v - i0
        ju = np.uint64(j0)  # unsigned: no wrap-around checks (the caller keeps (u, v) inside, see bilinear_fast)
        iu = np.uint64(i0)
        r0 = img[iu, ju] + fx * (img[iu, ju + one] - img[iu, ju])
        r1 = img[iu + one, ju] + fx * (img[iu + one, ju + one] - img[iu + one, ju])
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
    jm = np.uint64(j0 - 1)
    for k in range(4):
        i = np.uint64(i0 - 1 + k)
        row = (
            wx0 * img[i, jm]
            + wx1 * img[i, jm + one]
            + wx2 * img[i, jm + one + one]
            + wx3 * img[i, jm + one + one + one]
        )
        if k == 0:
            acc += wy0 * row
        elif k == 1:
            acc += wy1 * row
        elif k == 2:
            acc += wy2 * row
        else:
            acc += wy3 * row
    return acc


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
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


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
def bilinear_fast(img, u, v):
    """Bilinear grey value at (u, v) [px] that the caller knows lies inside [0, w-1) × [0, h-1).

    Unsigned indices: numba checks every signed index for a negative value (wrap-around), and those checks were
    about 30 % of the resampling of an LSM patch."""
    j0 = int(u)
    i0 = int(v)
    fx = u - j0
    fy = v - i0
    one = np.uint64(1)
    ju = np.uint64(j0)
    iu = np.uint64(i0)
    g00 = img[iu, ju]
    g01 = img[iu, ju + one]
    g10 = img[iu + one, ju]
    g11 = img[iu + one, ju + one]
    r0 = g00 + fx * (g01 - g00)
    r1 = g10 + fx * (g11 - g10)
    return r0 + fy * (r1 - r0)


# ---- the IC Hessian -------------------------------------------------------------------------------
@njit(cache=True, nogil=True, fastmath=_FAST)
def gram(J, H, m, n):
    """H (m, m) = J Jᵀ of the rows J (m, ≥ n) over their first n columns, in tiles of two rows × four columns:
    each loaded value serves two or four products (one dot product per entry loaded two values per product and
    was bound by the loads: 635 → 428 ns for m = 8, 1 850 → 1 153 ns for m = 14 at n = 169)."""
    r = 0
    while r < m:
        two = r + 1 < m
        ja = J[r]
        jb = J[r + 1] if two else J[r]
        c = r
        while c + 4 <= m:
            j0, j1, j2, j3 = J[c], J[c + 1], J[c + 2], J[c + 3]
            a0 = a1 = a2 = a3 = b0 = b1 = b2 = b3 = 0.0
            for q in range(n):
                x = ja[q]
                y = jb[q]
                g0 = j0[q]
                g1 = j1[q]
                g2 = j2[q]
                g3 = j3[q]
                a0 += x * g0
                a1 += x * g1
                a2 += x * g2
                a3 += x * g3
                b0 += y * g0
                b1 += y * g1
                b2 += y * g2
                b3 += y * g3
            H[r, c], H[r, c + 1], H[r, c + 2], H[r, c + 3] = a0, a1, a2, a3
            if two:
                H[r + 1, c], H[r + 1, c + 1], H[r + 1, c + 2], H[r + 1, c + 3] = b0, b1, b2, b3
            c += 4
        while c < m:
            jc = J[c]
            a = 0.0
            b = 0.0
            for q in range(n):
                a += ja[q] * jc[q]
                b += jb[q] * jc[q]
            H[r, c] = a
            if two:
                H[r + 1, c] = b
            c += 1
        r += 2
    for r in range(m):  # the lower triangle from the upper (row r + 1's entry in column r included)
        for c in range(r + 1, m):
            H[c, r] = H[r, c]


# ---- normal equations with suppression of non-determinable parameters ------------------------------
@njit(cache=True, nogil=True, fastmath=_FAST)
def substitute(L, b, x, m):
    """Solve L Lᵀ x = b on the active set (x = 0 for suppressed parameters); L as :func:`solve_adaptive` leaves
    it (the reciprocal of the factor's diagonal on the diagonal)."""
    # a suppressed row has a zero on L's diagonal (solve_adaptive never sets it): its x is 0 without a branch
    # (the branches around these loops made the cofactors 2.4x slower)
    for i in range(m):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s * L[i, i]
    for i in range(m - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, m):
            s -= L[k, i] * x[k]
        x[i] = s * L[i, i]


@njit(cache=True, nogil=True, fastmath=_FAST)
def solve_adaptive(N, b, active, det_tol, L, x, m):
    """Cholesky of the active part of N (m × m) with suppression (Gruen's adaptive LSM: determinability).

    A parameter whose Cholesky pivot < det_tol · N_ii (multiple correlation with the earlier ones
    > √(1 − det_tol)) is suppressed; returns the number estimated, or −1 when a0 or b0 (indices 0, 1)
    should be estimated but is not determinable. L gets the factor below its diagonal and the reciprocal of
    the factor's diagonal on it (the solves then multiply: a division costs about ten multiplications here);
    :func:`substitute` and :func:`inverse_column` read it so.
    """
    for i in range(m):  # the lower triangle and the diagonal: all that is read of L (and of N)
        for j in range(i + 1):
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
        inv = 1.0 / np.sqrt(d)
        L[i, i] = inv
        n_used += 1
        # the column below the pivot four rows at a time: four independent dot products instead of one chain of
        # dependent multiply-adds (each entry's own sum in the same order: the same bits); inactive rows stay 0
        j = i + 1
        while j + 3 < m:
            s0 = N[j, i]
            s1 = N[j + 1, i]
            s2 = N[j + 2, i]
            s3 = N[j + 3, i]
            for k in range(i):
                lik = L[i, k]
                s0 -= L[j, k] * lik
                s1 -= L[j + 1, k] * lik
                s2 -= L[j + 2, k] * lik
                s3 -= L[j + 3, k] * lik
            L[j, i] = s0 * inv if active[j] != 0.0 else 0.0
            L[j + 1, i] = s1 * inv if active[j + 1] != 0.0 else 0.0
            L[j + 2, i] = s2 * inv if active[j + 2] != 0.0 else 0.0
            L[j + 3, i] = s3 * inv if active[j + 3] != 0.0 else 0.0
            j += 4
        while j < m:
            if active[j] != 0.0:
                s = N[j, i]
                for k in range(i):
                    s -= L[j, k] * L[i, k]
                L[j, i] = s * inv
            j += 1
    substitute(L, b, x, m)
    return n_used


@njit(cache=True, nogil=True, fastmath=_FAST)
def inverse_column(L, c, y, m):
    """Column c of L⁻¹ on the active set into ``y`` (zero above c and on suppressed rows); c must be active; L as
    :func:`solve_adaptive` leaves it.
    With N = L Lᵀ, Q = N⁻¹ = L⁻ᵀ L⁻¹, so Q_ab = Σ_i (L⁻¹)_ia (L⁻¹)_ib: one forward pass per column."""
    for i in range(c):
        y[i] = 0.0
    y[c] = L[c, c]
    for i in range(c + 1, m):
        # a suppressed row has a zero on L's diagonal (solve_adaptive never sets it): its y is 0 without a branch
        s = 0.0
        for k in range(c, i):
            s -= L[i, k] * y[k]
        y[i] = s * L[i, i]


@njit(cache=True, nogil=True, fastmath=_FAST)
def cofactor_diagonal(L, active, e, y, q, m):
    """Diagonal of Q = N⁻¹ over the active parameters into ``q`` (m,), and (q00, q01, q11) of the shift
    (a0 and b0 are always active). Uses ``e`` and ``y`` (m,) as scratch."""
    q01 = 0.0
    for c in range(m):
        if active[c] == 0.0:
            q[c] = 0.0
            continue
        col = e if c == 0 else y
        inverse_column(L, c, col, m)
        s = 0.0
        for i in range(c, m):
            s += col[i] * col[i]
        q[c] = s
        if c == 1:
            for i in range(1, m):
                q01 += e[i] * y[i]
    return q[0], q01, q[1]


@njit(cache=True, nogil=True, fastmath=_FAST)
def shift_cofactors(L, e, y, m):
    """(q00, q01, q11) of Q = N⁻¹ over the active parameters (the shift block of the full inverse); L as
    :func:`solve_adaptive` leaves it."""
    inverse_column(L, 0, e, m)
    inverse_column(L, 1, y, m)
    q00 = 0.0
    q01 = 0.0
    q11 = 0.0
    for i in range(m):
        q00 += e[i] * e[i]
        q01 += e[i] * y[i]
        q11 += y[i] * y[i]
    return q00, q01, q11


# ---- epipolar pseudo-observation, σ̂0, step control (both formulations) ------------------------------
@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
def epi_rows(N, b, epi_w, c0, c1, d):
    """Add the epipolar pseudo-observation c·Δ = −d (weight epi_w) to N (shift block) and b; returns w d²."""
    N[0, 0] += epi_w * c0 * c0
    N[0, 1] += epi_w * c0 * c1
    N[1, 0] += epi_w * c0 * c1
    N[1, 1] += epi_w * c1 * c1
    b[0] += epi_w * c0 * d
    b[1] += epi_w * c1 * d
    return epi_w * d * d


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
def sigma0_estimate(ltl, xtb, n_obs, n_used):
    """σ̂0 from lᵀl − xᵀb of the last iteration and the redundancy n_obs − n_used (0 without redundancy)."""
    vtv = ltl - xtb
    if vtv < 0.0:
        vtv = 0.0
    redundancy = n_obs - n_used
    return np.sqrt(vtv / redundancy) if redundancy > 0 else 0.0


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
def halve_reversal(dx, du_prev, dv_prev, m):
    """Halve a step that reverses the previous shift step (2-cycles of Gauss-Newton on bilinear resampling)."""
    if dx[0] * du_prev + dx[1] * dv_prev < 0.0:
        for r in range(m):
            dx[r] *= 0.5


# ---- shared result pieces --------------------------------------------------------------------------
@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
def fail_out(out, status):
    """Fill ``out`` with NaN, 0 iterations / parameters / epipolar distance / exclusions and ``status``."""
    for k in range(N_OUT):
        out[k] = np.nan
    out[OUT_ITER] = 0.0
    out[OUT_EPI_DIST] = 0.0
    out[OUT_N_PARAMS] = 0.0
    out[OUT_EXCLUDED] = 0.0
    out[OUT_STATUS] = status


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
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


@njit(cache=True, nogil=True, fastmath=_FAST)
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


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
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


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
def init_ok(tu, tv, init, rt_index=7):
    ok = np.isfinite(tu) and np.isfinite(tv)
    for k in range(init.shape[0]):
        ok = ok and np.isfinite(init[k])
    return ok and init[rt_index] != 0.0


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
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


@njit(cache=True, nogil=True, fastmath=_FAST)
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


# ---- workspace -------------------------------------------------------------------------------------
def _null_view(context, builder, retty, data, shape, strides, itemsize):
    """An array value of type ``retty`` on ``data`` with no reference to its memory (a null meminfo).

    Creating and dropping a view that shares an array's meminfo costs an atomic increment and decrement of its
    reference count; a point's kernels carved about 50 such views (workspace rows, per-point rows), about 0.5 µs of
    a point. The caller must keep the array alive while the view is used (the workspaces and per-point arrays are
    arguments of the kernels that carve them) and must not return the view to Python."""
    out = make_array(retty)(context, builder)
    populate_array(
        out,
        data=data,
        shape=cgutils.pack_array(builder, shape),
        strides=cgutils.pack_array(builder, strides),
        itemsize=itemsize,
        meminfo=None,
        parent=None,
    )
    return out._getvalue()


def _itemsize(context, arr):
    return context.get_constant(types.intp, context.get_abi_sizeof(context.get_data_type(arr.dtype)))


def _workspace_view(arr, retty, ndim):
    """Code of the C view of the 1-D array ``arr`` from element o with the shape of the remaining arguments."""

    def codegen(context, builder, sig, args):
        src = make_array(sig.args[0])(context, builder, value=args[0])
        o_ = context.cast(builder, args[1], sig.args[1], types.intp)
        dims = [context.cast(builder, a, t, types.intp) for a, t in zip(args[2:], sig.args[2:])]
        itemsize = _itemsize(context, arr)
        strides = [itemsize] if ndim == 1 else [builder.mul(dims[1], itemsize), itemsize]
        return _null_view(context, builder, retty, builder.gep(src.data, [o_]), dims, strides, itemsize)

    return codegen


@intrinsic
def view2d(typingctx, arr, o, rows, cols):
    """The C-ordered (rows, cols) view of the 1-D C array ``arr`` from element ``o``, sharing its memory; no
    bounds check (the callers check the workspace size first), no reference to the memory (see
    :func:`_null_view`). ``arr[o : o + rows * cols].reshape(...)`` does the same through a call into numba's
    runtime: ~41 ns against 0.6 ns, and the workspace's ten 2-D views, carved on the template side and again for
    each match, were 19–22 % of a point's time (docs/performance.md)."""
    if not (isinstance(arr, types.Array) and arr.ndim == 1 and arr.layout == "C"):
        return None
    retty = types.Array(arr.dtype, 2, "C")
    return retty(arr, o, rows, cols), _workspace_view(arr, retty, 2)


@intrinsic
def view1d(typingctx, arr, o, n):
    """``arr[o : o + n]`` of the 1-D C array ``arr`` without a bounds check or a reference (see
    :func:`_null_view`)."""
    if not (isinstance(arr, types.Array) and arr.ndim == 1 and arr.layout == "C"):
        return None
    retty = types.Array(arr.dtype, 1, "C")
    return retty(arr, o, n), _workspace_view(arr, retty, 1)


@intrinsic
def sub_view(typingctx, arr, k):
    """``arr[k]`` of a C-contiguous array of two or more dimensions (a row, a plane) without a bounds check or a
    reference to the memory (see :func:`_null_view`): for the per-point rows of the kernels' inputs and
    outputs. The caller keeps ``arr`` alive and ``0 <= k < arr.shape[0]``."""
    if not (isinstance(arr, types.Array) and arr.ndim >= 2 and arr.layout == "C"):
        return None
    retty = types.Array(arr.dtype, arr.ndim - 1, "C", readonly=not arr.mutable)

    def codegen(context, builder, sig, args):
        src = make_array(sig.args[0])(context, builder, value=args[0])
        k_ = context.cast(builder, args[1], sig.args[1], types.intp)
        shape = cgutils.unpack_tuple(builder, src.shape, arr.ndim)
        strides = cgutils.unpack_tuple(builder, src.strides, arr.ndim)
        count = context.get_constant(types.intp, 1)
        for d in shape[1:]:
            count = builder.mul(count, d)
        data = builder.gep(src.data, [builder.mul(k_, count)])
        return _null_view(context, builder, retty, data, shape[1:], strides[1:], _itemsize(context, arr))

    return retty(arr, k), codegen


@intrinsic
def flat_view(typingctx, arr):
    """The 1-D view of all elements of a C-contiguous array, without a reference to its memory (see
    :func:`_null_view`); ``arr.ravel()`` goes through numba's runtime (about 40 ns) and counts references."""
    if not (isinstance(arr, types.Array) and arr.layout == "C"):
        return None
    retty = types.Array(arr.dtype, 1, "C", readonly=not arr.mutable)

    def codegen(context, builder, sig, args):
        src = make_array(sig.args[0])(context, builder, value=args[0])
        itemsize = _itemsize(context, arr)
        return _null_view(context, builder, retty, src.data, [src.nitems], [itemsize], itemsize)

    return retty(arr), codegen


@njit(cache=True, nogil=True, fastmath=_FAST)
def workspace_size(hx, hy):
    """float64 workspace length of every kernel kind for half patch sizes hx, hy [px]."""
    n = (2 * hx + 1) * (2 * hy + 1)
    nf = (2 * hx + 3) * (2 * hy + 3)
    m = N_PARAMS
    return 2 * nf + (m + 6) * n + 3 * m * m + 10 * m + 2 * 36 + 2 * 12 + 16 + (2 * hy + 3) * (2 * hx + 1)


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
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
    fr = view2d(ws, o, ny + 2, nx + 2)
    o += nf
    gw = view2d(ws, o, ny + 2, nx + 2)
    o += nf
    Jm = view2d(ws, o, m, n)
    o += m * n
    gv = view1d(ws, o, n)
    o += n
    lv = view1d(ws, o, n)
    o += n
    F2 = view1d(ws, o, n)
    o += n
    o += 3 * n  # the resampling's scratch (resample_scratch)
    H0 = view2d(ws, o, m, m)
    o += m * m
    N = view2d(ws, o, m, m)
    o += m * m
    L = view2d(ws, o, m, m)
    o += m * m
    vec = view2d(ws, o, 10, m)
    o += 10 * m
    Mm = view2d(ws, o, 6, 6)
    o += 36
    Mi = view2d(ws, o, 6, 6)
    o += 36
    wp = view1d(ws, o, 12)
    o += 12
    wp_prev = view1d(ws, o, 12)
    o += 12
    sc = view1d(ws, o, 16)
    o += 16
    tmp = view2d(ws, o, ny + 2, nx)
    return fr, gw, Jm, gv, lv, F2, H0, N, L, vec, Mm, Mi, wp, wp_prev, sc, tmp


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
def resample_scratch(ws, hx, hy):
    """(3, n) scratch of the workspace behind F2 (see :func:`workspace_views`): the flat pixel index (as float) and
    the two fractions of every sample of a bilinear resampling."""
    m = N_PARAMS
    n = (2 * hx + 1) * (2 * hy + 1)
    nf = (2 * hx + 3) * (2 * hy + 3)
    return view2d(ws, 2 * nf + m * n + 3 * n, 3, n)


@njit(cache=True, nogil=True, fastmath=_FAST)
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
            r = np.uint64(iv + i)  # unsigned: no wrap-around checks (inside, tested above)
            for j in range(nx + 2):
                fr[i, j] = template[r, np.uint64(iu + j)]
    elif mode == INTERP_BILINEAR:
        for i in range(ny + 2):
            for j in range(nx + 2):
                fr[i, j] = bilinear_fast(template, tu + (j - hx - 1), tv + (i - hy - 1))
    else:
        for i in range(ny + 2):
            for j in range(nx + 2):
                fr[i, j] = sample(template, tu + (j - hx - 1), tv + (i - hy - 1), mode)
    return S.OK


@njit(cache=True, nogil=True, fastmath=_FAST)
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


@njit(cache=True, nogil=True, fastmath=_FAST)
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
