"""Second-order (quadratic shape function) least squares matching (docs/lsm_quadratic.md).

Affine LSM (Gruen 1985; thesis 4.2.3) is biased on curved surfaces: over a patch the mapping between
two views of a convex surface is not affine, and the best affine fit of u = ... + a3 x² + a5 y² over a
symmetric patch shifts the centre by ≈ a3 <x²> + a5 <y²> (∝ patch²). The cure from digital image
correlation is the second-order shape function (Lu & Cary 2000):

    u = a0 + a1 x + a2 y + a3 x² + a4 x y + a5 y²,   v = b0 + b1 x + b2 y + b3 x² + b4 x y + b5 y²,
    f(x, y) − e = rs + rt · g(u, v)

(x, y template offsets [px]; 12 geometric + 2 radiometric parameters), solved as selected by
``cfg[CFG_FORMULATION]``: forward (Gruen; search-image gradients, additive update) or inverse
compositional (IC-GN2 of DIC, Gao et al. 2015: template gradients, constant 14×14 Hessian, warp update
W ← W ∘ W(Δp)⁻¹ with 6×6 second-order warp matrices; the default, ≈ 2× faster), with the conventions of
:func:`dapuzzo_nb.matching.lsm_kernels.lsm_point_ws` (same arguments, ``cfg``/``out``/``epi`` layout,
status codes and quality checks; docs/lsm.md).

Numba-callable:
- ``lsm_point_quadratic_ws(template, search, tu, tv, init, cfg, epi, out, ws)``
- ``lsm_point_quadratic_ws2(template, search, tu, tv, init, cfg, epi, out, out_quad, ws)``
  (also returns a3 a4 a5 b3 b4 b5 in ``out_quad`` float64[6])
- ``lsm_point_order_ws(...)``: affine when ``cfg[CFG_WARP_ORDER] < 1.5``, quadratic when it is 2.
- ``workspace_size_quadratic(hx, hy)``: large enough for all three (and the affine kernel).
"""

from __future__ import annotations

import numpy as np
from numba import errors, literally, njit, prange, types
from numba.extending import overload

from dapuzzo_nb.matching import lsm_kernels as K
from dapuzzo_nb.matching.lsm import LSMParams, LSMResult, prepare_image, prepare_starts, row_band_order
from dapuzzo_nb.matching.lsm_kernels import (
    CFG_CONV_AFFINE,
    CFG_CONV_SHIFT,
    CFG_DET_TOL,
    CFG_EPI_WEIGHT,
    CFG_FORMULATION,
    CFG_HALF_X,
    CFG_HALF_Y,
    CFG_INTERP,
    CFG_MAX_ITER,
    CFG_MAX_SHIFT_XY,
    CFG_USE_AFFINE,
    CFG_USE_RAD_SCALE,
    CFG_USE_RAD_SHIFT,
    CFG_USE_SHIFT,
    FORM_FORWARD,
    INTERP_BILINEAR,
    INTERP_BSPLINE3,
    N_CFG,
    N_OUT,
    OUT_A0,
    OUT_EPI_DIST,
    OUT_ITER,
    OUT_N_PARAMS,
    OUT_RS,
    OUT_RT,
    OUT_SHIFT_U,
    OUT_SHIFT_V,
    OUT_SIGMA0,
    OUT_SIGMA_U,
    OUT_SIGMA_V,
    OUT_STATUS,
    OUT_U,
    OUT_V,
    ST_ACCEPTED,
    ST_DIVERGED,
    ST_INVALID,
    ST_LEFT_IMAGE,
    ST_NOT_CONVERGED,
    ST_SHIFT,
    ST_SINGULAR,
    ST_TEMPLATE_BORDER,
    _shift_cofactors_m,
    _solve_adaptive_m,
    _substitute_m,
    interp_margin,
    sample,
)

#: cfg index of the warp order (reserved slot 18 of lsm_kernels): 0 or 1 = affine, 2 = quadratic
CFG_WARP_ORDER = 18
WARP_AFFINE = 1
WARP_QUADRATIC = 2

#: unknowns in the normal equations, in this order (a0 b0 first: judged on their own by the adaptive
#: suppression; the quadratic terms last: suppressed first when the texture cannot determine them)
N_PARAMS = 14
PARAM_NAMES = ("a0", "b0", "a1", "a2", "b1", "b2", "rt", "rs", "a3", "a4", "a5", "b3", "b4", "b5")
N_QUAD_OUT = 6  # out_quad: a3 a4 a5 b3 b4 b5

_FAST = {"reassoc", "contract", "nsz"}


# ---- workspace ----------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _core_size(hx, hy):
    n = (2 * hx + 1) * (2 * hy + 1)
    nf = (2 * hx + 3) * (2 * hy + 3)
    return 2 * nf + (N_PARAMS + 2) * n + 3 * N_PARAMS * N_PARAMS + 7 * N_PARAMS + 100


@njit(cache=True, nogil=True)
def workspace_size_quadratic(hx, hy):
    """float64 workspace length for half sizes hx, hy [px], enough for :func:`lsm_point_quadratic_ws`,
    :func:`lsm_point_quadratic_ws2`, :func:`lsm_point_order_ws` and ``lsm_kernels.lsm_point_ws``."""
    return max(_core_size(hx, hy) + N_QUAD_OUT, K.workspace_size(hx, hy))


# ---- the single-point matcher --------------------------------------------------------------------
@njit(cache=True, nogil=True)
def lsm_point_quadratic_ws2(template, search, tu, tv, init, cfg, epi, out, out_quad, ws):
    """Quadratic-warp LSM of one point; ``out`` as lsm_point_ws, ``out_quad`` = a3 a4 a5 b3 b4 b5.

    ``init`` float64[8] a0 a1 a2 b0 b1 b2 rs rt (the quadratic terms start at 0); ``ws`` float64 of
    length >= workspace_size_quadratic(hx, hy) - 6. ``cfg[CFG_FORMULATION]``: forward (Gruen) or
    inverse compositional (constant Hessian). Returns the status code.
    """
    if int(cfg[CFG_FORMULATION]) == FORM_FORWARD:
        return _quadratic_forward(template, search, tu, tv, init, np.zeros(N_QUAD_OUT), cfg, epi, out, out_quad, ws)
    return _quadratic_ic(template, search, tu, tv, init, cfg, epi, out, out_quad, ws)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _quadratic_forward(template, search, tu, tv, init, init_quad, cfg, epi, out, out_quad, ws):
    """Forward (Gruen) quadratic LSM: search-image gradients, additive update; starts at ``init`` and
    ``init_quad`` (a3 a4 a5 b3 b4 b5)."""
    fail_out(out, out_quad, ST_NOT_CONVERGED)  # every field defined before any early exit
    hx = int(cfg[CFG_HALF_X])
    hy = int(cfg[CFG_HALF_Y])
    mode = int(cfg[CFG_INTERP])
    max_iter = int(cfg[CFG_MAX_ITER])
    det_tol = cfg[CFG_DET_TOL]
    a0, a1, a2, b0, b1, b2, rs, rt = init[0], init[1], init[2], init[3], init[4], init[5], init[6], init[7]
    a3, a4, a5, b3, b4, b5 = init_quad[0], init_quad[1], init_quad[2], init_quad[3], init_quad[4], init_quad[5]
    ok = np.isfinite(tu) and np.isfinite(tv)
    for k in range(8):
        ok = ok and np.isfinite(init[k])
    if not ok or rt == 0.0 or hx < 1 or hy < 1:
        out[OUT_STATUS] = ST_INVALID
        return ST_INVALID
    u_start = a0
    v_start = b0
    lo, hi = interp_margin(mode)
    # same template check as the affine kernel (patch plus a one-pixel frame)
    if not K._patch_inside(template, tu, 1.0, 0.0, tv, 0.0, 1.0, hx + 1, hy + 1, lo, hi):
        out[OUT_STATUS] = ST_TEMPLATE_BORDER
        return ST_TEMPLATE_BORDER
    m = N_PARAMS
    nx = 2 * hx + 1
    ny = 2 * hy + 1
    n = nx * ny
    nf = (nx + 2) * (ny + 2)
    if ws.shape[0] < _core_size(hx, hy):
        out[OUT_STATUS] = ST_INVALID
        return ST_INVALID
    o = 0
    gw = ws[o : o + nf].reshape((ny + 2, nx + 2))
    o += nf
    Jm = ws[o : o + m * n].reshape((m, n))
    o += m * n
    F = ws[o : o + n]
    o += n
    lv = ws[o : o + n]
    o += n
    N = ws[o : o + m * m].reshape((m, m))
    o += m * m
    L = ws[o : o + m * m].reshape((m, m))
    o += m * m
    b = ws[o : o + m]
    o += m
    dx = ws[o : o + m]
    o += m
    use = ws[o : o + m]
    o += m
    active = ws[o : o + m]
    o += m
    e = ws[o : o + m]
    o += m
    y_tmp = ws[o : o + m]
    o += m
    # template grey values of the patch
    integer_point = tu == np.floor(tu) and tv == np.floor(tv) and mode != INTERP_BSPLINE3
    sf = 0.0
    sff = 0.0
    p = 0
    for i in range(ny):
        for j in range(nx):
            if integer_point:
                fp = template[int(tv) - hy + i, int(tu) - hx + j]
            else:
                fp = sample(template, tu + (j - hx), tv + (i - hy), mode)
            F[p] = fp
            sf += fp
            sff += fp * fp
            p += 1
    u_sh = 1.0 if cfg[CFG_USE_SHIFT] != 0.0 else 0.0
    u_af = 1.0 if cfg[CFG_USE_AFFINE] != 0.0 else 0.0
    use[0] = use[1] = u_sh
    for r in range(2, 6):
        use[r] = u_af
    use[6] = 1.0 if cfg[CFG_USE_RAD_SCALE] != 0.0 else 0.0
    use[7] = 1.0 if cfg[CFG_USE_RAD_SHIFT] != 0.0 else 0.0
    for r in range(8, m):
        use[r] = u_af  # the quadratic terms go with the affine group
    epi_w = cfg[CFG_EPI_WEIGHT] * n
    use_epi = epi_w > 0.0
    nu_e = -epi[3]
    nv_e = epi[2]
    for r in range(m):
        dx[r] = 0.0
        b[r] = 0.0
        active[r] = 0.0
    h, w = search.shape
    umax = w - 1.0 - hi
    vmax = h - 1.0 - hi
    hs = float(max(hx, hy))
    status = ST_NOT_CONVERGED
    ltl = 0.0
    sg = 0.0
    sgg = 0.0
    sfg = 0.0
    n_used = 0
    it = 0
    big_shift = 3.0 * cfg[CFG_MAX_SHIFT_XY] + 2.0
    du_prev = 0.0
    dv_prev = 0.0
    while it < max_iter:
        it += 1
        # resample the search patch with a one-pixel frame at the quadratic positions
        inside = True
        for i in range(ny + 2):
            y = float(i - hy - 1)
            ub = a0 + a2 * y + a5 * y * y
            vb = b0 + b2 * y + b5 * y * y
            uc = a1 + a4 * y
            vc = b1 + b4 * y
            for j in range(nx + 2):
                x = float(j - hx - 1)
                u = ub + (uc + a3 * x) * x
                v = vb + (vc + b3 * x) * x
                if not (u >= lo and u <= umax and v >= lo and v <= vmax):
                    inside = False
                    break
                gw[i, j] = sample(search, u, v, mode)
            if not inside:
                break
        if not inside:
            status = ST_LEFT_IMAGE
            break
        ltl = 0.0
        sg = 0.0
        sgg = 0.0
        sfg = 0.0
        degenerate = False
        p = 0
        for i in range(ny):
            y = float(i - hy)
            for j in range(nx):
                x = float(j - hx)
                g = gw[i + 1, j + 1]
                gxx = 0.5 * (gw[i + 1, j + 2] - gw[i + 1, j])
                gyy = 0.5 * (gw[i + 2, j + 1] - gw[i, j + 1])
                # local Jacobian d(u, v)/d(x, y) of the quadratic warp; d/du = J^-T d/dx
                j11 = a1 + 2.0 * a3 * x + a4 * y
                j12 = a2 + a4 * x + 2.0 * a5 * y
                j21 = b1 + 2.0 * b3 * x + b4 * y
                j22 = b2 + b4 * x + 2.0 * b5 * y
                det = j11 * j22 - j12 * j21
                if not (det > 0.0625 and det < 16.0):
                    degenerate = True
                    det = 1.0
                s = rt / det
                gdu = s * (j22 * gxx - j21 * gyy)
                gdv = s * (j11 * gyy - j12 * gxx)
                fp = F[p]
                l = fp - rs - rt * g
                xx = x * x
                xy = x * y
                yy = y * y
                Jm[0, p] = gdu
                Jm[1, p] = gdv
                Jm[2, p] = gdu * x
                Jm[3, p] = gdu * y
                Jm[4, p] = gdv * x
                Jm[5, p] = gdv * y
                Jm[6, p] = g
                Jm[7, p] = 1.0
                Jm[8, p] = gdu * xx
                Jm[9, p] = gdu * xy
                Jm[10, p] = gdu * yy
                Jm[11, p] = gdv * xx
                Jm[12, p] = gdv * xy
                Jm[13, p] = gdv * yy
                lv[p] = l
                ltl += l * l
                sg += g
                sgg += g * g
                sfg += fp * g
                p += 1
        if degenerate:
            status = ST_DIVERGED
            break
        for r in range(m):
            active[r] = use[r]
            jr = Jm[r]
            acc = 0.0
            for q in range(n):
                acc += jr[q] * lv[q]
            b[r] = acc
            if use[r] == 0.0:
                for c in range(r, m):
                    N[r, c] = 0.0
                    N[c, r] = 0.0
                continue
            for c in range(r, m):
                if use[c] == 0.0:
                    N[r, c] = 0.0
                    N[c, r] = 0.0
                    continue
                jc = Jm[c]
                acc = 0.0
                for q in range(n):
                    acc += jr[q] * jc[q]
                N[r, c] = acc
                N[c, r] = acc
        if use_epi:
            d = nu_e * (a0 - epi[0]) + nv_e * (b0 - epi[1])
            N[0, 0] += epi_w * nu_e * nu_e
            N[0, 1] += epi_w * nu_e * nv_e
            N[1, 0] += epi_w * nu_e * nv_e
            N[1, 1] += epi_w * nv_e * nv_e
            b[0] -= epi_w * nu_e * d
            b[1] -= epi_w * nv_e * d
            ltl += epi_w * d * d
        n_used = _solve_adaptive_m(N, b, active, det_tol, L, dx, m)
        if n_used < 0:
            status = ST_SINGULAR
            break
        # a step that reverses the previous shift step (a 2-cycle, typical of forward Gauss-Newton on
        # bilinear resampling with few pixels per parameter) is halved: lands near the fixed point
        if dx[0] * du_prev + dx[1] * dv_prev < 0.0:
            for r in range(m):
                dx[r] *= 0.5
        du = dx[0]
        dv = dx[1]
        du_prev = du
        dv_prev = dv
        da = max(abs(dx[2]), abs(dx[3]), abs(dx[4]), abs(dx[5]))
        for r in range(8, m):
            da = max(da, hs * abs(dx[r]))
        a0 += dx[0]
        b0 += dx[1]
        a1 += dx[2]
        a2 += dx[3]
        b1 += dx[4]
        b2 += dx[5]
        rt += dx[6]
        rs += dx[7]
        a3 += dx[8]
        a4 += dx[9]
        a5 += dx[10]
        b3 += dx[11]
        b4 += dx[12]
        b5 += dx[13]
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
        if abs(du) < cfg[CFG_CONV_SHIFT] and abs(dv) < cfg[CFG_CONV_SHIFT] and da < cfg[CFG_CONV_AFFINE]:
            status = ST_ACCEPTED
            break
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
    out_quad[0] = a3
    out_quad[1] = a4
    out_quad[2] = a5
    out_quad[3] = b3
    out_quad[4] = b4
    out_quad[5] = b5
    if use_epi:
        out[OUT_EPI_DIST] = nu_e * (a0 - epi[0]) + nv_e * (b0 - epi[1])
    if status == ST_ACCEPTED or status == ST_NOT_CONVERGED or status == ST_SHIFT:
        out[OUT_N_PARAMS] = n_used
        vtv = ltl
        for r in range(m):
            vtv -= dx[r] * b[r]
        redundancy = n + (1 if use_epi else 0) - n_used
        if vtv < 0.0:
            vtv = 0.0
        s0 = np.sqrt(vtv / redundancy) if redundancy > 0 else 0.0
        q00, q01, q11 = _shift_cofactors_m(L, active, e, y_tmp, m)
        out[OUT_SIGMA0] = s0
        out[OUT_SIGMA_U] = s0 * np.sqrt(max(q00, 0.0))
        out[OUT_SIGMA_V] = s0 * np.sqrt(max(q11, 0.0))
        status = K.quality_status(out, cfg, status, use_epi, u_start, v_start, n, sf, sff, sg, sgg, sfg)
    out[OUT_STATUS] = status
    return status


@njit(cache=True, nogil=True)
def _compose_inverse(a, d, Mm, Mi):
    """a (12: a0..a5, b0..b5 as u = a0 + a1 x + a2 y + a3 x² + a4 xy + a5 y²) ← W(a) ∘ W_Δ⁻¹.

    W_Δ: x → x + Δu, y → y + Δv with d = (Δa0, Δb0, Δa1, Δa2, Δb1, Δb2, ·, ·, Δa3, Δa4, Δa5, Δb3, Δb4, Δb5)
    (the normal-equation order). Second-order warps as 6×6 matrices on ξ = (x², xy, y², x, y, 1)
    (truncated to second order; Gao et al. 2015); exact at convergence (Δ = 0). Returns False if
    W_Δ is degenerate.
    """
    # coefficients of u' = x + Δu, v' = y + Δv in the basis (x², xy, y², x, y, 1)
    A1, A2, A3, A4, A5, A6 = d[8], d[9], d[10], 1.0 + d[2], d[3], d[0]
    B1, B2, B3, B4, B5, B6 = d[11], d[12], d[13], d[4], 1.0 + d[5], d[1]
    if not (A4 * B5 - A5 * B4 > 0.0625):
        return False
    # row u'²
    Mm[0, 0] = A4 * A4 + 2.0 * A1 * A6
    Mm[0, 1] = 2.0 * A4 * A5 + 2.0 * A2 * A6
    Mm[0, 2] = A5 * A5 + 2.0 * A3 * A6
    Mm[0, 3] = 2.0 * A4 * A6
    Mm[0, 4] = 2.0 * A5 * A6
    Mm[0, 5] = A6 * A6
    # row u'v'
    Mm[1, 0] = A4 * B4 + A1 * B6 + B1 * A6
    Mm[1, 1] = A4 * B5 + A5 * B4 + A2 * B6 + B2 * A6
    Mm[1, 2] = A5 * B5 + A3 * B6 + B3 * A6
    Mm[1, 3] = A4 * B6 + B4 * A6
    Mm[1, 4] = A5 * B6 + B5 * A6
    Mm[1, 5] = A6 * B6
    # row v'²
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
    ru0, ru1, ru2, ru3, ru4, ru5 = a[3], a[4], a[5], a[1], a[2], a[0]
    rv0, rv1, rv2, rv3, rv4, rv5 = a[9], a[10], a[11], a[7], a[8], a[6]
    for j in range(6):  # Mm (now the identity) holds the new rows
        Mm[0, j] = ru0 * Mi[0, j] + ru1 * Mi[1, j] + ru2 * Mi[2, j] + ru3 * Mi[3, j] + ru4 * Mi[4, j] + ru5 * Mi[5, j]
        Mm[1, j] = rv0 * Mi[0, j] + rv1 * Mi[1, j] + rv2 * Mi[2, j] + rv3 * Mi[3, j] + rv4 * Mi[4, j] + rv5 * Mi[5, j]
    a[3], a[4], a[5], a[1], a[2], a[0] = Mm[0, 0], Mm[0, 1], Mm[0, 2], Mm[0, 3], Mm[0, 4], Mm[0, 5]
    a[9], a[10], a[11], a[7], a[8], a[6] = Mm[1, 0], Mm[1, 1], Mm[1, 2], Mm[1, 3], Mm[1, 4], Mm[1, 5]
    return True


@njit(cache=True, nogil=True)
def fail_out(out, out_quad, status):
    """Fill ``out`` (N_OUT) and ``out_quad`` with NaN, 0 iterations / parameters / epipolar distance and ``status``."""
    for k in range(N_OUT):
        out[k] = np.nan
    for k in range(out_quad.shape[0]):
        out_quad[k] = np.nan
    out[OUT_ITER] = 0.0
    out[OUT_EPI_DIST] = 0.0
    out[OUT_N_PARAMS] = 0.0
    out[OUT_STATUS] = status


@njit(cache=True, nogil=True)
def _ic_views(ws, hx, hy):
    """The IC-GN2 workspace (layout of :func:`_core_size`) as named views.

    Persistent between :func:`ic_template` and :func:`ic_match`: fr, Jm (row 6 = template grey values
    F), H0 and ``sc`` (sc[0] = Σf, sc[1] = Σf², sc[2] = 1 when prepared; sc[8:14] zero quadratic start).
    """
    m = N_PARAMS
    nx = 2 * hx + 1
    ny = 2 * hy + 1
    n = nx * ny
    nf = (nx + 2) * (ny + 2)
    o = 0
    fr = ws[o : o + nf].reshape((ny + 2, nx + 2))
    o += 2 * nf
    Jm = ws[o : o + m * n].reshape((m, n))
    o += m * n
    gv = ws[o : o + n]
    o += n
    lv = ws[o : o + n]
    o += n
    H0 = ws[o : o + m * m].reshape((m, m))
    o += m * m
    N = ws[o : o + m * m].reshape((m, m))
    o += m * m
    L = ws[o : o + m * m].reshape((m, m))
    o += m * m
    vec = ws[o : o + 7 * m].reshape((7, m))  # b dx use active acc e y_tmp
    o += 7 * m
    Mm = ws[o : o + 36].reshape((6, 6))
    o += 36
    Mi = ws[o : o + 36].reshape((6, 6))
    o += 36
    wp = ws[o : o + 12]  # warp a0..a5, b0..b5
    o += 12
    sc = ws[o : o + 16]
    return fr, Jm, gv, lv, H0, N, L, vec, Mm, Mi, wp, sc


@njit(cache=True, nogil=True, fastmath=_FAST)
def ic_template(template, tu, tv, cfg, ws):
    """IC-GN2 template side of the point (tu, tv) [px]: patch, Jacobian rows and constant Hessian H0 into ``ws``.

    Done once per template point and patch size; :func:`ic_match` then matches it in any number of search
    images. Returns 0, ST_TEMPLATE_BORDER or ST_INVALID.
    """
    hx = int(cfg[CFG_HALF_X])
    hy = int(cfg[CFG_HALF_Y])
    if not (np.isfinite(tu) and np.isfinite(tv)) or hx < 1 or hy < 1 or ws.shape[0] < _core_size(hx, hy):
        return ST_INVALID
    mode = int(cfg[CFG_INTERP])
    lo, hi = interp_margin(mode)
    fr, Jm, gv, lv, H0, N, L, vec, Mm, Mi, wp, sc = _ic_views(ws, hx, hy)
    sc[2] = 0.0
    if not K._patch_inside(template, tu, 1.0, 0.0, tv, 0.0, 1.0, hx + 1, hy + 1, lo, hi):
        return ST_TEMPLATE_BORDER
    m = N_PARAMS
    nx = 2 * hx + 1
    ny = 2 * hy + 1
    n = nx * ny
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
            Jm[8, p] = gx * x * x
            Jm[9, p] = gx * x * y
            Jm[10, p] = gx * y * y
            Jm[11, p] = gy * x * x
            Jm[12, p] = gy * x * y
            Jm[13, p] = gy * y * y
            p += 1
    for r in range(m):
        jr = Jm[r]
        for c in range(r, m):
            jc = Jm[c]
            s = 0.0
            for q in range(n):
                s += jr[q] * jc[q]
            H0[r, c] = s
            H0[c, r] = s
    sc[0] = sf
    sc[1] = sff
    sc[2] = 1.0
    for k in range(8, 14):
        sc[k] = 0.0
    return ST_ACCEPTED


@njit(cache=True, nogil=True, fastmath=_FAST)
def ic_match(search, init, init_quad, cfg, epi, out, out_quad, ws):
    """IC-GN2 iterations of the template prepared in ``ws`` by :func:`ic_template` (same ``cfg`` patch and
    interpolation) against one search image: W ← W ∘ W_Δ⁻¹ from ``init`` (a0 a1 a2 b0 b1 b2 rs rt) and
    ``init_quad`` (a3 a4 a5 b3 b4 b5). Fills ``out`` / ``out_quad``; returns the status code.

    Radiometry as the affine IC kernel: g = α f + β on the template side, N = D H0 D; reported back as
    rt = 1/α, rs = −β/α.
    """
    fail_out(out, out_quad, ST_NOT_CONVERGED)  # every field defined before any early exit
    hx = int(cfg[CFG_HALF_X])
    hy = int(cfg[CFG_HALF_Y])
    if hx < 1 or hy < 1 or ws.shape[0] < _core_size(hx, hy):
        out[OUT_STATUS] = ST_INVALID
        return ST_INVALID
    fr, Jm, gv, lv, H0, N, L, vec, Mm, Mi, wp, sc = _ic_views(ws, hx, hy)
    mode = int(cfg[CFG_INTERP])
    max_iter = int(cfg[CFG_MAX_ITER])
    det_tol = cfg[CFG_DET_TOL]
    rs = init[6]
    rt = init[7]
    ok = sc[2] == 1.0
    for k in range(8):
        ok = ok and np.isfinite(init[k])
    for k in range(N_QUAD_OUT):
        ok = ok and np.isfinite(init_quad[k])
    if not ok or rt == 0.0:
        out[OUT_STATUS] = ST_INVALID
        return ST_INVALID
    lo, hi = interp_margin(mode)
    m = N_PARAMS
    nx = 2 * hx + 1
    ny = 2 * hy + 1
    n = nx * ny
    b = vec[0]
    dx = vec[1]
    use = vec[2]
    active = vec[3]
    acc = vec[4]
    e = vec[5]
    y_tmp = vec[6]
    wp[0] = init[0]
    wp[1] = init[1]
    wp[2] = init[2]
    wp[6] = init[3]
    wp[7] = init[4]
    wp[8] = init[5]
    wp[3] = init_quad[0]
    wp[4] = init_quad[1]
    wp[5] = init_quad[2]
    wp[9] = init_quad[3]
    wp[10] = init_quad[4]
    wp[11] = init_quad[5]
    u_start = wp[0]
    v_start = wp[6]
    F = Jm[6]
    sf = sc[0]
    sff = sc[1]
    u_af = 1.0 if cfg[CFG_USE_AFFINE] != 0.0 else 0.0
    use[0] = use[1] = 1.0 if cfg[CFG_USE_SHIFT] != 0.0 else 0.0
    for r in range(2, 6):
        use[r] = u_af
    use[6] = 1.0 if cfg[CFG_USE_RAD_SCALE] != 0.0 else 0.0
    use[7] = 1.0 if cfg[CFG_USE_RAD_SHIFT] != 0.0 else 0.0
    for r in range(8, m):
        use[r] = u_af
    alpha = 1.0 / rt
    beta = -rs / rt
    epi_w = cfg[CFG_EPI_WEIGHT] * n
    use_epi = epi_w > 0.0
    nu_e = -epi[3]
    nv_e = epi[2]
    for r in range(m):
        dx[r] = 0.0
        b[r] = 0.0
        active[r] = 0.0
    h, w = search.shape
    umax = w - 1.0 - hi
    vmax = h - 1.0 - hi
    hs = float(max(hx, hy))
    status = ST_NOT_CONVERGED
    ltl = 0.0
    n_used = 0
    it = 0
    big_shift = 3.0 * cfg[CFG_MAX_SHIFT_XY] + 2.0
    fixed_hessian = not use_epi
    du_prev = 0.0
    dv_prev = 0.0
    if fixed_hessian:
        for r in range(m):
            active[r] = use[r]
        n_used = _solve_adaptive_m(H0, b, active, det_tol, L, dx, m)
        if n_used < 0:
            status = ST_SINGULAR
            max_iter = 0
    while it < max_iter:
        it += 1
        a0, a1, a2, a3, a4, a5 = wp[0], wp[1], wp[2], wp[3], wp[4], wp[5]
        b0, b1, b2, b3, b4, b5 = wp[6], wp[7], wp[8], wp[9], wp[10], wp[11]
        inside = True
        p = 0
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
                    inside = False
                    break
                if mode == INTERP_BILINEAR:
                    j0 = int(u)
                    i0 = int(v)
                    if j0 >= w - 1:
                        j0 = w - 2
                    if i0 >= h - 1:
                        i0 = h - 2
                    fx = u - j0
                    fy = v - i0
                    g00 = search[i0, j0]
                    g01 = search[i0, j0 + 1]
                    g10 = search[i0 + 1, j0]
                    g11 = search[i0 + 1, j0 + 1]
                    r0 = g00 + fx * (g01 - g00)
                    r1 = g10 + fx * (g11 - g10)
                    gval = r0 + fy * (r1 - r0)
                else:
                    gval = sample(search, u, v, mode)
                gv[p] = gval
                lv[p] = gval - alpha * F[p] - beta
                p += 1
            if not inside:
                break
        if not inside:
            status = ST_LEFT_IMAGE
            break
        # b = Jᵀ l in two fused passes over the pixels (row 7 of J is 1)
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
        for r in range(m):
            sr = alpha if (r < 6 or r >= 8) else 1.0
            b[r] = sr * acc[r]
            if not fixed_hessian:
                active[r] = use[r]
                for c in range(m):
                    sc = alpha if (c < 6 or c >= 8) else 1.0
                    N[r, c] = sr * sc * H0[r, c]
        if use_epi:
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
        if fixed_hessian:
            _substitute_m(L, active, acc, e, m)
            for r in range(m):
                dx[r] = e[r] if (r == 6 or r == 7) else e[r] / alpha
        else:
            n_used = _solve_adaptive_m(N, b, active, det_tol, L, dx, m)
            if n_used < 0:
                status = ST_SINGULAR
                break
        # halve a step that reverses the previous shift step (2-cycles; see _quadratic_forward)
        if dx[0] * du_prev + dx[1] * dv_prev < 0.0:
            for r in range(m):
                dx[r] *= 0.5
        du_prev = dx[0]
        dv_prev = dx[1]
        if not _compose_inverse(wp, dx, Mm, Mi):
            status = ST_DIVERGED
            break
        du = wp[0] - a0
        dv = wp[6] - b0
        da = max(abs(wp[1] - a1), abs(wp[2] - a2), abs(wp[7] - b1), abs(wp[8] - b2))
        da = max(da, hs * max(abs(wp[3] - a3), abs(wp[4] - a4), abs(wp[5] - a5)))
        da = max(da, hs * max(abs(wp[9] - b3), abs(wp[10] - b4), abs(wp[11] - b5)))
        alpha += dx[6]
        beta += dx[7]
        if not (alpha > 1e-3):
            status = ST_DIVERGED
            break
        det = wp[1] * wp[8] - wp[2] * wp[7]
        if not (det > 0.0625 and det < 16.0 and np.isfinite(wp[0]) and np.isfinite(wp[6])):
            status = ST_DIVERGED
            break
        if abs(wp[0] - u_start) > big_shift or abs(wp[6] - v_start) > big_shift:
            status = ST_SHIFT
            break
        if abs(du) < cfg[CFG_CONV_SHIFT] and abs(dv) < cfg[CFG_CONV_SHIFT] and da < cfg[CFG_CONV_AFFINE]:
            status = ST_ACCEPTED
            break
    rt = 1.0 / alpha
    rs = -beta / alpha
    a0, a1, a2, b0, b1, b2 = wp[0], wp[1], wp[2], wp[6], wp[7], wp[8]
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
    out_quad[0] = wp[3]
    out_quad[1] = wp[4]
    out_quad[2] = wp[5]
    out_quad[3] = wp[9]
    out_quad[4] = wp[10]
    out_quad[5] = wp[11]
    if use_epi:
        out[OUT_EPI_DIST] = nu_e * (a0 - epi[0]) + nv_e * (b0 - epi[1])
    if status == ST_ACCEPTED or status == ST_NOT_CONVERGED or status == ST_SHIFT:
        out[OUT_N_PARAMS] = n_used
        vtv = ltl
        for r in range(m):
            vtv -= dx[r] * b[r]
        redundancy = n + (1 if use_epi else 0) - n_used
        if vtv < 0.0:
            vtv = 0.0
        s0 = np.sqrt(vtv / redundancy) if redundancy > 0 else 0.0
        q00, q01, q11 = _shift_cofactors_m(L, active, e, y_tmp, m)
        if fixed_hessian:
            q00 /= alpha * alpha
            q01 /= alpha * alpha
            q11 /= alpha * alpha
        cuu = a1 * a1 * q00 + 2.0 * a1 * a2 * q01 + a2 * a2 * q11
        cvv = b1 * b1 * q00 + 2.0 * b1 * b2 * q01 + b2 * b2 * q11
        out[OUT_SIGMA0] = s0 / alpha
        out[OUT_SIGMA_U] = s0 * np.sqrt(max(cuu, 0.0))
        out[OUT_SIGMA_V] = s0 * np.sqrt(max(cvv, 0.0))
        sg = 0.0
        sgg = 0.0
        sfg = 0.0
        for q in range(n):
            sg += gv[q]
            sgg += gv[q] * gv[q]
            sfg += F[q] * gv[q]
        status = K.quality_status(out, cfg, status, use_epi, u_start, v_start, n, sf, sff, sg, sgg, sfg)
    out[OUT_STATUS] = status
    return status


@njit(cache=True, nogil=True)
def _quadratic_ic(template, search, tu, tv, init, cfg, epi, out, out_quad, ws):
    """Inverse compositional quadratic LSM (IC-GN2; Gao et al. 2015): :func:`ic_template` then
    :func:`ic_match` from zero quadratic terms."""
    ok = np.isfinite(tu) and np.isfinite(tv)
    for k in range(8):
        ok = ok and np.isfinite(init[k])
    hx = int(cfg[CFG_HALF_X])
    hy = int(cfg[CFG_HALF_Y])
    st = ST_INVALID
    if ok and init[7] != 0.0:
        st = ic_template(template, tu, tv, cfg, ws)
    if st != ST_ACCEPTED:
        fail_out(out, out_quad, st)
        return st
    sc = _ic_views(ws, hx, hy)[11]
    return ic_match(search, init, sc[8:14], cfg, epi, out, out_quad, ws)


@njit(cache=True, nogil=True)
def lsm_point_quadratic_ws(template, search, tu, tv, init, cfg, epi, out, ws):
    """Quadratic-warp LSM with the signature of ``lsm_kernels.lsm_point_ws`` (a3…b5 kept in ``ws``).

    ``ws`` float64 of length >= workspace_size_quadratic(hx, hy); its last 6 used entries hold
    a3 a4 a5 b3 b4 b5 after the call (at ``ws[_core_size(hx, hy):][:6]``).
    """
    hx = max(1, int(cfg[CFG_HALF_X]))
    hy = max(1, int(cfg[CFG_HALF_Y]))
    core = _core_size(hx, hy)
    if ws.shape[0] < core + N_QUAD_OUT:
        for k in range(N_OUT):
            out[k] = np.nan
        out[OUT_STATUS] = ST_INVALID
        return ST_INVALID
    return lsm_point_quadratic_ws2(
        template, search, tu, tv, init, cfg, epi, out, ws[core : core + N_QUAD_OUT], ws[:core]
    )


@njit(cache=True, nogil=True)
def lsm_point_order_ws(template, search, tu, tv, init, cfg, epi, out, ws):
    """Dispatch on ``cfg[CFG_WARP_ORDER]``: < 1.5 → ``lsm_kernels.lsm_point_ws`` (affine), 2 → quadratic.

    ``ws`` of length >= workspace_size_quadratic(hx, hy) serves both. Other orders → INVALID_INPUT.
    """
    order = cfg[CFG_WARP_ORDER]
    if order < 1.5:
        return K.lsm_point_ws(template, search, tu, tv, init, cfg, epi, out, ws)
    if order == 2.0:
        return lsm_point_quadratic_ws(template, search, tu, tv, init, cfg, epi, out, ws)
    for k in range(N_OUT):
        out[k] = np.nan
    out[OUT_STATUS] = ST_INVALID
    return ST_INVALID


# ---- compile-time choice of the kernel (only the one in use is compiled) ---------------------------
#: kernel kinds for :func:`lsm_template` / :func:`lsm_match` (compile-time constants: the others are not compiled)
KIND_AFFINE = 1  # lsm_kernels.lsm_point_ws (IC-GN or forward by cfg), quadratic terms 0
KIND_QUADRATIC_IC = 2  # ic_template + ic_match (template side shared by all search images)
KIND_QUADRATIC_FORWARD = 3  # _quadratic_forward


def kernel_kind(warp: str = "quadratic", formulation: str = "inverse_compositional") -> int:
    """The kernel kind of a shape function ("affine" / "quadratic") and an LSM formulation."""
    if warp == "affine":
        return KIND_AFFINE
    if warp != "quadratic":
        raise ValueError(f"warp = {warp!r}: use 'affine' or 'quadratic'")
    return KIND_QUADRATIC_FORWARD if formulation == "forward" else KIND_QUADRATIC_IC


def lsm_template(kind, template, tu, tv, cfg, ws):
    """Template side of a point for kernel ``kind`` (a compile-time constant): the IC-GN2 Hessian into ``ws``
    (:func:`ic_template`); nothing for the other kinds. Returns 0 or a status code."""
    raise NotImplementedError("numba only")


def lsm_match(kind, template, search, tu, tv, init, init_quad, cfg, epi, out, out_quad, ws):
    """LSM of (tu, tv) [px] against ``search`` by kernel ``kind`` (a compile-time constant), after
    :func:`lsm_template` with the same ``ws`` and patch size. Returns the status code."""
    raise NotImplementedError("numba only")


def _kind_of(kind):
    if not isinstance(kind, types.IntegerLiteral):
        raise errors.TypingError("the kernel kind must be a compile-time constant (e.g. KIND_QUADRATIC_IC)")
    return kind.literal_value


@overload(lsm_template, jit_options=dict(cache=True, nogil=True), inline="always")
def _ol_lsm_template(kind, template, tu, tv, cfg, ws):
    if _kind_of(kind) == KIND_QUADRATIC_IC:
        return lambda kind, template, tu, tv, cfg, ws: ic_template(template, tu, tv, cfg, ws)
    return lambda kind, template, tu, tv, cfg, ws: ST_ACCEPTED


@overload(lsm_match, jit_options=dict(cache=True, nogil=True), inline="always")
def _ol_lsm_match(kind, template, search, tu, tv, init, init_quad, cfg, epi, out, out_quad, ws):
    k = _kind_of(kind)
    if k == KIND_QUADRATIC_IC:

        def impl(kind, template, search, tu, tv, init, init_quad, cfg, epi, out, out_quad, ws):
            return ic_match(search, init, init_quad, cfg, epi, out, out_quad, ws)
    elif k == KIND_QUADRATIC_FORWARD:

        def impl(kind, template, search, tu, tv, init, init_quad, cfg, epi, out, out_quad, ws):
            return _quadratic_forward(template, search, tu, tv, init, init_quad, cfg, epi, out, out_quad, ws)
    elif k == KIND_AFFINE:

        def impl(kind, template, search, tu, tv, init, init_quad, cfg, epi, out, out_quad, ws):
            for q in range(N_QUAD_OUT):
                out_quad[q] = 0.0
            return K.lsm_point_ws(template, search, tu, tv, init, cfg, epi, out, ws)
    else:
        raise errors.TypingError(f"unknown kernel kind {k}")
    return impl


@njit(cache=True, nogil=True, inline="always")
def _match_serial(kind, template, search, tpts, init, init_quad, cfg, epi, out, out_quad):
    n = tpts.shape[0]
    ws = np.empty(workspace_size_quadratic(max(1, int(cfg[CFG_HALF_X])), max(1, int(cfg[CFG_HALF_Y]))))
    for k in range(n):
        st = lsm_template(kind, template, tpts[k, 0], tpts[k, 1], cfg, ws)
        if st != ST_ACCEPTED:
            fail_out(out[k], out_quad[k], st)
            continue
        lsm_match(
            kind, template, search, tpts[k, 0], tpts[k, 1], init[k], init_quad[k], cfg, epi[k], out[k], out_quad[k], ws
        )


@njit(cache=True, nogil=True)
def _serial_quadratic_ic(template, search, tpts, init, init_quad, cfg, epi, out, out_quad):
    _match_serial(literally(KIND_QUADRATIC_IC), template, search, tpts, init, init_quad, cfg, epi, out, out_quad)


@njit(cache=True, nogil=True)
def _serial_quadratic_forward(template, search, tpts, init, init_quad, cfg, epi, out, out_quad):
    _match_serial(literally(KIND_QUADRATIC_FORWARD), template, search, tpts, init, init_quad, cfg, epi, out, out_quad)


@njit(cache=True, nogil=True)
def _serial_affine(template, search, tpts, init, init_quad, cfg, epi, out, out_quad):
    _match_serial(literally(KIND_AFFINE), template, search, tpts, init, init_quad, cfg, epi, out, out_quad)


#: kernel kind → serial matcher (template, search, tpts, init, init_quad, cfg, epi, out, out_quad): one point
#: after the other (few points, e.g. seeds: compiles no parallel code and shares the kernel with the growing)
MATCH_SERIAL = {
    KIND_QUADRATIC_IC: _serial_quadratic_ic,
    KIND_QUADRATIC_FORWARD: _serial_quadratic_forward,
    KIND_AFFINE: _serial_affine,
}


def match_points_serial(
    template_image,
    search_image,
    template_points,
    approx_points,
    *,
    params: LSMParams | None = None,
    interpolation: str = "bilinear",
    epipolar=None,
    warp: str = "quadratic",
    init_quadratic=None,
):
    """LSM of a few points (seeds) with the dense matcher's kernel; returns (LSMResult, (n, 6) a3 a4 a5 b3 b4 b5).

    Arguments as :func:`match_points_quadratic`; ``warp`` "affine" or "quadratic"; init_quadratic (n, 6) or None (0).
    """
    params = params or LSMParams()
    cfg = params.config(interpolation)
    cfg[CFG_WARP_ORDER] = WARP_QUADRATIC if warp == "quadratic" else WARP_AFFINE
    kind = kernel_kind(warp, params.formulation)
    tmpl = prepare_image(template_image, interpolation, "template_image")
    srch = prepare_image(search_image, interpolation, "search_image")
    tp, init, epi, use_epi = prepare_starts(template_points, approx_points, None, None, epipolar)
    if not use_epi:
        cfg[K.CFG_EPI_WEIGHT] = 0.0
    n = len(tp)
    iq = (
        np.zeros((n, N_QUAD_OUT))
        if init_quadratic is None
        else np.ascontiguousarray(init_quadratic, dtype=np.float64).reshape(n, N_QUAD_OUT)
    )
    out = np.empty((n, N_OUT))
    quad = np.empty((n, N_QUAD_OUT))
    if n:
        MATCH_SERIAL[kind](tmpl, srch, tp, init, iq, cfg, epi, out, quad)
    return LSMResult.from_kernel(out), quad


@njit(cache=True, nogil=True, parallel=True)
def lsm_many_quadratic(template, search, tpts, init, cfg, epi, out, out_quad):
    """:func:`lsm_point_quadratic_ws2` for every row (tpts (n, 2), init (n, 8), epi (n, 4),
    out (n, N_OUT), out_quad (n, 6)); chunks of 64 points, one workspace per chunk."""
    n = tpts.shape[0]
    size = workspace_size_quadratic(max(1, int(cfg[CFG_HALF_X])), max(1, int(cfg[CFG_HALF_Y])))
    chunk = 64
    n_chunks = (n + chunk - 1) // chunk
    for c in prange(n_chunks):
        ws = np.empty(size)
        for k in range(c * chunk, min(n, (c + 1) * chunk)):
            lsm_point_quadratic_ws2(
                template, search, tpts[k, 0], tpts[k, 1], init[k], cfg, epi[k], out[k], out_quad[k], ws
            )


# ---- Python entry point ----------------------------------------------------------------------
def quadratic_config(params: LSMParams | None = None, interpolation: str = "bilinear") -> np.ndarray:
    """``params.config(interpolation)`` with ``cfg[CFG_WARP_ORDER] = 2`` (for the dispatcher / grower)."""
    cfg = (params or LSMParams()).config(interpolation)
    assert cfg.shape[0] == N_CFG
    cfg[CFG_WARP_ORDER] = WARP_QUADRATIC
    return cfg


def match_points_quadratic(
    template_image,
    search_image,
    template_points,
    approx_points,
    *,
    params: LSMParams | None = None,
    interpolation: str = "bilinear",
    epipolar=None,
    init_affine=None,
    init_radiometric=None,
    return_quadratic: bool = False,
):
    """Second-order LSM of every template point (12 + 2 parameters; Lu & Cary 2000).

    Arguments as :func:`dapuzzo_nb.matching.match_points` (``params.formulation``: "inverse_compositional"
    (default, IC-GN2) or "forward" (Gruen)). Returns an :class:`LSMResult` (``affine`` holds a0 a1 a2 b0 b1
    b2 at the patch centre); with ``return_quadratic=True`` also (n, 6) a3 a4 a5 b3 b4 b5 [px⁻¹].
    """
    cfg = quadratic_config(params, interpolation)
    tmpl = prepare_image(template_image, interpolation, "template_image")
    srch = prepare_image(search_image, interpolation, "search_image")
    tp, init, epi, use_epi = prepare_starts(template_points, approx_points, init_affine, init_radiometric, epipolar)
    if not use_epi:
        cfg[K.CFG_EPI_WEIGHT] = 0.0
    n = len(tp)
    out = np.empty((n, N_OUT))
    quad = np.empty((n, N_QUAD_OUT))
    if n:
        order = row_band_order(tp)
        out_s = np.empty((n, N_OUT))
        quad_s = np.empty((n, N_QUAD_OUT))
        lsm_many_quadratic(
            tmpl,
            srch,
            np.ascontiguousarray(tp[order]),
            np.ascontiguousarray(init[order]),
            cfg,
            np.ascontiguousarray(epi[order]),
            out_s,
            quad_s,
        )
        out[order] = out_s
        quad[order] = quad_s
    res = LSMResult.from_kernel(out)
    return (res, quad) if return_quadratic else res


__all__ = [
    "CFG_WARP_ORDER",
    "WARP_AFFINE",
    "WARP_QUADRATIC",
    "lsm_point_quadratic_ws",
    "lsm_point_quadratic_ws2",
    "lsm_point_order_ws",
    "lsm_many_quadratic",
    "workspace_size_quadratic",
    "quadratic_config",
    "match_points_quadratic",
    "match_points_serial",
    "fail_out",
    "MATCH_SERIAL",
    "kernel_kind",
    "lsm_template",
    "lsm_match",
    "ic_template",
    "ic_match",
    "KIND_AFFINE",
    "KIND_QUADRATIC_IC",
    "KIND_QUADRATIC_FORWARD",
]
