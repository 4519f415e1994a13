"""The forward (Gruen) formulation of the LSM skeleton: search-image gradients of the resampled patch (A⁻ᵀ-corrected
for the warp), an additive update — the classical formulation of the thesis (4.1; Gruen 1985), for the affine and
the second-order shape function. :mod:`dapuzzo_nb.matching.lsm_kernels` dispatches to these kernels
(``KIND_*_FORWARD``); the inverse compositional ones are there.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dapuzzo_nb import status as S
from dapuzzo_nb.matching import lsm_core as C
from dapuzzo_nb.matching import lsm_shape as W
from dapuzzo_nb.matching.lsm_core import (
    _FAST,
    OUT_EPI_DIST,
    OUT_EXCLUDED,
    OUT_N_PARAMS,
    OUT_SIGMA0,
    OUT_SIGMA_U,
    OUT_SIGMA_V,
    OUT_STATUS,
)


# ---- forward (Gruen) match -------------------------------------------------------------------------
@njit(cache=True, nogil=True, fastmath=_FAST)
def _frame_rows(quad, search, wp, rt, rs, Ft, gw, Jm, lv, hx, hy, mode):
    """Forward formulation: resample the search patch with a one-pixel frame into gw, then per pixel the
    Jacobian rows (search-image gradients through the warp's inverse Jacobian) into Jm and the residuals
    l = f − rs − rt g into lv. Returns (status, Σl², Σg, Σg², Σfg): LEFT_IMAGE, DIVERGED (degenerate warp)."""
    a0, a1, a2, a3, a4, a5 = wp[0], wp[1], wp[2], wp[3], wp[4], wp[5]
    b0, b1, b2, b3, b4, b5 = wp[6], wp[7], wp[8], wp[9], wp[10], wp[11]
    lo, hi = C.interp_margin(mode)
    h, w = search.shape
    umax = w - 1.0 - hi
    vmax = h - 1.0 - hi
    nx = 2 * hx + 1
    ny = 2 * hy + 1
    if not quad and not C.patch_inside(search, a0, a1, a2, b0, b1, b2, hx + 1, hy + 1, lo, hi):
        return S.LEFT_IMAGE, 0.0, 0.0, 0.0, 0.0
    for i in range(ny + 2):
        y = float(i - hy - 1)
        for j in range(nx + 2):
            x = float(j - hx - 1)
            u = a0 + a1 * x + a2 * y
            v = b0 + b1 * x + b2 * y
            if quad:
                u += (a3 * x + a4 * y) * x + a5 * y * y
                v += (b3 * x + b4 * y) * x + b5 * y * y
                if not (u >= lo and u <= umax and v >= lo and v <= vmax):
                    return S.LEFT_IMAGE, 0.0, 0.0, 0.0, 0.0
            gw[i, j] = C.sample(search, u, v, mode)
    ltl = 0.0
    sg = 0.0
    sgg = 0.0
    sfg = 0.0
    p = 0
    for i in range(ny):
        y = float(i - hy)
        for j in range(nx):
            x = float(j - hx)
            g = gw[i + 1, j + 1]
            gxx = 0.5 * (gw[i + 1, j + 2] - gw[i + 1, j])
            gyy = 0.5 * (gw[i + 2, j + 1] - gw[i, j + 1])
            # local Jacobian d(u, v)/d(x, y) of the warp; d/du = J⁻ᵀ d/dx
            j11 = a1 + (2.0 * a3 * x + a4 * y if quad else 0.0)
            j12 = a2 + (a4 * x + 2.0 * a5 * y if quad else 0.0)
            j21 = b1 + (2.0 * b3 * x + b4 * y if quad else 0.0)
            j22 = b2 + (b4 * x + 2.0 * b5 * y if quad else 0.0)
            det = j11 * j22 - j12 * j21
            if not (det > 0.0625 and det < 16.0):
                return S.DIVERGED, 0.0, 0.0, 0.0, 0.0
            s = rt / det
            gdu = s * (j22 * gxx - j21 * gyy)
            gdv = s * (j11 * gyy - j12 * gxx)
            fp = Ft[p]
            l = fp - rs - rt * g
            Jm[0, p] = gdu
            Jm[1, p] = gdv
            Jm[2, p] = gdu * x
            Jm[3, p] = gdu * y
            Jm[4, p] = gdv * x
            Jm[5, p] = gdv * y
            Jm[6, p] = g
            Jm[7, p] = 1.0
            if quad:
                Jm[8, p] = gdu * x * x
                Jm[9, p] = gdu * x * y
                Jm[10, p] = gdu * y * y
                Jm[11, p] = gdv * x * x
                Jm[12, p] = gdv * x * y
                Jm[13, p] = gdv * y * y
            lv[p] = l
            ltl += l * l
            sg += g
            sgg += g * g
            sfg += fp * g
            p += 1
    return S.OK, ltl, sg, sgg, sfg


@njit(cache=True, nogil=True, fastmath=_FAST)
def forward_match(quad, search, init, cfg, epi, out, ws):
    C.fail_out(out, S.NOT_CONVERGED)
    hx = cfg.half_x
    hy = cfg.half_y
    if hx < 1 or hy < 1 or ws.shape[0] < C.workspace_size(hx, hy):
        out[OUT_STATUS] = S.INVALID_INPUT
        return S.INVALID_INPUT
    fr, gw, Jm, gv, lv, Ft, H0, N, L, vec, Mm, Mi, wp, wp_prev, sc, tmp = C.workspace_views(ws, hx, hy)
    if not (sc[2] == 1.0 and C.init_ok(0.0, 0.0, init)):
        out[OUT_STATUS] = S.INVALID_INPUT
        return S.INVALID_INPUT
    m = W.n_params(quad)
    mode = cfg.interp
    max_iter = cfg.max_iter
    n = (2 * hx + 1) * (2 * hy + 1)
    b, dx, use, active, e, y_tmp, qd, dev = vec[0], vec[1], vec[2], vec[3], vec[5], vec[6], vec[7], vec[8]
    C.warp_from_init(init, wp)
    rs = init[6]
    rt = init[7]
    u_start = wp[0]
    v_start = wp[6]
    sf = sc[0]
    sff = sc[1]
    C.used_parameters(cfg, use, m)
    epi_w = cfg.epi_weight * n
    use_epi = epi_w > 0.0
    nu_e = -epi[3]
    nv_e = epi[2]
    for r in range(m):
        dx[r] = 0.0
        b[r] = 0.0
        active[r] = 0.0
    hs = float(max(hx, hy))
    status = S.NOT_CONVERGED
    ltl = 0.0
    xtb = 0.0
    sg = 0.0
    sgg = 0.0
    sfg = 0.0
    n_used = 0
    it = 0
    big_shift = 3.0 * cfg.max_shift_xy + 2.0
    du_prev = 0.0
    dv_prev = 0.0
    adapt = cfg.adaptive_t > 0.0
    stage = 0
    excluded = 0
    conv_s = cfg.conv_shift * (25.0 if adapt else 1.0)
    conv_a = cfg.conv_affine * (25.0 if adapt else 1.0)
    fine = False  # the last step met the final thresholds too
    while True:
        while it < max_iter:
            it += 1
            st, ltl, sg, sgg, sfg = _frame_rows(quad, search, wp, rt, rs, Ft, gw, Jm, lv, hx, hy, mode)
            if st != S.OK:
                status = st
                break
            for r in range(m):
                active[r] = use[r]
                jr = Jm[r]
                s = 0.0
                for q in range(n):
                    s += jr[q] * lv[q]
                b[r] = s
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
                    s = 0.0
                    for q in range(n):
                        s += jr[q] * jc[q]
                    N[r, c] = s
                    N[c, r] = s
            if use_epi:
                d = nu_e * (wp[0] - epi[0]) + nv_e * (wp[6] - epi[1])
                ltl += C.epi_rows(N, b, epi_w, -nu_e, -nv_e, d)
            n_used = C.solve_adaptive(N, b, active, cfg.det_tol, L, dx, m)
            if n_used < 0:
                status = S.SINGULAR
                break
            xtb = 0.0
            for r in range(m):
                xtb += dx[r] * b[r]
            C.halve_reversal(dx, du_prev, dv_prev, m)
            du_prev = dx[0]
            dv_prev = dx[1]
            da = max(abs(dx[2]), abs(dx[3]), abs(dx[4]), abs(dx[5]))
            wp[0] += dx[0]
            wp[6] += dx[1]
            wp[1] += dx[2]
            wp[2] += dx[3]
            wp[7] += dx[4]
            wp[8] += dx[5]
            rt += dx[6]
            rs += dx[7]
            for q in range(m - 8):
                da = max(da, hs * abs(dx[8 + q]))
                if q < 3:
                    wp[3 + q] += dx[8 + q]
                else:
                    wp[6 + q] += dx[8 + q]
            if not (rt > 1e-3):
                status = S.DIVERGED
                break
            det = wp[1] * wp[8] - wp[2] * wp[7]
            if not (det > 0.0625 and det < 16.0 and np.isfinite(wp[0]) and np.isfinite(wp[6])):
                status = S.DIVERGED
                break
            if abs(wp[0] - u_start) > big_shift or abs(wp[6] - v_start) > big_shift:
                status = S.SHIFT_EXCEEDED
                break
            if abs(dx[0]) < conv_s and abs(dx[1]) < conv_s and da < conv_a:
                status = S.OK
                fine = abs(dx[0]) < cfg.conv_shift and abs(dx[1]) < cfg.conv_shift and da < cfg.conv_affine
                break
        if stage == 0 and adapt and status == S.OK:
            stage = 1
            conv_s = cfg.conv_shift
            conv_a = cfg.conv_affine
            s0 = C.sigma0_estimate(ltl, xtb, n + (1 if use_epi else 0), n_used)
            C.cofactor_diagonal(L, active, e, y_tmp, qd, m)
            dev[0] = dev[1] = 0.0
            dev[2], dev[3], dev[4], dev[5] = wp[1] - init[1], wp[2] - init[2], wp[7] - init[4], wp[8] - init[5]
            dev[6] = rt - init[7]
            dev[7] = rs - init[6]
            for q in range(3):
                dev[8 + q] = wp[3 + q] - init[8 + q]
                dev[11 + q] = wp[9 + q] - init[11 + q]
            excluded = C.select_parameters(dev, qd, s0, active, use, cfg.adaptive_t, m)
            if excluded != 0:
                _forward_reset(wp, init, excluded)
                if excluded & (1 << 6):
                    rt = init[7]
                if excluded & (1 << 7):
                    rs = init[6]
                status = S.NOT_CONVERGED
                max_iter = it + cfg.max_iter  # a fresh budget for the second stage
                du_prev = 0.0
                dv_prev = 0.0
                continue
            if not fine:
                # every parameter kept, converged to the first stage's thresholds only: go on to the final ones
                status = S.NOT_CONVERGED
                max_iter = it + cfg.max_iter
                continue
        break
    C.write_warp(out, wp, rs, rt, u_start, v_start, it)
    out[OUT_EXCLUDED] = excluded
    if use_epi:
        out[OUT_EPI_DIST] = nu_e * (wp[0] - epi[0]) + nv_e * (wp[6] - epi[1])
    if status == S.OK or status == S.NOT_CONVERGED or status == S.SHIFT_EXCEEDED:
        out[OUT_N_PARAMS] = n_used
        s0 = C.sigma0_estimate(ltl, xtb, n + (1 if use_epi else 0), n_used)
        q00, q01, q11 = C.shift_cofactors(L, e, y_tmp, m)
        out[OUT_SIGMA0] = s0
        out[OUT_SIGMA_U] = s0 * np.sqrt(max(q00, 0.0))
        out[OUT_SIGMA_V] = s0 * np.sqrt(max(q11, 0.0))
        status = C.quality_status(out, cfg, status, use_epi, u_start, v_start, n, sf, sff, sg, sgg, sfg)
    out[OUT_STATUS] = status
    return status


@njit(cache=True, nogil=True, fastmath=_FAST)
def _forward_reset(wp, init, mask):
    """The excluded parameters (bit mask, normal-equation order) back to their start values."""
    # (normal-equation index, warp index, init index)
    for r, k, s in (
        (2, 1, 1),
        (3, 2, 2),
        (4, 7, 4),
        (5, 8, 5),
        (8, 3, 8),
        (9, 4, 9),
        (10, 5, 10),
        (11, 9, 11),
        (12, 10, 12),
        (13, 11, 13),
    ):
        if mask & (1 << r):
            wp[k] = init[s]


@njit(cache=True, nogil=True, fastmath=_FAST)
def forward_match_affine(search, init, cfg, epi, out, ws):
    return forward_match(False, search, init, cfg, epi, out, ws)


@njit(cache=True, nogil=True, fastmath=_FAST)
def forward_match_quadratic(search, init, cfg, epi, out, ws):
    return forward_match(True, search, init, cfg, epi, out, ws)
