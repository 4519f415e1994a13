"""The pieces of the LSM skeleton that differ between the shape functions (thesis 4.1; docs/lsm_quadratic.md).

The affine (Gruen 1985) and the second-order shape function (Lu & Cary 2000): the template's Jacobian rows
(:func:`template_rows`), the resampling of the search patch under the warp with its residuals
(:func:`resample_residuals`), the products Jᵀl (:func:`jtl`), the inverse composition of an IC update
(:func:`compose_inverse`), the convergence measure of the warp change (:func:`quad_change`). Each takes the order
as a flag ``quad``; :mod:`dapuzzo_nb.matching.lsm_kernels` and :mod:`dapuzzo_nb.matching.lsm_forward` build the
kernels from them and from the shared pieces of :mod:`dapuzzo_nb.matching.lsm_core`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dapuzzo_nb.matching.lsm_core import (
    _FAST,
    INTERP_BILINEAR,
    N_PARAMS,
    N_PARAMS_AFFINE,
    flat_view,
    interp_margin,
    patch_inside,
    sample,
    sub_view,
    view1d,
)


# ---- pieces that differ between the orders ---------------------------------------------------------
# ``quad``: False for the affine, True for the second-order shape function. Plain compiled functions (numba's
# IR inlining costs more compile time than the branch costs at run time).
@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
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
    w2 = nx + 2
    fl = flat_view(fr)
    J0, J1, J2, J3 = sub_view(Jm, 0), sub_view(Jm, 1), sub_view(Jm, 2), sub_view(Jm, 3)
    J4, J5, J6, J7 = sub_view(Jm, 4), sub_view(Jm, 5), sub_view(Jm, 6), sub_view(Jm, 7)
    sf = 0.0
    sff = 0.0
    # row by row through views that start at index 0 (the compiler then sees no negative index and vectorises)
    for i in range(ny):
        y = float(i - hy)
        p = i * nx
        top = view1d(fl, i * w2 + 1, nx)
        mid = view1d(fl, (i + 1) * w2, w2)
        bot = view1d(fl, (i + 2) * w2 + 1, nx)
        r0, r1, r2, r3 = view1d(J0, p, nx), view1d(J1, p, nx), view1d(J2, p, nx), view1d(J3, p, nx)
        r4, r5, r6, r7 = view1d(J4, p, nx), view1d(J5, p, nx), view1d(J6, p, nx), view1d(J7, p, nx)
        for j in range(nx):
            x = float(j - hx)
            fp = mid[j + 1]
            gx = 0.5 * (mid[j + 2] - mid[j])
            gy = 0.5 * (bot[j] - top[j])
            r0[j] = gx
            r1[j] = gy
            r2[j] = gx * x
            r3[j] = gx * y
            r4[j] = gy * x
            r5[j] = gy * y
            r6[j] = fp
            r7[j] = 1.0
            sf += fp
            sff += fp * fp
    if quad:
        J8, J9, J10 = sub_view(Jm, 8), sub_view(Jm, 9), sub_view(Jm, 10)
        J11, J12, J13 = sub_view(Jm, 11), sub_view(Jm, 12), sub_view(Jm, 13)
        for i in range(ny):
            y = float(i - hy)
            p = i * nx
            gxr, gyr = view1d(J0, p, nx), view1d(J1, p, nx)
            q8, q9, q10 = view1d(J8, p, nx), view1d(J9, p, nx), view1d(J10, p, nx)
            q11, q12, q13 = view1d(J11, p, nx), view1d(J12, p, nx), view1d(J13, p, nx)
            for j in range(nx):
                x = float(j - hx)
                gx = gxr[j]
                gy = gyr[j]
                q8[j] = gx * x * x
                q9[j] = gx * x * y
                q10[j] = gx * y * y
                q11[j] = gy * x * x
                q12[j] = gy * x * y
                q13[j] = gy * y * y
    return sf, sff


@njit(cache=True, nogil=True, fastmath=_FAST, inline="always")
def _bilinear_gather(search, sx, alpha, beta, Fr, gv, lv, n):
    """Second pass of a bilinear resampling: the samples from the flat indices and fractions in ``sx`` (3, n)."""
    flat = flat_view(search)
    w = np.uint64(search.shape[1])
    one = np.uint64(1)
    qf, fxa, fya = sx[0], sx[1], sx[2]
    for p in range(n):
        q = np.uint64(qf[p])
        g00 = flat[q]
        g01 = flat[q + one]
        g10 = flat[q + w]
        g11 = flat[q + w + one]
        fx = fxa[p]
        r0 = g00 + fx * (g01 - g00)
        r1 = g10 + fx * (g11 - g10)
        gval = r0 + fya[p] * (r1 - r0)
        gv[p] = gval
        lv[p] = gval - alpha * Fr[p] - beta


@njit(cache=True, nogil=True, fastmath=_FAST, inline="always")
def _translation_gather(search, u, v, alpha, beta, Fr, gv, lv, hx, hy):
    """Bilinear resampling under a pure translation (the patch centre at u, v): one pair of fractions for every
    pixel, the four neighbours of a patch row contiguous in memory, so the row loop vectorises (the general
    warp's gather, :func:`_bilinear_gather`, is scalar). LK's model, and an LSM whose affine parameters are
    not estimated (shift only, or excluded by the adaptive selection)."""
    flat = flat_view(search)
    w = search.shape[1]
    ju = np.floor(u)
    iv = np.floor(v)
    fx = u - ju
    fy = v - iv
    nx = 2 * hx + 1
    q0 = (int(iv) - hy) * w + int(ju) - hx
    for i in range(2 * hy + 1):
        # row views: indices from 0 that the compiler sees are not negative (no wraparound test to vectorise)
        p = i * nx
        t0 = view1d(flat, q0 + i * w, nx + 1)
        t1 = view1d(flat, q0 + (i + 1) * w, nx + 1)
        fr = view1d(Fr, p, nx)
        g = view1d(gv, p, nx)
        el = view1d(lv, p, nx)
        for j in range(nx):
            r0 = t0[j] + fx * (t0[j + 1] - t0[j])
            r1 = t1[j] + fx * (t1[j + 1] - t1[j])
            gval = r0 + fy * (r1 - r0)
            g[j] = gval
            el[j] = gval - alpha * fr[j] - beta


@njit(cache=True, nogil=True, fastmath=_FAST)
def resample_residuals(quad, search, wp, alpha, beta, Fr, gv, lv, hx, hy, mode, sx):
    """IC residuals: the search patch resampled under the warp ``wp`` into gv (n,), lv = g − α F − β.
    Returns False when the patch leaves the valid sample region (then gv, lv are incomplete). Bilinear: in two
    passes over the pixels, the positions (indices, fractions into the scratch ``sx`` (3, n)), then the samples:
    the first pass vectorises, and the whole is ~11 % faster than one pass (measured on 13 × 13 patches); the
    second order in two passes for every mode (a patch partly outside is then resampled nowhere)."""
    a0, a1, a2, a3, a4, a5 = wp[0], wp[1], wp[2], wp[3], wp[4], wp[5]
    b0, b1, b2, b3, b4, b5 = wp[6], wp[7], wp[8], wp[9], wp[10], wp[11]
    lo, hi = interp_margin(mode)
    nx = 2 * hx + 1
    ny = 2 * hy + 1
    n = nx * ny
    h, w = search.shape
    wf = float(w)
    qf, fxa, fya = sx[0], sx[1], sx[2]
    p = 0
    if not quad:
        # affine: the patch is inside when its corners are
        if not patch_inside(search, a0, a1, a2, b0, b1, b2, hx, hy, lo, hi):
            return False
        if mode == INTERP_BILINEAR and a1 == 1.0 and a2 == 0.0 and b1 == 0.0 and b2 == 1.0:
            _translation_gather(search, a0, b0, alpha, beta, Fr, gv, lv, hx, hy)
        elif mode == INTERP_BILINEAR:
            for i in range(ny):
                y = float(i - hy)
                u_row = a0 + a2 * y - a1 * hx
                v_row = b0 + b2 * y - b1 * hx
                for j in range(nx):
                    u = u_row + a1 * j
                    v = v_row + b1 * j
                    ju = np.floor(u)
                    iv = np.floor(v)
                    fxa[p] = u - ju
                    fya[p] = v - iv
                    qf[p] = iv * wf + ju
                    p += 1
            _bilinear_gather(search, sx, alpha, beta, Fr, gv, lv, n)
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
    umax = w - 1.0 - hi
    vmax = h - 1.0 - hi
    # second order: every position first (into the scratch: bilinear as flat index and fractions, the other
    # modes as u, v), then the samples
    bil = mode == INTERP_BILINEAR
    ok = True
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
            ok = ok and (u >= lo and u <= umax and v >= lo and v <= vmax)
            ju = np.floor(u) if bil else 0.0
            iv = np.floor(v) if bil else 0.0
            fxa[p] = u - ju
            fya[p] = v - iv
            qf[p] = iv * wf + ju
            p += 1
    if not ok:
        return False
    if bil:
        _bilinear_gather(search, sx, alpha, beta, Fr, gv, lv, n)
        return True
    for p in range(n):
        gval = sample(search, fxa[p], fya[p], mode)
        gv[p] = gval
        lv[p] = gval - alpha * Fr[p] - beta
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


@njit(cache=True, nogil=True, fastmath=_FAST)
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


@njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
def quad_change(quad, wp, prev, hs):
    """hs · max |Δ| of the second-order terms between ``prev`` and ``wp`` (0 for the affine order)."""
    d = 0.0
    if quad:
        for q in (3, 4, 5, 9, 10, 11):
            d = max(d, abs(wp[q] - prev[q]))
    return hs * d


@njit(cache=True, nogil=True, fastmath=_FAST)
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
