"""Numba kernels of the articulated body (:mod:`dapuzzo_nb.synth.body`): implicit surface, ray casting, material.

Surface F(X) [mm], negative inside: the parts' distance bounds d_i (round cones, linearly scaled: the
canonical cone's exact distance times the smallest scale, Lipschitz ≤ 1) folded along the skeleton: U starts
as the hard union of the root parts, then every blend j (parent → child, parents first) makes
U ← smin_k(U, d_child) with the polynomial smooth minimum and a radius k_j(X) = k0_j (1 − |X − c_j|²/ρ_j²)²
that fades to 0 (a hard union) at a distance ρ_j from the joint centre c_j. So a part blends smoothly into
the body only near its joint (C¹ there, also where several joints' zones overlap); two parts that touch
elsewhere (an arm on the torso) keep their shapes. Each blend adds at most |∇k|/4 ≤ 0.385 k0/ρ to the
Lipschitz constant where its zone reaches; a ray uses 1 + the sum over the zones it passes near.

Material point of a surface point X (rest frame [mm]): Σ_i w_i M_i(X), M_i(X) = R_bone(i)ᵀ (X − o_bone(i)) +
o⁰_bone(i), with the fold's weights w (one 1 where a single part gives F: the point is rigidly attached to
that part's bone; shared in the joints' blend zones).

Ray casting considers only the parts whose bounding sphere, grown by a margin M, the ray meets; the others
are ≥ M away, so F computed from the candidates is exact where it is below the step cap M − 2.5 k_max and
larger than the cap elsewhere. Packed tables (float64, one row per part / blend; column constants below)
come from :class:`dapuzzo_nb.synth.body.BodyPose`. ``geo`` = (unused, step cap [mm], margin [mm], min step [mm]).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# part row: world → canonical affine A (9, row-major) and b (3); smallest scale; canonical cone length and
# radii, and the cone's (b, a) constants; bounding sphere (centre, radius) in the world; world → rest of the
# bone: rotation (9) and translation (3); material below / above the split plane (point, normal; rest frame);
# bone index; 1 for a root part (no blend makes it a child)
P_A, P_B, P_SMIN, P_LEN, P_RA, P_RB, P_CB, P_CA, P_BC, P_BR = 0, 9, 12, 13, 14, 15, 16, 17, 18, 21
P_RT, P_T, P_MLO, P_MHI, P_SP, P_SN, P_BONE, P_ROOT = 22, 31, 34, 35, 36, 39, 42, 43
N_P = 44
# blend row (parents first): parent part, child part, centre (world), k0 [mm], 1/ρ² [1/mm²], ρ [mm],
# its Lipschitz share 0.385 k0 / ρ
B_I, B_J, B_C, B_K, B_IR2, B_RHO, B_LIPC = 0, 1, 2, 5, 6, 7, 8
N_B = 9
# geo vector
G_CAP, G_MARGIN, G_STEP = 1, 2, 3
MAX_PRIMS = 64


@njit(cache=True, nogil=True, fastmath=False)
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


@njit(cache=True, nogil=True, fastmath=False)
def part_distance(prim, i, x, y, z):
    """Lower bound d_i(X) of the distance to part i (exact sign), Lipschitz ≤ 1."""
    px = prim[i, 0] * x + prim[i, 1] * y + prim[i, 2] * z + prim[i, 9]
    py = prim[i, 3] * x + prim[i, 4] * y + prim[i, 5] * z + prim[i, 10]
    pz = prim[i, 6] * x + prim[i, 7] * y + prim[i, 8] * z + prim[i, 11]
    return prim[i, P_SMIN] * round_cone(
        px, py, pz, prim[i, P_RA], prim[i, P_RB], prim[i, P_LEN], prim[i, P_CB], prim[i, P_CA]
    )


@njit(cache=True, nogil=True, fastmath=False)
def _blend_k(blend, j, x, y, z):
    ex = x - blend[j, B_C]
    ey = y - blend[j, B_C + 1]
    ez = z - blend[j, B_C + 2]
    s2 = (ex * ex + ey * ey + ez * ez) * blend[j, B_IR2]
    if s2 >= 1.0:
        return 0.0
    return blend[j, B_K] * (1.0 - s2) * (1.0 - s2)


@njit(cache=True, nogil=True, fastmath=False)
def field(prim, blend, cand, ncand, flag, dv, x, y, z):
    """F(X) folded over the candidate parts (``flag[i]`` = 1 for them); ``dv`` (scratch) gets their d_i."""
    u = 1e30
    for c in range(ncand):
        i = cand[c]
        d = part_distance(prim, i, x, y, z)
        dv[i] = d
        if prim[i, P_ROOT] > 0.5 and d < u:
            u = d
    for j in range(blend.shape[0]):
        c = int(blend[j, B_J])
        if flag[c] == 0:
            continue
        dc = dv[c]
        k = _blend_k(blend, j, x, y, z)
        diff = dc - u
        if diff >= k:
            continue
        if diff <= -k:
            u = dc
            continue
        h = 0.5 + 0.5 * diff / k
        u = dc + h * (u - dc) - k * h * (1.0 - h)
    return u


@njit(cache=True, nogil=True, fastmath=False)
def field_weights(prim, blend, cand, ncand, flag, dv, w, x, y, z):
    """:func:`field` and the weights w (len ≥ number of parts) of the parts in F at X (sum 1)."""
    for i in range(prim.shape[0]):
        w[i] = 0.0
    u = 1e30
    root = -1
    for c in range(ncand):
        i = cand[c]
        d = part_distance(prim, i, x, y, z)
        dv[i] = d
        if prim[i, P_ROOT] > 0.5 and d < u:
            u = d
            root = i
    if root >= 0:
        w[root] = 1.0
    for j in range(blend.shape[0]):
        c = int(blend[j, B_J])
        if flag[c] == 0:
            continue
        dc = dv[c]
        k = _blend_k(blend, j, x, y, z)
        diff = dc - u
        if diff >= k:
            continue
        if diff <= -k:
            u = dc
            for i in range(prim.shape[0]):
                w[i] = 0.0
            w[c] = 1.0
            continue
        h = 0.5 + 0.5 * diff / k
        u = dc + h * (u - dc) - k * h * (1.0 - h)
        for i in range(prim.shape[0]):
            w[i] *= h
        w[c] += 1.0 - h
    return u


@njit(cache=True, nogil=True, fastmath=False)
def all_candidates(prim, cand, flag):
    for i in range(prim.shape[0]):
        cand[i] = i
        flag[i] = 1
    return prim.shape[0]


@njit(cache=True, nogil=True, fastmath=False)
def ray_candidates(prim, blend, geo, ox, oy, oz, dx, dy, dz, tmin, tmax, cand, flag):
    """Parts whose bounding sphere (grown by the margin) the ray meets within [tmin, tmax] (``flag``), the ray
    interval covering them and the Lipschitz bound there: (ncand, t0, t1, lip); t1 < t0 when none."""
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
    if t0 < tmin:
        t0 = tmin
    if t1 > tmax:
        t1 = tmax
    # Lipschitz: 1 + the shares of the blend zones within the step cap of the ray's segment [t0, t1]
    lip = 1.0
    cap = geo[G_CAP]
    for j in range(blend.shape[0]):
        if flag[int(blend[j, B_J])] == 0:
            continue
        ex = blend[j, B_C] - ox
        ey = blend[j, B_C + 1] - oy
        ez = blend[j, B_C + 2] - oz
        t = ex * dx + ey * dy + ez * dz
        if t < t0:
            t = t0
        if t > t1:
            t = t1
        fx = ex - t * dx
        fy = ey - t * dy
        fz = ez - t * dz
        r = blend[j, B_RHO] + cap
        if fx * fx + fy * fy + fz * fz < r * r:
            lip += blend[j, B_LIPC]
    return ncand, t0, t1, lip


@njit(cache=True, nogil=True, fastmath=False)
def march(prim, blend, geo, cand, ncand, flag, dv, lip, ox, oy, oz, dx, dy, dz, t0, t1, tol, any_hit, rec_t, rec_r):
    """First crossing of F = 0 along o + t d in [t0, t1] (over-relaxed sphere tracing, then Illinois regula
    falsi to ``tol`` [mm]); returns (t or −1, records). A ray starting inside (F ≤ 0) returns t0.
    ``any_hit``: return as soon as a crossing is bracketed (hit or miss only). The accepted points and the
    radii of their proven-free balls are written to rec_t / rec_r (up to their length) for :func:`guided_start`."""
    if t1 < t0 or ncand == 0:
        return -1.0, 0
    cap = geo[G_CAP]
    min_step = geo[G_STEP]
    nmax = rec_t.shape[0]
    nrec = 0
    ta = t0
    fa = field(prim, blend, cand, ncand, flag, dv, ox + ta * dx, oy + ta * dy, oz + ta * dz)
    if fa <= 0.0:
        return ta, 0
    tb = ta
    fb = fa
    found = False
    omega = 1.6  # over-relaxed sphere tracing (Keinert et al. 2014), back to 1 where balls stop overlapping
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
        fb = field(prim, blend, cand, ncand, flag, dv, ox + tb * dx, oy + tb * dy, oz + tb * dz)
        if omega > 1.0 and tb - ta > base and (fb <= 0.0 or (fb if fb < cap else cap) / lip < tb - ta - base):
            # the relaxed step left the proven-free ball: step again to its border, unrelaxed
            omega = 1.0
            tb = ta + base
            fb = field(prim, blend, cand, ncand, flag, dv, ox + tb * dx, oy + tb * dy, oz + tb * dz)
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
        fr = field(prim, blend, cand, ncand, flag, dv, ox + tr * dx, oy + tr * dy, oz + tr * dz)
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


@njit(cache=True, nogil=True, fastmath=False)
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


@njit(cache=True, nogil=True, fastmath=False)
def cast(prim, blend, geo, cand, flag, dv, ox, oy, oz, dx, dy, dz, tmin, tmax, tol, any_hit):
    """Ray cast against the body (|d| = 1): (t or −1, ncand); cand/flag keep the ray's candidates."""
    ncand, t0, t1, lip = ray_candidates(prim, blend, geo, ox, oy, oz, dx, dy, dz, tmin, tmax, cand, flag)
    if ncand == 0:
        return -1.0, 0
    none = np.empty(0)
    t, _ = march(prim, blend, geo, cand, ncand, flag, dv, lip, ox, oy, oz, dx, dy, dz, t0, t1, tol, any_hit, none, none)
    return t, ncand


@njit(cache=True, nogil=True, fastmath=False)
def cast_record(prim, blend, geo, cand, flag, dv, ox, oy, oz, dx, dy, dz, tmin, tmax, tol, rec_t, rec_r):
    """:func:`cast` that records its proven-free balls: (t, ncand, records)."""
    ncand, t0, t1, lip = ray_candidates(prim, blend, geo, ox, oy, oz, dx, dy, dz, tmin, tmax, cand, flag)
    if ncand == 0:
        return -1.0, 0, 0
    t, nrec = march(
        prim, blend, geo, cand, ncand, flag, dv, lip, ox, oy, oz, dx, dy, dz, t0, t1, tol, False, rec_t, rec_r
    )
    return t, ncand, nrec


@njit(cache=True, nogil=True, fastmath=False)
def cast_guided(prim, blend, geo, cand, flag, dv, ox, oy, oz, dx, dy, dz, tmin, tmax, tol, rec_t, rec_r, nrec, eps):
    """:func:`cast` for a ray from the origin of a recorded ray (:func:`cast_record`) at direction difference
    ``eps``: it starts marching where the record proves it free (:func:`guided_start`); same result."""
    ncand, t0, t1, lip = ray_candidates(prim, blend, geo, ox, oy, oz, dx, dy, dz, tmin, tmax, cand, flag)
    if ncand == 0:
        return -1.0, 0
    if nrec > 0 and t0 >= rec_t[0]:
        tg = guided_start(rec_t, rec_r, nrec, eps)
        if tg > t0:
            t0 = tg
    none = np.empty(0)
    t, _ = march(prim, blend, geo, cand, ncand, flag, dv, lip, ox, oy, oz, dx, dy, dz, t0, t1, tol, False, none, none)
    return t, ncand


@njit(cache=True, nogil=True, fastmath=False)
def gradient(prim, blend, cand, ncand, flag, dv, x, y, z):
    """Unit outward normal ∇F/|∇F| by central differences (step 1e-4 mm)."""
    e = 1e-4
    gx = field(prim, blend, cand, ncand, flag, dv, x + e, y, z) - field(prim, blend, cand, ncand, flag, dv, x - e, y, z)
    gy = field(prim, blend, cand, ncand, flag, dv, x, y + e, z) - field(prim, blend, cand, ncand, flag, dv, x, y - e, z)
    gz = field(prim, blend, cand, ncand, flag, dv, x, y, z + e) - field(prim, blend, cand, ncand, flag, dv, x, y, z - e)
    g = np.sqrt(gx * gx + gy * gy + gz * gz)
    if g == 0.0:
        return 0.0, 0.0, 1.0
    return gx / g, gy / g, gz / g


@njit(cache=True, nogil=True, fastmath=False)
def to_rest(prim, i, x, y, z):
    """M_i(X): the rest-pose point of part i's bone at the world point X."""
    return (
        prim[i, P_RT] * x + prim[i, P_RT + 1] * y + prim[i, P_RT + 2] * z + prim[i, P_T],
        prim[i, P_RT + 3] * x + prim[i, P_RT + 4] * y + prim[i, P_RT + 5] * z + prim[i, P_T + 1],
        prim[i, P_RT + 6] * x + prim[i, P_RT + 7] * y + prim[i, P_RT + 8] * z + prim[i, P_T + 2],
    )


@njit(cache=True, nogil=True, fastmath=False)
def material(prim, w, x, y, z):
    """(mx, my, mz, dominant part, its weight): Σ_i w_i M_i(X) for the weights of :func:`field_weights`."""
    mx = 0.0
    my = 0.0
    mz = 0.0
    best = -1
    wb = -1.0
    for i in range(prim.shape[0]):
        if w[i] <= 0.0:
            continue
        ax, ay, az = to_rest(prim, i, x, y, z)
        mx += w[i] * ax
        my += w[i] * ay
        mz += w[i] * az
        if w[i] > wb:
            wb = w[i]
            best = i
    return mx, my, mz, best, wb


# --- many points (Python API) ---------------------------------------------------------------------


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def field_many(prim, blend, pts):
    n = pts.shape[0]
    f = np.empty(n)
    for i in prange(n):
        cand = np.empty(MAX_PRIMS, dtype=np.int64)
        flag = np.empty(MAX_PRIMS, dtype=np.int64)
        dv = np.empty(MAX_PRIMS)
        nc = all_candidates(prim, cand, flag)
        f[i] = field(prim, blend, cand, nc, flag, dv, pts[i, 0], pts[i, 1], pts[i, 2])
    return f


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def weights_many(prim, blend, pts):
    """(F (n,), part weights (n, n_parts)) at world points."""
    n = pts.shape[0]
    f = np.empty(n)
    w = np.zeros((n, prim.shape[0]))
    for i in prange(n):
        cand = np.empty(MAX_PRIMS, dtype=np.int64)
        flag = np.empty(MAX_PRIMS, dtype=np.int64)
        dv = np.empty(MAX_PRIMS)
        wi = np.empty(MAX_PRIMS)
        nc = all_candidates(prim, cand, flag)
        f[i] = field_weights(prim, blend, cand, nc, flag, dv, wi, pts[i, 0], pts[i, 1], pts[i, 2])
        for k in range(prim.shape[0]):
            w[i, k] = wi[k]
    return f, w


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def part_distances_many(prim, pts):
    n = pts.shape[0]
    out = np.empty((n, prim.shape[0]))
    for i in prange(n):
        for k in range(prim.shape[0]):
            out[i, k] = part_distance(prim, k, pts[i, 0], pts[i, 1], pts[i, 2])
    return out


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def normals_many(prim, blend, pts):
    n = pts.shape[0]
    out = np.empty((n, 3))
    for i in prange(n):
        cand = np.empty(MAX_PRIMS, dtype=np.int64)
        flag = np.empty(MAX_PRIMS, dtype=np.int64)
        dv = np.empty(MAX_PRIMS)
        nc = all_candidates(prim, cand, flag)
        out[i, 0], out[i, 1], out[i, 2] = gradient(prim, blend, cand, nc, flag, dv, pts[i, 0], pts[i, 1], pts[i, 2])
    return out


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def material_many(prim, blend, pts):
    """Material points (n, 3), the dominant part (n,) and its weight (n,) at surface points."""
    n = pts.shape[0]
    m = np.empty((n, 3))
    part = np.empty(n, dtype=np.int64)
    wd = np.empty(n)
    for i in prange(n):
        cand = np.empty(MAX_PRIMS, dtype=np.int64)
        flag = np.empty(MAX_PRIMS, dtype=np.int64)
        dv = np.empty(MAX_PRIMS)
        w = np.empty(MAX_PRIMS)
        nc = all_candidates(prim, cand, flag)
        x, y, z = pts[i, 0], pts[i, 1], pts[i, 2]
        field_weights(prim, blend, cand, nc, flag, dv, w, x, y, z)
        m[i, 0], m[i, 1], m[i, 2], part[i], wd[i] = material(prim, w, x, y, z)
    return m, part, wd


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def intersect_many(prim, blend, geo, origins, dirs, tmin, tmax, tol, any_hit):
    n = origins.shape[0]
    out = np.empty(n)
    for i in prange(n):
        cand = np.empty(MAX_PRIMS, dtype=np.int64)
        flag = np.empty(MAX_PRIMS, dtype=np.int64)
        dv = np.empty(MAX_PRIMS)
        t, _ = cast(
            prim,
            blend,
            geo,
            cand,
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


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def unblocked_many(prim, blend, geo, pts, nrm, centre, eps):
    """True where the segment from surface point i (pushed ``eps`` along its normal) to ``centre`` is free."""
    n = pts.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    for i in prange(n):
        cand = np.empty(MAX_PRIMS, dtype=np.int64)
        flag = np.empty(MAX_PRIMS, dtype=np.int64)
        dv = np.empty(MAX_PRIMS)
        ox = pts[i, 0] + eps * nrm[i, 0]
        oy = pts[i, 1] + eps * nrm[i, 1]
        oz = pts[i, 2] + eps * nrm[i, 2]
        dx = centre[0] - ox
        dy = centre[1] - oy
        dz = centre[2] - oz
        d = np.sqrt(dx * dx + dy * dy + dz * dz)
        t, _ = cast(prim, blend, geo, cand, flag, dv, ox, oy, oz, dx / d, dy / d, dz / d, 0.0, d, 1e-6, True)
        out[i] = t < 0.0
    return out


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def guided_pairs(prim, blend, geo, origin, ref_dirs, dirs, tmax):
    """Test helper: (t guided by the reference ray, t cast plainly) for ray pairs from one origin."""
    n = dirs.shape[0]
    tg = np.empty(n)
    tp = np.empty(n)
    for i in prange(n):
        cand = np.empty(MAX_PRIMS, dtype=np.int64)
        flag = np.empty(MAX_PRIMS, dtype=np.int64)
        dv = np.empty(MAX_PRIMS)
        rec_t = np.empty(256)
        rec_r = np.empty(256)
        ox, oy, oz = origin[0], origin[1], origin[2]
        rx, ry, rz = ref_dirs[i, 0], ref_dirs[i, 1], ref_dirs[i, 2]
        ex, ey, ez = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        _, _, nrec = cast_record(
            prim, blend, geo, cand, flag, dv, ox, oy, oz, rx, ry, rz, 0.0, tmax, 1e-7, rec_t, rec_r
        )
        eps = np.sqrt((ex - rx) ** 2 + (ey - ry) ** 2 + (ez - rz) ** 2)
        tg[i], _ = cast_guided(
            prim, blend, geo, cand, flag, dv, ox, oy, oz, ex, ey, ez, 0.0, tmax, 1e-7, rec_t, rec_r, nrec, eps
        )
        tp[i], _ = cast(prim, blend, geo, cand, flag, dv, ox, oy, oz, ex, ey, ez, 0.0, tmax, 1e-7, False)
    return tg, tp
