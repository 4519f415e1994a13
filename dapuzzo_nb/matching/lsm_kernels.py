"""The least squares matching kernels: one skeleton, one kernel per warp order × formulation (docs/lsm.md).

Numba-callable interface (``kind`` a compile-time constant ``lsm_core.KIND_*``; only the kernel of that
kind is compiled)::

    status = lsm_template(kind, template, tu, tv, cfg, ws)       # template side of the point (tu, tv) [px]
    status = lsm_template_cached(kind, template, tu, tv, cfg, ws, cache, cached)  # the same, H0 cached
    status = lsm_match(kind, search, init, cfg, epi, out, ws)    # after lsm_template with the same ws

- ``template``, ``search``: 2-D float64 images indexed [v, u] (integers are pixel centres), in the
  representation of ``cfg.interp`` (raw grey values for bilinear / bicubic, B-spline coefficients for
  ``INTERP_BSPLINE3``; :func:`dapuzzo_nb.matching.lsm.prepare_image`).
- ``cfg``: :class:`~dapuzzo_nb.matching.lsm_core.LSMConfig`; ``ws``: float64 workspace of length
  ``lsm_core.workspace_size(hx, hy)``. The template side (patch, Jacobian rows and, for IC, the constant
  Hessian) stays in ``ws``, so one template point is matched in any number of search images.
- ``init`` float64[14]: the start a0 a1 a2 b0 b1 b2 rs rt a3 a4 a5 b3 b4 b5 (identity: a1 = b2 = rt = 1,
  others 0; a0, b0 the approximation; the second-order terms are ignored by the affine kernels).
- ``epi`` float64[4]: (u_e, v_e, du, dv) point on the local epipolar line and its unit direction in the
  search image [px], used when ``cfg.epi_weight > 0`` (one pseudo-observation of weight epi_weight · n).
- ``out`` float64[N_OUT] (``lsm_core.OUT_*``) is filled; the status code is also returned.

Every kernel is the same sequence (thesis 4.1; Gruen 1985): resample the search patch under the warp,
solve the normal equations with the suppression of non-determinable parameters, update, check divergence
and convergence; optionally a second stage (matched smoothing of the template for bilinear IC, and the
adaptive selection that excludes the parameters that are not significant, Gruen's adaptive LSM); then σ0,
the position's covariance and the quality control of table C.1.
"""

from __future__ import annotations

import numpy as np
from numba import errors, literally, njit, types
from numba.extending import overload

from dapuzzo_nb import status as S
from dapuzzo_nb.matching import lsm_core as C
from dapuzzo_nb.matching import lsm_shape as W
from dapuzzo_nb.matching.lsm_core import (
    _FAST,
    FORM_FORWARD,
    INTERP_BILINEAR,
    KIND_AFFINE_FORWARD,
    KIND_AFFINE_IC,
    KIND_QUADRATIC_FORWARD,
    KIND_QUADRATIC_IC,
    KINDS,
    N_OUT,
    OUT_EPI_DIST,
    OUT_EXCLUDED,
    OUT_N_PARAMS,
    OUT_SIGMA0,
    OUT_SIGMA_U,
    OUT_SIGMA_V,
    OUT_STATUS,
)
from dapuzzo_nb.matching.lsm_forward import forward_match


# ---- template side -------------------------------------------------------------------------------
@njit(cache=True, nogil=True, fastmath=_FAST)
def template_side(quad, ic, template, tu, tv, cfg, ws, cache, cached):
    """Template patch (with frame), Jacobian rows and, for IC, the constant Hessian H0 into ``ws``.

    ``cache`` (float64, m² + 2 for the order's m parameters; shorter: not used): H0 of this template patch row by
    row, then its Σf and Σf². With ``cached`` True, H0 is taken from it when its Σf and Σf² are those of the patch
    now (else computed); a computed H0 is written to it. A template that stays the same over many matches (the
    tracker's reference patches) then computes H0 once."""
    hx = cfg.half_x
    hy = cfg.half_y
    if hx < 1 or hy < 1 or ws.shape[0] < C.workspace_size(hx, hy):
        return S.INVALID_INPUT
    fr, gw, Jm, gv, lv, F2, H0, N, L, vec, Mm, Mi, wp, wp_prev, sc, tmp = C.workspace_views(ws, hx, hy)
    sc[2] = 0.0
    st = C.fill_template_patch(template, tu, tv, hx, hy, cfg.interp, fr)
    if st != S.OK:
        return st
    m = W.n_params(quad)
    n = (2 * hx + 1) * (2 * hy + 1)
    sf, sff = W.template_rows(quad, fr, Jm, hx, hy)
    if ic:
        m2 = m * m
        use_cache = cache.shape[0] >= m2 + 2
        if use_cache and cached and cache[m2] == sf and cache[m2 + 1] == sff:
            for r in range(m):
                for c in range(m):
                    H0[r, c] = cache[r * m + c]
        else:
            C.gram(Jm, H0, m, n)
            if use_cache:
                for r in range(m):
                    for c in range(m):
                        cache[r * m + c] = H0[r, c]
                cache[m2] = sf
                cache[m2 + 1] = sff
    else:
        for q in range(n):
            F2[q] = Jm[6, q]  # the forward kernel overwrites Jm with search-image rows
    sc[0] = sf
    sc[1] = sff
    sc[2] = 1.0
    sc[3] = 1.0 if (tu == np.floor(tu) and tv == np.floor(tv)) else 0.0
    return S.OK


@njit(cache=True, nogil=True, fastmath=_FAST)
def _template(quad, ic, template, tu, tv, cfg, ws):
    """:func:`template_side` without a cache."""
    no = ws.shape[0] < 0  # False as a run-time value: a literal False would compile template_side a second time
    return template_side(quad, ic, template, tu, tv, cfg, ws, ws[:0], no)


@njit(cache=True, nogil=True, fastmath=_FAST)
def ic_template_affine(template, tu, tv, cfg, ws):
    return _template(False, True, template, tu, tv, cfg, ws)


@njit(cache=True, nogil=True, fastmath=_FAST)
def ic_template_quadratic(template, tu, tv, cfg, ws):
    return _template(True, True, template, tu, tv, cfg, ws)


@njit(cache=True, nogil=True, fastmath=_FAST)
def forward_template(template, tu, tv, cfg, ws):
    return _template(False, False, template, tu, tv, cfg, ws)


# ---- the adaptive parameter selection (both formulations) -----------------------------------------
@njit(cache=True, nogil=True, fastmath=_FAST)
def _ic_deviations(wp, init, alpha, beta, alpha0, beta0, dev):
    """Change of every parameter from its start, in the IC increment frame: A_s⁻¹ A − I for the affine part,
    A_s⁻¹ (q − q_s) for the second-order terms, α − α_s and β − β_s for the radiometry."""
    a1, a2, b1, b2 = init[1], init[2], init[4], init[5]
    det = a1 * b2 - a2 * b1
    i11, i12, i21, i22 = b2 / det, -a2 / det, -b1 / det, a1 / det
    dev[0] = dev[1] = 0.0
    dev[2] = i11 * wp[1] + i12 * wp[7] - 1.0
    dev[3] = i11 * wp[2] + i12 * wp[8]
    dev[4] = i21 * wp[1] + i22 * wp[7]
    dev[5] = i21 * wp[2] + i22 * wp[8] - 1.0
    dev[6] = alpha - alpha0
    dev[7] = beta - beta0
    for q in range(3):
        du = wp[3 + q] - init[8 + q]
        dv = wp[9 + q] - init[11 + q]
        dev[8 + q] = i11 * du + i12 * dv
        dev[11 + q] = i21 * du + i22 * dv


@njit(cache=True, nogil=True, fastmath=_FAST)
def _ic_reset(wp, init, mask):
    """Put the excluded parameters (bit mask) back to their start, as seen in the IC increment frame."""
    a1, a2, b1, b2 = init[1], init[2], init[4], init[5]
    det = a1 * b2 - a2 * b1
    i11, i12, i21, i22 = b2 / det, -a2 / det, -b1 / det, a1 / det
    # M = A_s⁻¹ A (template frame); reset the excluded entries to the identity, then A = A_s M
    m11 = i11 * wp[1] + i12 * wp[7]
    m12 = i11 * wp[2] + i12 * wp[8]
    m21 = i21 * wp[1] + i22 * wp[7]
    m22 = i21 * wp[2] + i22 * wp[8]
    if mask & (1 << 2):
        m11 = 1.0
    if mask & (1 << 3):
        m12 = 0.0
    if mask & (1 << 4):
        m21 = 0.0
    if mask & (1 << 5):
        m22 = 1.0
    wp[1] = a1 * m11 + a2 * m21
    wp[2] = a1 * m12 + a2 * m22
    wp[7] = b1 * m11 + b2 * m21
    wp[8] = b1 * m12 + b2 * m22
    for q in range(3):
        du = wp[3 + q] - init[8 + q]
        dv = wp[9 + q] - init[11 + q]
        tu = i11 * du + i12 * dv
        tv = i21 * du + i22 * dv
        if mask & (1 << (8 + q)):
            tu = 0.0
        if mask & (1 << (11 + q)):
            tv = 0.0
        wp[3 + q] = init[8 + q] + a1 * tu + a2 * tv
        wp[9 + q] = init[11 + q] + b1 * tu + b2 * tv


@njit(cache=True, nogil=True, fastmath=_FAST)
def _ic_second_stage(
    cfg,
    m,
    n,
    use_epi,
    fixed_hessian,
    smooth2,
    ltl,
    xtb,
    n_used,
    alpha,
    beta,
    alpha0,
    beta0,
    sf,
    sff,
    init,
    wp,
    fr,
    H0,
    L,
    vec,
    tmp,
    F2,
    hx,
    hy,
    select,
    s0_select,
):
    """A switch between IC stages after a convergence: with ``select`` the adaptive selection (the parameters
    that are not significant excluded, put back to their start, the fixed Hessian refactored), with ``smooth2``
    the matched smoothing of the template values (into F2). ``s0_select`` > 0: the σ̂0 the significance test
    uses (that of the residuals before the matched smoothing: the smoothed template values carry less noise
    than what drives the estimates). Returns (excluded mask, α, β, n_used, Σf, Σf²)."""
    b, dx, use, active, e, y_tmp, qd, dev = vec[0], vec[1], vec[2], vec[3], vec[5], vec[6], vec[7], vec[8]
    excluded = 0
    if select:
        s0 = s0_select if s0_select > 0.0 else C.sigma0_estimate(ltl, xtb, n + (1 if use_epi else 0), n_used)
        if cfg.interp == INTERP_BILINEAR:
            # bilinear resampling at the fractions (fx, fy) scales the search image's noise variance in the
            # residuals by ρ = ((1-fx)² + fx²)((1-fy)² + fy²), while both images' noise drives the estimates:
            # with equal noise in both, σ_estimate = σ̂0 √(2 / (1 + ρ))
            fx = wp[0] - np.floor(wp[0])
            fy = wp[6] - np.floor(wp[6])
            rho = ((1.0 - fx) ** 2 + fx * fx) * ((1.0 - fy) ** 2 + fy * fy)
            s0 *= np.sqrt(2.0 / (1.0 + rho))
        C.cofactor_diagonal(L, active, e, y_tmp, qd, m)
        if fixed_hessian:
            for r in range(m):
                if r != 6 and r != 7:
                    qd[r] /= alpha * alpha
        _ic_deviations(wp, init, alpha, beta, alpha0, beta0, dev)
        excluded = C.select_parameters(dev, qd, s0, active, use, cfg.adaptive_t, m)
        # a parameter that was not determinable at the selection stays out: it was not tested, and would come
        # back once a correlated one is excluded (the radiometric offset, once the scale of uncentred grey
        # values is gone)
        for r in range(2, m):
            if use[r] != 0.0 and active[r] == 0.0:
                use[r] = 0.0
                excluded |= 1 << r
        if excluded != 0:
            _ic_reset(wp, init, excluded)
            if excluded & (1 << 6):
                alpha = alpha0
            if excluded & (1 << 7):
                beta = beta0
            if fixed_hessian:
                for r in range(m):
                    active[r] = use[r]
                n_used = C.solve_adaptive(H0, b, active, cfg.det_tol, L, dx, m)
    if smooth2:
        # the residuals now compare the resampled search patch with an equally smoothed template; the Jacobian
        # and Hessian stay those of the template (second order in the smoothing)
        C.matched_smoothing(fr, hx, hy, wp, tmp, F2)
        sf = 0.0
        sff = 0.0
        for q in range(n):
            sf += F2[q]
            sff += F2[q] * F2[q]
    return excluded, alpha, beta, n_used, sf, sff


# ---- inverse compositional match -----------------------------------------------------------------
@njit(cache=True, nogil=True, fastmath=_FAST)
def _ic_match(quad, search, init, cfg, epi, out, ws):
    C.fail_out(out, S.NOT_CONVERGED)  # every field defined before any early exit
    hx = cfg.half_x
    hy = cfg.half_y
    if hx < 1 or hy < 1 or ws.shape[0] < C.workspace_size(hx, hy):
        out[OUT_STATUS] = S.INVALID_INPUT
        return S.INVALID_INPUT
    fr, gw, Jm, gv, lv, F2, H0, N, L, vec, Mm, Mi, wp, wp_prev, sc, tmp = C.workspace_views(ws, hx, hy)
    if not (sc[2] == 1.0 and C.init_ok(0.0, 0.0, init)):
        out[OUT_STATUS] = S.INVALID_INPUT
        return S.INVALID_INPUT
    m = W.n_params(quad)
    mode = cfg.interp
    max_iter = cfg.max_iter
    sx = C.resample_scratch(ws, hx, hy)
    n = (2 * hx + 1) * (2 * hy + 1)
    b, dx, use, active, acc, e, y_tmp = vec[0], vec[1], vec[2], vec[3], vec[4], vec[5], vec[6]
    C.warp_from_init(init, wp)
    u_start = wp[0]
    v_start = wp[6]
    F = Jm[6]
    sf = sc[0]
    sff = sc[1]
    C.used_parameters(cfg, use, m)
    # IC radiometry is g = alpha f + beta (applied to the template); Gruen's f = rs + rt g
    alpha = 1.0 / init[7]
    beta = -init[6] / init[7]
    alpha0 = alpha
    beta0 = beta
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
    n_used = 0
    it = 0
    big_shift = 3.0 * cfg.max_shift_xy + 2.0
    du_prev = 0.0
    dv_prev = 0.0
    # without the epipolar row N = D H0 D, D = diag(alpha for the geometric, 1 for the radiometric
    # parameters): the determinability (pivot / diagonal ratios are invariant to D) and the factor are fixed
    fixed_hessian = not use_epi
    if fixed_hessian:
        for r in range(m):
            active[r] = use[r]
        n_used = C.solve_adaptive(H0, b, active, cfg.det_tol, L, dx, m)
        if n_used < 0:
            status = S.SINGULAR
            max_iter = 0
    # second stage: the template smoothed like the resampled search patch (bilinear, template on pixel
    # centres) and/or the parameters that are not significant excluded (adaptive LSM)
    smooth2 = cfg.matched_smoothing and mode == INTERP_BILINEAR and sc[3] == 1.0
    adapt = cfg.adaptive_t > 0.0
    two_stage = smooth2 or adapt
    last_stage = 2 if adapt else (1 if smooth2 else 0)
    s0_raw = 0.0  # σ̂0 before the matched smoothing (the adaptive selection's)
    Fr = F
    stage = 0
    excluded = 0
    # a first stage followed by a second only brings the warp near the optimum (25x the thresholds)
    coarse = 25.0 if two_stage else 1.0
    fine = False  # the last step of the stage met the final thresholds too
    conv_s = cfg.conv_shift * coarse
    conv_a = cfg.conv_affine * coarse
    while True:
        while it < max_iter:
            it += 1
            for q in range(12):
                wp_prev[q] = wp[q]
            if not W.resample_residuals(quad, search, wp, alpha, beta, Fr, gv, lv, hx, hy, mode, sx):
                status = S.LEFT_IMAGE
                break
            ltl = W.jtl(quad, Jm, lv, acc, n)
            for r in range(m):
                sr = 1.0 if (r == 6 or r == 7) else alpha
                b[r] = sr * acc[r]
                if not fixed_hessian:
                    active[r] = use[r]
                    for c in range(r + 1):  # the lower triangle: what solve_adaptive reads
                        sc_ = 1.0 if (c == 6 or c == 7) else alpha
                        N[r, c] = sr * sc_ * H0[r, c]
            if use_epi:
                # new point t' ~ t - A dt: constraint n.(t - A dt - x_e) = 0
                d = nu_e * (wp[0] - epi[0]) + nv_e * (wp[6] - epi[1])
                ltl += C.epi_rows(N, b, epi_w, nu_e * wp[1] + nv_e * wp[7], nu_e * wp[2] + nv_e * wp[8], d)
            if fixed_hessian:
                C.substitute(L, acc, e, m)  # H0 (D dx) = D⁻¹ b = acc
                for r in range(m):
                    dx[r] = e[r] if (r == 6 or r == 7) else e[r] / alpha
            else:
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
            if not W.compose_inverse(quad, wp, dx, Mm, Mi):
                status = S.DIVERGED
                break
            du = wp[0] - wp_prev[0]
            dv = wp[6] - wp_prev[6]
            da = max(abs(wp[1] - wp_prev[1]), abs(wp[2] - wp_prev[2]), abs(wp[7] - wp_prev[7]), abs(wp[8] - wp_prev[8]))
            da = max(da, W.quad_change(quad, wp, wp_prev, hs))
            alpha += dx[6]
            beta += dx[7]
            if not (alpha > 1e-3):
                status = S.DIVERGED
                break
            det = wp[1] * wp[8] - wp[2] * wp[7]
            if not (det > 0.0625 and det < 16.0 and np.isfinite(wp[0]) and np.isfinite(wp[6])):
                status = S.DIVERGED
                break
            if abs(wp[0] - u_start) > big_shift or abs(wp[6] - v_start) > big_shift:
                status = S.SHIFT_EXCEEDED
                break
            if abs(du) < conv_s and abs(dv) < conv_s and da < conv_a:
                status = S.OK
                fine = abs(du) < cfg.conv_shift and abs(dv) < cfg.conv_shift and da < cfg.conv_affine
                break
        if stage < last_stage and status == S.OK:
            # stages: 0 coarse; then the matched smoothing (1); then the adaptive selection (2), taken on
            # estimates that no longer hold the resampling's loss of contrast (which the radiometric parameters
            # would otherwise absorb, and be kept as significant)
            smooth_now = smooth2 and stage == 0
            select_now = adapt and not smooth_now
            if smooth_now:
                s0_raw = C.sigma0_estimate(ltl, xtb, n + (1 if use_epi else 0), n_used)
            stage = 1 if smooth_now else 2
            if stage == last_stage:
                conv_s = cfg.conv_shift
                conv_a = cfg.conv_affine
            new_excluded, alpha, beta, n_used, sf, sff = _ic_second_stage(
                cfg,
                m,
                n,
                use_epi,
                fixed_hessian,
                smooth_now,
                ltl,
                xtb,
                n_used,
                alpha,
                beta,
                alpha0,
                beta0,
                sf,
                sff,
                init,
                wp,
                fr,
                H0,
                L,
                vec,
                tmp,
                F2,
                hx,
                hy,
                select_now,
                s0_raw,
            )
            excluded |= new_excluded
            if smooth_now:
                Fr = F2
            elif new_excluded == 0 and fine:
                # the selection kept every parameter and the last step already met the final thresholds: the
                # estimate is the one a single-stage match converges to, so one more iteration would change nothing
                status = S.OK
                break
            # every switch goes on: a change (smoothing, exclusion) or a convergence to the coarse thresholds only
            status = S.NOT_CONVERGED
            max_iter = it + cfg.max_iter  # a fresh budget for the next stage
            if smooth_now or new_excluded != 0:
                # a changed problem: the step reversal test starts afresh (an unchanged one goes on as one stage)
                du_prev = 0.0
                dv_prev = 0.0
            continue
        break
    if alpha > 1e-3:
        C.write_warp(out, wp, -beta / alpha, 1.0 / alpha, u_start, v_start, it)
    else:  # diverged through the radiometric scale (a clipped, flat search patch fits α = 0 exactly)
        C.write_warp(out, wp, np.nan, np.nan, u_start, v_start, it)
    out[OUT_EXCLUDED] = excluded
    if use_epi:
        out[OUT_EPI_DIST] = nu_e * (wp[0] - epi[0]) + nv_e * (wp[6] - epi[1])
    if status == S.OK or status == S.NOT_CONVERGED or status == S.SHIFT_EXCEEDED:
        out[OUT_N_PARAMS] = n_used
        s0 = C.sigma0_estimate(ltl, xtb, n + (1 if use_epi else 0), n_used)
        q00, q01, q11 = C.shift_cofactors(L, e, y_tmp, m)
        if fixed_hessian:
            q00 /= alpha * alpha
            q01 /= alpha * alpha
            q11 /= alpha * alpha
        # position covariance in the search image: A Q Aᵀ (IC shifts live in template coordinates)
        a1, a2, b1, b2 = wp[1], wp[2], wp[7], wp[8]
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
            sfg += Fr[q] * gv[q]
        status = C.quality_status(out, cfg, status, use_epi, u_start, v_start, n, sf, sff, sg, sgg, sfg)
    out[OUT_STATUS] = status
    return status


@njit(cache=True, nogil=True, fastmath=_FAST)
def ic_match_affine(search, init, cfg, epi, out, ws):
    return _ic_match(False, search, init, cfg, epi, out, ws)


@njit(cache=True, nogil=True, fastmath=_FAST)
def ic_match_quadratic(search, init, cfg, epi, out, ws):
    return _ic_match(True, search, init, cfg, epi, out, ws)


# ---- the one compile-time dispatch ---------------------------------------------------------------
def _kind_of(kind):
    if not isinstance(kind, types.IntegerLiteral):
        raise errors.TypingError("the kernel kind must be a compile-time constant (lsm_core.KIND_*)")
    k = kind.literal_value
    if k not in KINDS.values():
        raise errors.TypingError(f"unknown kernel kind {k}")
    return k


def lsm_template(kind, template, tu, tv, cfg, ws):
    """Template side of the point (tu, tv) [px] for kernel ``kind`` into ``ws``; returns 0 or a status code."""
    raise NotImplementedError("numba only")


def lsm_template_cached(kind, template, tu, tv, cfg, ws, cache, cached):
    """:func:`lsm_template` with a cache of the constant Hessian (see :func:`template_side`)."""
    raise NotImplementedError("numba only")


def lsm_match(kind, search, init, cfg, epi, out, ws):
    """LSM against ``search`` by kernel ``kind`` after :func:`lsm_template` with the same ``ws``; returns the status."""
    raise NotImplementedError("numba only")


@overload(lsm_template, inline="always")
def _ol_lsm_template(kind, template, tu, tv, cfg, ws):
    k = _kind_of(kind)
    quad = k in (KIND_QUADRATIC_IC, KIND_QUADRATIC_FORWARD)
    ic = k in (KIND_AFFINE_IC, KIND_QUADRATIC_IC)
    return lambda kind, template, tu, tv, cfg, ws: _template(quad, ic, template, tu, tv, cfg, ws)


@overload(lsm_template_cached, inline="always")
def _ol_lsm_template_cached(kind, template, tu, tv, cfg, ws, cache, cached):
    k = _kind_of(kind)
    quad = k in (KIND_QUADRATIC_IC, KIND_QUADRATIC_FORWARD)
    ic = k in (KIND_AFFINE_IC, KIND_QUADRATIC_IC)
    return lambda kind, template, tu, tv, cfg, ws, cache, cached: template_side(
        quad, ic, template, tu, tv, cfg, ws, cache, cached
    )


@overload(lsm_match, inline="always")
def _ol_lsm_match(kind, search, init, cfg, epi, out, ws):
    k = _kind_of(kind)
    quad = k in (KIND_QUADRATIC_IC, KIND_QUADRATIC_FORWARD)
    fn = _ic_match if k in (KIND_AFFINE_IC, KIND_QUADRATIC_IC) else forward_match
    return lambda kind, search, init, cfg, epi, out, ws: fn(quad, search, init, cfg, epi, out, ws)


# ---- many points: one small entry per kind -------------------------------------------------------
@njit(nogil=True, inline="always", fastmath=False)
def _match_range(kind, template, search, tpts, init, cfg, epi, out, lo, hi, ws):
    for k in range(lo, hi):
        st = lsm_template(kind, template, tpts[k, 0], tpts[k, 1], cfg, ws)
        ok = C.sub_view(out, k)
        if st != S.OK:
            C.fail_out(ok, st)
            continue
        lsm_match(kind, search, C.sub_view(init, k), cfg, C.sub_view(epi, k), ok, ws)


@njit(nogil=True, inline="always", fastmath=False)
def _serial(kind, template, search, tpts, init, cfg, epi, out):
    ws = np.empty(C.workspace_size(max(1, cfg.half_x), max(1, cfg.half_y)))
    _match_range(kind, template, search, tpts, init, cfg, epi, out, 0, tpts.shape[0], ws)


@njit(cache=True, nogil=True, fastmath=False)
def serial_affine_ic(template, search, tpts, init, cfg, epi, out):
    _serial(literally(KIND_AFFINE_IC), template, search, tpts, init, cfg, epi, out)


@njit(cache=True, nogil=True, fastmath=False)
def serial_affine_forward(template, search, tpts, init, cfg, epi, out):
    _serial(literally(KIND_AFFINE_FORWARD), template, search, tpts, init, cfg, epi, out)


@njit(cache=True, nogil=True, fastmath=False)
def serial_quadratic_ic(template, search, tpts, init, cfg, epi, out):
    _serial(literally(KIND_QUADRATIC_IC), template, search, tpts, init, cfg, epi, out)


@njit(cache=True, nogil=True, fastmath=False)
def serial_quadratic_forward(template, search, tpts, init, cfg, epi, out):
    _serial(literally(KIND_QUADRATIC_FORWARD), template, search, tpts, init, cfg, epi, out)


#: kernel kind → entry (template, search, tpts (n, 2), init (n, 14), cfg, epi (n, 4), out (n, N_OUT)): the points
#: one after the other in one thread (the GIL released); :func:`dapuzzo_nb.matching.lsm.match_points` runs
#: chunks of points in a thread pool (no parallel numba code to compile)
MATCH_SERIAL = {
    KIND_AFFINE_IC: serial_affine_ic,
    KIND_AFFINE_FORWARD: serial_affine_forward,
    KIND_QUADRATIC_IC: serial_quadratic_ic,
    KIND_QUADRATIC_FORWARD: serial_quadratic_forward,
}

__all__ = ["lsm_template", "lsm_template_cached", "lsm_match", "MATCH_SERIAL", "N_OUT", "FORM_FORWARD"]
