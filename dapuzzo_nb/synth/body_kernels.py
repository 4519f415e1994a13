"""Numba kernels of the articulated body (:mod:`dapuzzo_nb.synth.body`): implicit surface, ray casting, material.

Surface: F(X) = min( min_i d_i(X), min_j smin_j(d_a(j), d_b(j)) ) [mm], negative inside, where d_i is a
lower bound of the distance to primitive i (a round cone between two spheres, linearly scaled: the
canonical cone's exact distance times the smallest scale, Lipschitz ≤ 1) and smin_j the polynomial
smooth union of the two primitives of blend j (a joint) with a blend radius k_j(X) = k0_j (1 − |X − c_j|²/ρ_j²)²
that fades to 0 (a hard union) at a distance ρ_j from the joint centre c_j. So body parts blend
smoothly only at their joints; two parts that touch elsewhere (an arm on the torso) keep their shapes.
The Lipschitz constant of F along a unit ray is ≤ 1 + max_j(1.54 k0_j / ρ_j) / 4 (the ``lip`` parameter).

Material point of a surface point X (rest pose coordinates [mm]): M_i(X) = R_bone(i)ᵀ (X − o_bone(i)) + o⁰_bone(i)
of the part that gives F, or, in a joint blend, h M_a(X) + (1 − h) M_b(X) with the blend's mixing weight h.

Packed tables (float64, one row per primitive / blend; column constants below) come from
:class:`dapuzzo_nb.synth.body.BodyPose`. ``geo`` = (lip, step cap [mm], candidate margin [mm], min step [mm]).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# primitive row: world → canonical affine A (9, row-major) and b (3); smallest scale; canonical cone length
# and radii, and the cone's (b, a) constants; bounding sphere (centre, radius) in the world; world → rest
# of the bone: rotation (9) and translation (3); material below / above the split plane (point, normal; rest
# frame); bone index
P_A, P_B, P_SMIN, P_LEN, P_RA, P_RB, P_CB, P_CA, P_BC, P_BR = 0, 9, 12, 13, 14, 15, 16, 17, 18, 21
P_RT, P_T, P_MLO, P_MHI, P_SP, P_SN, P_BONE = 22, 31, 34, 35, 36, 39, 42
N_P = 43
# blend row: primitive a, primitive b, centre (world), k0 [mm], 1/ρ² [1/mm²], ρ [mm]
B_I, B_J, B_C, B_K, B_IR2, B_RHO = 0, 1, 2, 5, 6, 7
N_B = 8
# geo vector
G_LIP, G_CAP, G_MARGIN, G_STEP = 0, 1, 2, 3
MAX_PRIMS = 64
KIND_PART, KIND_BLEND = 0, 1


@njit(cache=True, nogil=True)
def round_cone(x, y, z, ra, rb, h, cb, ca):
    """Exact distance to the round cone of axis z from (0, 0, 0) (radius ra) to (0, 0, h) (radius rb)."""
    qx = np.sqrt(x * x + y * y)
    if h <= 0.0:
        return np.sqrt(qx * qx + z * z) - ra
    k = -cb * qx + ca * z
    if k < 0.0:
        return np.sqrt(qx * qx + z * z) - ra
    if k > ca * h:
        return np.sqrt(qx * qx + (z - h) * (z - h)) - rb
    return qx * ca + z * cb - ra


@njit(cache=True, nogil=True)
def part_distance(prim, i, x, y, z):
    """Lower bound d_i(X) of the distance to primitive i (exact sign), Lipschitz ≤ 1."""
    px = prim[i, 0] * x + prim[i, 1] * y + prim[i, 2] * z + prim[i, 9]
    py = prim[i, 3] * x + prim[i, 4] * y + prim[i, 5] * z + prim[i, 10]
    pz = prim[i, 6] * x + prim[i, 7] * y + prim[i, 8] * z + prim[i, 11]
    return prim[i, P_SMIN] * round_cone(
        px, py, pz, prim[i, P_RA], prim[i, P_RB], prim[i, P_LEN], prim[i, P_CB], prim[i, P_CA]
    )


@njit(cache=True, nogil=True)
def field(prim, blend, cand, ncand, bl, nbl, dv, x, y, z):
    """F(X) over the candidate parts and blends; returns (F, kind, index, h).

    kind KIND_PART: F is part ``index``'s distance; KIND_BLEND: F is blend ``index``'s smooth union, h the
    weight of its part a. ``dv`` (scratch, len ≥ number of parts) receives the candidate distances."""
    best = 1e30
    kind = KIND_PART
    idx = -1
    hmix = 1.0
    for c in range(ncand):
        i = cand[c]
        d = part_distance(prim, i, x, y, z)
        dv[i] = d
        if d < best:
            best = d
            idx = i
    for c in range(nbl):
        j = bl[c]
        ex = x - blend[j, B_C]
        ey = y - blend[j, B_C + 1]
        ez = z - blend[j, B_C + 2]
        s2 = (ex * ex + ey * ey + ez * ez) * blend[j, B_IR2]
        if s2 >= 1.0:
            continue
        k = blend[j, B_K] * (1.0 - s2) * (1.0 - s2)
        da = dv[int(blend[j, B_I])]
        db = dv[int(blend[j, B_J])]
        diff = db - da
        if abs(diff) >= k:
            continue
        h = 0.5 + 0.5 * diff / k
        v = db + h * (da - db) - k * h * (1.0 - h)
        if v < best:
            best = v
            kind = KIND_BLEND
            idx = j
            hmix = h
    return best, kind, idx, hmix


@njit(cache=True, nogil=True)
def all_candidates(prim, blend, cand, bl):
    n = prim.shape[0]
    for i in range(n):
        cand[i] = i
    for j in range(blend.shape[0]):
        bl[j] = j
    return n, blend.shape[0]


@njit(cache=True, nogil=True)
def ray_candidates(prim, blend, geo, ox, oy, oz, dx, dy, dz, tmin, tmax, cand, bl, flag):
    """Parts whose bounding sphere (grown by the margin) the ray meets within [tmin, tmax], the blends of
    two such parts, and the ray interval covering them: (ncand, nbl, t0, t1); t1 < t0 when none."""
    n = prim.shape[0]
    ncand = 0
    t0 = 1e30
    t1 = -1e30
    m = geo[G_MARGIN]
    for i in range(n):
        flag[i] = 0
        cx = ox - prim[i, P_BC]
        cy = oy - prim[i, P_BC + 1]
        cz = oz - prim[i, P_BC + 2]
        r = prim[i, P_BR] + m
        b = cx * dx + cy * dy + cz * dz
        c = cx * cx + cy * cy + cz * cz - r * r
        disc = b * b - c
        if disc <= 0.0:
            continue
        sq = np.sqrt(disc)
        ta = -b - sq
        tb = -b + sq
        if tb < tmin or ta > tmax:
            continue
        flag[i] = 1
        cand[ncand] = i
        ncand += 1
        if ta < t0:
            t0 = ta
        if tb > t1:
            t1 = tb
    nbl = 0
    for j in range(blend.shape[0]):
        if flag[int(blend[j, B_I])] == 1 and flag[int(blend[j, B_J])] == 1:
            bl[nbl] = j
            nbl += 1
    if t0 < tmin:
        t0 = tmin
    if t1 > tmax:
        t1 = tmax
    return ncand, nbl, t0, t1


@njit(cache=True, nogil=True)
def march(prim, blend, geo, cand, ncand, bl, nbl, dv, ox, oy, oz, dx, dy, dz, t0, t1, tol, any_hit, rec_t, rec_r):
    """First crossing of F = 0 along o + t d in [t0, t1] (over-relaxed sphere tracing, then Illinois regula
    falsi to ``tol`` [mm]); returns (t or −1, records). A ray starting inside (F ≤ 0) returns t0.
    ``any_hit``: return as soon as a crossing is bracketed (hit or miss only). The accepted points and the
    radii of their proven-free balls are written to rec_t / rec_r (up to their length) for :func:`guided_start`."""
    if t1 < t0 or ncand == 0:
        return -1.0, 0
    lip = geo[G_LIP]
    cap = geo[G_CAP]
    min_step = geo[G_STEP]
    nmax = rec_t.shape[0]
    nrec = 0
    ta = t0
    fa, _, _, _ = field(prim, blend, cand, ncand, bl, nbl, dv, ox + ta * dx, oy + ta * dy, oz + ta * dz)
    if fa <= 0.0:
        return ta, 0
    tb = ta
    fb = fa
    found = False
    omega = 1.6  # over-relaxed sphere tracing (Keinert et al. 2014), back to 1 where spheres stop overlapping
    while ta < t1:
        base = (fa if fa < cap else cap) / lip
        if nrec < nmax:
            rec_t[nrec] = ta
            rec_r[nrec] = base
            nrec += 1
        step = omega * base
        if step < min_step:
            step = min_step
        tb = ta + step
        if tb > t1:
            tb = t1
        fb, _, _, _ = field(prim, blend, cand, ncand, bl, nbl, dv, ox + tb * dx, oy + tb * dy, oz + tb * dz)
        if omega > 1.0 and tb - ta > base and (fb <= 0.0 or (fb if fb < cap else cap) / lip < tb - ta - base):
            # the relaxed step left the proven-free ball: step again to its border, unrelaxed
            omega = 1.0
            tb = ta + base
            fb, _, _, _ = field(prim, blend, cand, ncand, bl, nbl, dv, ox + tb * dx, oy + tb * dy, oz + tb * dz)
        if fb <= 0.0:
            found = True
            break
        ta = tb
        fa = fb
    if not found:
        return -1.0, nrec
    if any_hit:
        return tb, nrec
    side = 0
    tr = tb
    for _ in range(200):
        tr = (ta * fb - tb * fa) / (fb - fa)
        fr, _, _, _ = field(prim, blend, cand, ncand, bl, nbl, dv, ox + tr * dx, oy + tr * dy, oz + tr * dz)
        if fr > 0.0:
            ta = tr
            fa = fr
            if side == 1:
                fb *= 0.5
            side = 1
        else:
            tb = tr
            fb = fr
            if side == -1:
                fa *= 0.5
            side = -1
        if tb - ta < tol or fr == 0.0:
            break
    return tr, nrec


@njit(cache=True, nogil=True)
def guided_start(rec_t, rec_r, nrec, eps):
    """How far a ray from the same origin as a recorded one, at direction difference |e − d| = ``eps``, is
    proven free of the surface: the largest recorded t_k whose balls, shrunk by the rays' distance t·eps,
    still cover the new ray from the first record on; −1 when not even the first one does."""
    if nrec == 0 or rec_r[0] <= rec_t[0] * eps:
        return -1.0
    k = 0
    for j in range(nrec - 1):
        t2 = rec_t[j + 1]
        s = t2 * eps
        if rec_r[j + 1] <= s or t2 - rec_t[j] > rec_r[j] + rec_r[j + 1] - 2.0 * s:
            break
        k = j + 1
    return rec_t[k]


@njit(cache=True, nogil=True)
def cast(prim, blend, geo, cand, bl, flag, dv, ox, oy, oz, dx, dy, dz, tmin, tmax, tol, any_hit):
    """Ray cast against the body (|d| = 1): (t or −1, ncand, nbl); cand/bl keep the ray's candidates."""
    ncand, nbl, t0, t1 = ray_candidates(prim, blend, geo, ox, oy, oz, dx, dy, dz, tmin, tmax, cand, bl, flag)
    if ncand == 0:
        return -1.0, 0, 0
    none = np.empty(0)
    t, _ = march(prim, blend, geo, cand, ncand, bl, nbl, dv, ox, oy, oz, dx, dy, dz, t0, t1, tol, any_hit, none, none)
    return t, ncand, nbl


@njit(cache=True, nogil=True)
def cast_record(prim, blend, geo, cand, bl, flag, dv, ox, oy, oz, dx, dy, dz, tmin, tmax, tol, rec_t, rec_r):
    """:func:`cast` that records its proven-free balls: (t, ncand, nbl, records)."""
    ncand, nbl, t0, t1 = ray_candidates(prim, blend, geo, ox, oy, oz, dx, dy, dz, tmin, tmax, cand, bl, flag)
    if ncand == 0:
        return -1.0, 0, 0, 0
    t, nrec = march(
        prim, blend, geo, cand, ncand, bl, nbl, dv, ox, oy, oz, dx, dy, dz, t0, t1, tol, False, rec_t, rec_r
    )
    return t, ncand, nbl, nrec


@njit(cache=True, nogil=True)
def cast_guided(prim, blend, geo, cand, bl, flag, dv, ox, oy, oz, dx, dy, dz, tmin, tmax, tol, rec_t, rec_r, nrec, eps):
    """:func:`cast` for a ray from the origin of a recorded ray (:func:`cast_record`) at direction difference
    ``eps``: it starts marching where the record proves it free (:func:`guided_start`); same result."""
    ncand, nbl, t0, t1 = ray_candidates(prim, blend, geo, ox, oy, oz, dx, dy, dz, tmin, tmax, cand, bl, flag)
    if ncand == 0:
        return -1.0, 0, 0
    if nrec > 0 and t0 >= rec_t[0]:
        tg = guided_start(rec_t, rec_r, nrec, eps)
        if tg > t0:
            t0 = tg
    none = np.empty(0)
    t, _ = march(prim, blend, geo, cand, ncand, bl, nbl, dv, ox, oy, oz, dx, dy, dz, t0, t1, tol, False, none, none)
    return t, ncand, nbl


@njit(cache=True, nogil=True)
def gradient(prim, blend, cand, ncand, bl, nbl, dv, x, y, z):
    """Unit outward normal ∇F/|∇F| by central differences (step 1e-4 mm)."""
    e = 1e-4
    fxp, _, _, _ = field(prim, blend, cand, ncand, bl, nbl, dv, x + e, y, z)
    fxm, _, _, _ = field(prim, blend, cand, ncand, bl, nbl, dv, x - e, y, z)
    fyp, _, _, _ = field(prim, blend, cand, ncand, bl, nbl, dv, x, y + e, z)
    fym, _, _, _ = field(prim, blend, cand, ncand, bl, nbl, dv, x, y - e, z)
    fzp, _, _, _ = field(prim, blend, cand, ncand, bl, nbl, dv, x, y, z + e)
    fzm, _, _, _ = field(prim, blend, cand, ncand, bl, nbl, dv, x, y, z - e)
    gx = fxp - fxm
    gy = fyp - fym
    gz = fzp - fzm
    g = np.sqrt(gx * gx + gy * gy + gz * gz)
    if g == 0.0:
        return 0.0, 0.0, 1.0
    return gx / g, gy / g, gz / g


@njit(cache=True, nogil=True)
def to_rest(prim, i, x, y, z):
    """M_i(X): the rest-pose point of part i's bone at the world point X."""
    return (
        prim[i, P_RT] * x + prim[i, P_RT + 1] * y + prim[i, P_RT + 2] * z + prim[i, P_T],
        prim[i, P_RT + 3] * x + prim[i, P_RT + 4] * y + prim[i, P_RT + 5] * z + prim[i, P_T + 1],
        prim[i, P_RT + 6] * x + prim[i, P_RT + 7] * y + prim[i, P_RT + 8] * z + prim[i, P_T + 2],
    )


@njit(cache=True, nogil=True)
def material(prim, blend, kind, idx, h, x, y, z):
    """(mx, my, mz, part a, part b, weight of a): the material point and the parts that carry it."""
    if kind == KIND_PART:
        mx, my, mz = to_rest(prim, idx, x, y, z)
        return mx, my, mz, idx, idx, 1.0
    a = int(blend[idx, B_I])
    b = int(blend[idx, B_J])
    ax, ay, az = to_rest(prim, a, x, y, z)
    bx, by, bz = to_rest(prim, b, x, y, z)
    g = 1.0 - h
    return h * ax + g * bx, h * ay + g * by, h * az + g * bz, a, b, h


# --- many points (Python API) ---------------------------------------------------------------------


@njit(cache=True, nogil=True, parallel=True)
def field_many(prim, blend, pts):
    n = pts.shape[0]
    f = np.empty(n)
    kind = np.empty(n, dtype=np.int64)
    idx = np.empty(n, dtype=np.int64)
    hm = np.empty(n)
    for i in prange(n):
        cand = np.empty(MAX_PRIMS, dtype=np.int64)
        bl = np.empty(MAX_PRIMS, dtype=np.int64)
        dv = np.empty(MAX_PRIMS)
        nc, nb = all_candidates(prim, blend, cand, bl)
        f[i], kind[i], idx[i], hm[i] = field(prim, blend, cand, nc, bl, nb, dv, pts[i, 0], pts[i, 1], pts[i, 2])
    return f, kind, idx, hm


@njit(cache=True, nogil=True, parallel=True)
def part_distances_many(prim, pts):
    n = pts.shape[0]
    out = np.empty((n, prim.shape[0]))
    for i in prange(n):
        for k in range(prim.shape[0]):
            out[i, k] = part_distance(prim, k, pts[i, 0], pts[i, 1], pts[i, 2])
    return out


@njit(cache=True, nogil=True, parallel=True)
def normals_many(prim, blend, pts):
    n = pts.shape[0]
    out = np.empty((n, 3))
    for i in prange(n):
        cand = np.empty(MAX_PRIMS, dtype=np.int64)
        bl = np.empty(MAX_PRIMS, dtype=np.int64)
        dv = np.empty(MAX_PRIMS)
        nc, nb = all_candidates(prim, blend, cand, bl)
        out[i, 0], out[i, 1], out[i, 2] = gradient(prim, blend, cand, nc, bl, nb, dv, pts[i, 0], pts[i, 1], pts[i, 2])
    return out


@njit(cache=True, nogil=True, parallel=True)
def material_many(prim, blend, pts):
    """Material points (n, 3), the two parts and the weight of the first (n,) of surface points."""
    n = pts.shape[0]
    m = np.empty((n, 3))
    pa = np.empty(n, dtype=np.int64)
    pb = np.empty(n, dtype=np.int64)
    wa = np.empty(n)
    for i in prange(n):
        cand = np.empty(MAX_PRIMS, dtype=np.int64)
        bl = np.empty(MAX_PRIMS, dtype=np.int64)
        dv = np.empty(MAX_PRIMS)
        nc, nb = all_candidates(prim, blend, cand, bl)
        x, y, z = pts[i, 0], pts[i, 1], pts[i, 2]
        _, kind, idx, h = field(prim, blend, cand, nc, bl, nb, dv, x, y, z)
        m[i, 0], m[i, 1], m[i, 2], pa[i], pb[i], wa[i] = material(prim, blend, kind, idx, h, x, y, z)
    return m, pa, pb, wa


@njit(cache=True, nogil=True, parallel=True)
def intersect_many(prim, blend, geo, origins, dirs, tmin, tmax, tol, any_hit):
    n = origins.shape[0]
    out = np.empty(n)
    for i in prange(n):
        cand = np.empty(MAX_PRIMS, dtype=np.int64)
        bl = np.empty(MAX_PRIMS, dtype=np.int64)
        flag = np.empty(MAX_PRIMS, dtype=np.int64)
        dv = np.empty(MAX_PRIMS)
        t, _, _ = cast(
            prim,
            blend,
            geo,
            cand,
            bl,
            flag,
            dv,
            origins[i, 0],
            origins[i, 1],
            origins[i, 2],
            dirs[i, 0],
            dirs[i, 1],
            dirs[i, 2],
            tmin,
            tmax,
            tol,
            any_hit,
        )
        out[i] = t
    return out


@njit(cache=True, nogil=True, parallel=True)
def unblocked_many(prim, blend, geo, pts, nrm, centre, eps):
    """True where the segment from surface point i (pushed ``eps`` along its normal) to ``centre`` is free."""
    n = pts.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    for i in prange(n):
        cand = np.empty(MAX_PRIMS, dtype=np.int64)
        bl = np.empty(MAX_PRIMS, dtype=np.int64)
        flag = np.empty(MAX_PRIMS, dtype=np.int64)
        dv = np.empty(MAX_PRIMS)
        ox = pts[i, 0] + eps * nrm[i, 0]
        oy = pts[i, 1] + eps * nrm[i, 1]
        oz = pts[i, 2] + eps * nrm[i, 2]
        dx = centre[0] - ox
        dy = centre[1] - oy
        dz = centre[2] - oz
        d = np.sqrt(dx * dx + dy * dy + dz * dz)
        t, _, _ = cast(prim, blend, geo, cand, bl, flag, dv, ox, oy, oz, dx / d, dy / d, dz / d, 0.0, d, 1e-6, True)
        out[i] = t < 0.0
    return out


@njit(cache=True, nogil=True, parallel=True)
def guided_pairs(prim, blend, geo, origin, ref_dirs, dirs, tmax):
    """Test helper: (t guided by the reference ray, t cast plainly) for ray pairs from one origin."""
    n = dirs.shape[0]
    tg = np.empty(n)
    tp = np.empty(n)
    for i in prange(n):
        cand = np.empty(MAX_PRIMS, dtype=np.int64)
        bl = np.empty(MAX_PRIMS, dtype=np.int64)
        flag = np.empty(MAX_PRIMS, dtype=np.int64)
        dv = np.empty(MAX_PRIMS)
        rec_t = np.empty(256)
        rec_r = np.empty(256)
        ox, oy, oz = origin[0], origin[1], origin[2]
        rx, ry, rz = ref_dirs[i, 0], ref_dirs[i, 1], ref_dirs[i, 2]
        ex, ey, ez = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        _, _, _, nrec = cast_record(
            prim, blend, geo, cand, bl, flag, dv, ox, oy, oz, rx, ry, rz, 0.0, tmax, 1e-7, rec_t, rec_r
        )
        eps = np.sqrt((ex - rx) ** 2 + (ey - ry) ** 2 + (ez - rz) ** 2)
        tg[i], _, _ = cast_guided(
            prim, blend, geo, cand, bl, flag, dv, ox, oy, oz, ex, ey, ez, 0.0, tmax, 1e-7, rec_t, rec_r, nrec, eps
        )
        tp[i], _, _ = cast(prim, blend, geo, cand, bl, flag, dv, ox, oy, oz, ex, ey, ez, 0.0, tmax, 1e-7, False)
    return tg, tp
