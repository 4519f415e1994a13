"""Dense region growing from seed points (thesis 4.2.3, summarised in 8.1.2; Pan 2009 reliability guided).

The template points form a regular grid of ``pixel_shift`` pixels inside the ROI. From each seed the
correspondences grow through its Voronoi region by horizontal and vertical shifts: a new grid node
starts from its matched neighbour's parameters (position predicted by the neighbour's affine, same
a1 a2 b1 b2, rs rt; epipolar line at the neighbour's depth), and the best-quality points (smallest
LSM σ of the matched position) are expanded first (a binary min-heap per region). The regions grow in
parallel threads (the numba kernel releases the GIL; regions share no node). Table C.1 logic per search image
(docs/matching.md):

- displacement from the prediction ≤ ``no_search_shift·pixel_shift`` [px]: accepted;
- up to ``search_shift·pixel_shift``: verified by a second LSM with the bigger patch from the same
  start; kept only if both agree within ``max x,y small`` [px];
- larger, or LSM rejected: with ``bigger patch`` the point is matched again with the bigger patch.

A search image in which the neighbour was not matched is started from the geometry instead (the
template ray at the neighbour's depth projected into it), so an image lost in one place comes back.

``close the gaps``: afterwards one sequential heap, seeded with every matched node next to an
unmatched one, grows across region borders (each node gets ``max_tries`` attempts in all).
The work is done in chunks so that a callback can draw partial results (real-time view).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numba import literally, njit

from dapuzzo_nb.camera import kernels as CK
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching import lsm_kernels as K
from dapuzzo_nb.matching import lsm_quadratic as Q
from dapuzzo_nb.matching.lsm_quadratic import KIND_AFFINE, KIND_QUADRATIC_FORWARD, KIND_QUADRATIC_IC

#: node states of :attr:`GrowResult.node_status` besides the LSM status codes (0 = matched)
NODE_OUTSIDE = -2  # not a grid node of the ROI
NODE_UNTRIED = -1  # in the ROI, never reached
ST_NO_PARENT = 12  # (SEARCH_FAILED) the neighbour was not matched in this search image

# per-node flags in the control vector
C_NS, C_S, C_SMALL, C_BIG, C_MINOK, C_MAXTRY, C_HASCAM, C_RESTRICT, C_MINZNCC = 0, 1, 2, 3, 4, 5, 6, 7, 8
N_CTRL = 9


@njit(cache=True, nogil=True)
def _ray(cam, u, v):
    return CK.pixel_to_ray_point(cam, u, v, 1e-4)


@njit(cache=True, nogil=True)
def _depth(tcam, scam, tu, tv, su, sv):
    """Distance [mm] along the template ray of the midpoint of the two rays (NaN if parallel)."""
    d1x, d1y, d1z = _ray(tcam, tu, tv)
    d2x, d2y, d2z = _ray(scam, su, sv)
    wx = tcam[CK.P_X0] - scam[CK.P_X0]
    wy = tcam[CK.P_X0 + 1] - scam[CK.P_X0 + 1]
    wz = tcam[CK.P_X0 + 2] - scam[CK.P_X0 + 2]
    b = d1x * d2x + d1y * d2y + d1z * d2z
    d = d1x * wx + d1y * wy + d1z * wz
    e = d2x * wx + d2y * wy + d2z * wz
    den = 1.0 - b * b
    if den < 1e-12:
        return np.nan
    t = (b * e - d) / den
    if t <= 0.0:
        return np.nan
    return t


@njit(cache=True, nogil=True)
def _epi_line(tcam, scam, tu, tv, t, epi):
    """Local epipolar line (u, v, du, dv) in the search image at depth t [mm] along the template ray."""
    if not np.isfinite(t):
        return False
    dx, dy, dz = _ray(tcam, tu, tv)
    cx, cy, cz = tcam[CK.P_X0], tcam[CK.P_X0 + 1], tcam[CK.P_X0 + 2]
    u1, v1 = CK.project_point(scam, cx + t * dx, cy + t * dy, cz + t * dz)
    t2 = t * 1.002
    u2, v2 = CK.project_point(scam, cx + t2 * dx, cy + t2 * dy, cz + t2 * dz)
    du = u2 - u1
    dv = v2 - v1
    n = np.sqrt(du * du + dv * dv)
    if not (np.isfinite(n) and n > 1e-9):
        return False
    epi[0] = u1
    epi[1] = v1
    epi[2] = du / n
    epi[3] = dv / n
    return True


@njit(cache=True, nogil=True)
def _inside_real(out, w, h, hx, hy):
    """The matched (affine) search patch lies inside the real image size (w, h) (padded stacks)."""
    a0 = out[K.OUT_A0]
    a1 = out[K.OUT_A0 + 1]
    a2 = out[K.OUT_A0 + 2]
    b0 = out[K.OUT_A0 + 3]
    b1 = out[K.OUT_A0 + 4]
    b2 = out[K.OUT_A0 + 5]
    ru = abs(a1) * hx + abs(a2) * hy + 1.0
    rv = abs(b1) * hx + abs(b2) * hy + 1.0
    return a0 - ru >= 0.0 and b0 - rv >= 0.0 and a0 + ru <= w - 1.0 and b0 + rv <= h - 1.0


@njit(cache=True, nogil=True)
def _predict(pout, pq, dx, dy, init, iq):
    """The parent's warp (affine ``pout``, quadratic terms ``pq`` a3 a4 a5 b3 b4 b5) re-centred on the
    child at template offset (dx, dy) [px]: start ``init`` (a0 a1 a2 b0 b1 b2 rs rt) and ``iq``."""
    a0 = pout[K.OUT_A0]
    a1 = pout[K.OUT_A0 + 1]
    a2 = pout[K.OUT_A0 + 2]
    b0 = pout[K.OUT_A0 + 3]
    b1 = pout[K.OUT_A0 + 4]
    b2 = pout[K.OUT_A0 + 5]
    a3, a4, a5, b3, b4, b5 = pq[0], pq[1], pq[2], pq[3], pq[4], pq[5]
    if not (
        np.isfinite(a3)
        and np.isfinite(a4)
        and np.isfinite(a5)
        and np.isfinite(b3)
        and np.isfinite(b4)
        and np.isfinite(b5)
    ):
        a3 = a4 = a5 = b3 = b4 = b5 = 0.0
    init[0] = a0 + a1 * dx + a2 * dy + a3 * dx * dx + a4 * dx * dy + a5 * dy * dy
    init[1] = a1 + 2.0 * a3 * dx + a4 * dy
    init[2] = a2 + a4 * dx + 2.0 * a5 * dy
    init[3] = b0 + b1 * dx + b2 * dy + b3 * dx * dx + b4 * dx * dy + b5 * dy * dy
    init[4] = b1 + 2.0 * b3 * dx + b4 * dy
    init[5] = b2 + b4 * dx + 2.0 * b5 * dy
    init[6] = pout[K.OUT_RS]
    init[7] = pout[K.OUT_RT]
    iq[0] = a3
    iq[1] = a4
    iq[2] = a5
    iq[3] = b3
    iq[4] = b4
    iq[5] = b5


@njit(cache=True, nogil=True)
def _predict_depth(tcam, scam, tu, tv, t, init):
    """Start from the geometry when the neighbour was not matched in this image: the template ray at
    the neighbour's depth t [mm] projected into the search camera, affine from the projections of the
    rays through (tu+1, tv) and (tu, tv+1) at the same distance; rs = 0, rt = 1."""
    if not np.isfinite(t):
        return False
    cx, cy, cz = tcam[CK.P_X0], tcam[CK.P_X0 + 1], tcam[CK.P_X0 + 2]
    d0x, d0y, d0z = _ray(tcam, tu, tv)
    d1x, d1y, d1z = _ray(tcam, tu + 1.0, tv)
    d2x, d2y, d2z = _ray(tcam, tu, tv + 1.0)
    u0, v0 = CK.project_point(scam, cx + t * d0x, cy + t * d0y, cz + t * d0z)
    u1, v1 = CK.project_point(scam, cx + t * d1x, cy + t * d1y, cz + t * d1z)
    u2, v2 = CK.project_point(scam, cx + t * d2x, cy + t * d2y, cz + t * d2z)
    if not (
        np.isfinite(u0)
        and np.isfinite(u1)
        and np.isfinite(u2)
        and np.isfinite(v0)
        and np.isfinite(v1)
        and np.isfinite(v2)
    ):
        return False
    init[0] = u0
    init[1] = u1 - u0
    init[2] = u2 - u0
    init[3] = v0
    init[4] = v1 - v0
    init[5] = v2 - v0
    init[6] = 0.0
    init[7] = 1.0
    return True


@njit(cache=True, nogil=True)
def _prediction_zncc(tmpl, srch, tu, tv, init, hx, hy, mode):
    """ZNCC of the template patch at (tu, tv) [px] and the search patch under the affine start ``init``
    (−2 if that patch leaves the search image): a cheap check of a geometric start before LSM."""
    lo, hi = K.interp_margin(mode)
    if not K._patch_inside(srch, init[0], init[1], init[2], init[3], init[4], init[5], hx, hy, lo, hi):
        return -2.0
    n = (2 * hx + 1) * (2 * hy + 1)
    sf = 0.0
    sg = 0.0
    sff = 0.0
    sgg = 0.0
    sfg = 0.0
    for i in range(-hy, hy + 1):
        for j in range(-hx, hx + 1):
            f = K.sample(tmpl, tu + j, tv + i, mode)
            g = K.sample(srch, init[0] + init[1] * j + init[2] * i, init[3] + init[4] * j + init[5] * i, mode)
            sf += f
            sg += g
            sff += f * f
            sgg += g * g
            sfg += f * g
    df = sff - sf * sf / n
    dg = sgg - sg * sg / n
    if df <= 0.0 or dg <= 0.0:
        return 0.0
    return (sfg - sf * sg / n) / np.sqrt(df * dg)


@njit(cache=True, nogil=True, inline="always")
def match_node(
    kind,
    tmpl,
    srch,
    sizes,
    cams,
    tu,
    tv,
    pout,
    pquad,
    pdepth,
    dx,
    dy,
    cfgs,
    ctrl,
    out,
    quad,
    ws,
    ws_big,
    tmp,
    tmpq,
    init,
    iq,
    epi,
):
    """LSM of one template point (tu, tv) [px] in every search image with kernel ``kind`` (compile-time constant,
    :data:`dapuzzo_nb.matching.lsm_quadratic.KIND_QUADRATIC_IC` etc.), started from the parent's results
    ``pout`` (k, N_OUT) and quadratic terms ``pquad`` (k, 6) at offset (dx, dy) [px]; fills ``out`` (k, N_OUT)
    and ``quad`` (k, 6); returns the number of accepted search images (images after a failure that leaves
    fewer than ctrl[C_MINOK] reachable are not tried: status SEARCH_FAILED). The template side (patch,
    Hessian) is computed once per patch size and shared by all search images. cfgs (4, N_CFG): normal,
    bigger, normal without / bigger without epipolar line."""
    k = srch.shape[0]
    n_ok = 0
    has_cam = ctrl[C_HASCAM] > 0.5
    hxb = cfgs[1, K.CFG_HALF_X]
    hyb = cfgs[1, K.CFG_HALF_Y]
    min_ok = int(ctrl[C_MINOK])
    st_norm = -1  # template side of the normal / bigger patch: -1 = not prepared yet
    st_big = -1
    for j in range(k):
        o = out[j]
        oq = quad[j]
        if n_ok + (k - j) < min_ok:
            # the node cannot reach min_ok any more: the remaining images are not tried
            Q.fail_out(o, oq, ST_NO_PARENT)
            continue
        parent_ok = pout[j, K.OUT_STATUS] == 0.0
        if parent_ok:
            _predict(pout[j], pquad[j], dx, dy, init, iq)
        elif has_cam and _predict_depth(cams[0], cams[j + 1], tu, tv, pdepth, init):
            for q in range(6):
                iq[q] = 0.0
            # the image was lost at the parent (occlusion, oblique view): LSM only if the geometric start
            # correlates (most such starts fail after many iterations otherwise)
            zc = _prediction_zncc(
                tmpl,
                srch[j],
                tu,
                tv,
                init,
                int(cfgs[0, K.CFG_HALF_X]),
                int(cfgs[0, K.CFG_HALF_Y]),
                int(cfgs[0, K.CFG_INTERP]),
            )
            if zc < ctrl[C_MINZNCC]:
                Q.fail_out(o, oq, K.ST_LEFT_IMAGE if zc < -1.5 else K.ST_ZNCC)
                continue
        else:
            Q.fail_out(o, oq, ST_NO_PARENT)
            continue
        use_epi = False
        if has_cam:
            use_epi = _epi_line(cams[0], cams[j + 1], tu, tv, pdepth, epi)
        c_norm = cfgs[0] if use_epi else cfgs[2]
        c_big = cfgs[1] if use_epi else cfgs[3]
        w = sizes[j, 0]
        h = sizes[j, 1]
        if st_norm < 0:
            st_norm = Q.lsm_template(kind, tmpl, tu, tv, c_norm, ws)
        if st_norm != 0:
            Q.fail_out(o, oq, st_norm)
            st = st_norm
        else:
            st = Q.lsm_match(kind, tmpl, srch[j], tu, tv, init, iq, c_norm, epi, o, oq, ws)
        if st == 0 and not _inside_real(o, w, h, hxb, hyb):
            st = K.ST_LEFT_IMAGE
        if st == 0:
            d = max(abs(o[K.OUT_SHIFT_U]), abs(o[K.OUT_SHIFT_V]))
            if d > ctrl[C_S]:
                st = K.ST_SHIFT
            elif d > ctrl[C_NS]:
                # verification with the bigger patch from the same start
                if st_big < 0:
                    st_big = Q.lsm_template(kind, tmpl, tu, tv, c_big, ws_big)
                st2 = st_big
                if st2 == 0:
                    st2 = Q.lsm_match(kind, tmpl, srch[j], tu, tv, init, iq, c_big, epi, tmp, tmpq, ws_big)
                if st2 != 0 or max(abs(tmp[K.OUT_U] - o[K.OUT_U]), abs(tmp[K.OUT_V] - o[K.OUT_V])) > ctrl[C_SMALL]:
                    st = K.ST_SHIFT
        # bigger-patch retry only where the parent matched this image (not in its occluded / failed areas)
        if st != 0 and ctrl[C_BIG] > 0.5 and parent_ok:
            if st_big < 0:
                st_big = Q.lsm_template(kind, tmpl, tu, tv, c_big, ws_big)
            if st_big != 0:
                Q.fail_out(o, oq, st_big)
                st = st_big
            else:
                st = Q.lsm_match(kind, tmpl, srch[j], tu, tv, init, iq, c_big, epi, o, oq, ws_big)
            if st == 0 and not _inside_real(o, w, h, hxb, hyb):
                st = K.ST_LEFT_IMAGE
            if st == 0 and max(abs(o[K.OUT_SHIFT_U]), abs(o[K.OUT_SHIFT_V])) > ctrl[C_S]:
                st = K.ST_SHIFT
        o[K.OUT_STATUS] = st
        if st == 0:
            n_ok += 1
    return n_ok


@njit(cache=True, nogil=True)
def node_cost(out):
    """Quality key of a matched node: mean σ of the matched positions [px] over its accepted images."""
    s = 0.0
    m = 0
    for j in range(out.shape[0]):
        if out[j, K.OUT_STATUS] == 0.0:
            s += np.sqrt(out[j, K.OUT_SIGMA_U] ** 2 + out[j, K.OUT_SIGMA_V] ** 2)
            m += 1
    return s / m if m > 0 else np.inf


@njit(cache=True, nogil=True)
def node_depth(cams, tu, tv, out):
    for j in range(out.shape[0]):
        if out[j, K.OUT_STATUS] == 0.0:
            return _depth(cams[0], cams[j + 1], tu, tv, out[j, K.OUT_U], out[j, K.OUT_V])
    return np.nan


@njit(cache=True, nogil=True)
def _heap_push(hc, hn, hp, off, size, cap, cost, node, parent):
    i = size
    if i >= cap:
        return size
    while i > 0:
        p = (i - 1) // 2
        if hc[off + p] <= cost:
            break
        hc[off + i] = hc[off + p]
        hn[off + i] = hn[off + p]
        hp[off + i] = hp[off + p]
        i = p
    hc[off + i] = cost
    hn[off + i] = node
    hp[off + i] = parent
    return size + 1


@njit(cache=True, nogil=True)
def _heap_pop(hc, hn, hp, off, size):
    """Remove the minimum (returned by the caller from index off before the call); returns the new size."""
    size -= 1
    if size <= 0:
        return 0
    c = hc[off + size]
    nd = hn[off + size]
    pa = hp[off + size]
    i = 0
    while True:
        l = 2 * i + 1
        if l >= size:
            break
        r = l + 1
        m = l
        if r < size and hc[off + r] < hc[off + l]:
            m = r
        if hc[off + m] >= c:
            break
        hc[off + i] = hc[off + m]
        hn[off + i] = hn[off + m]
        hp[off + i] = hp[off + m]
        i = m
    hc[off + i] = c
    hn[off + i] = nd
    hp[off + i] = pa
    return size


@njit(cache=True, nogil=True, inline="always")
def _grow_one(
    kind,
    r,
    tmpl,
    srch,
    sizes,
    cams,
    nodes_uv,
    grid_nx,
    grid_ny,
    label,
    status,
    res,
    quad,
    depth,
    tries,
    order,
    chunk_id,
    cfgs,
    ctrl,
    hc,
    hn,
    hp,
    hoff,
    hsize,
    hcap,
    budget,
):
    """Pop up to ``budget`` nodes from heap r; returns the number of LSM node evaluations."""
    k = srch.shape[0]
    hx = int(cfgs[0, K.CFG_HALF_X])
    hy = int(cfgs[0, K.CFG_HALF_Y])
    ws = np.empty(Q.workspace_size_quadratic(max(1, hx), max(1, hy)))
    ws_big = np.empty(
        Q.workspace_size_quadratic(max(1, int(cfgs[1, K.CFG_HALF_X])), max(1, int(cfgs[1, K.CFG_HALF_Y])))
    )
    tmp = np.empty(K.N_OUT)
    tmpq = np.empty(6)
    init = np.empty(8)
    iq = np.zeros(6)
    epi = np.zeros(4)
    n_nodes = grid_nx * grid_ny
    done = 0
    off = hoff[r]
    restrict = ctrl[C_RESTRICT] > 0.5
    min_ok = int(ctrl[C_MINOK])
    max_try = int(ctrl[C_MAXTRY])
    while hsize[r] > 0 and done < budget:
        node = hn[off]
        parent = hp[off]
        hsize[r] = _heap_pop(hc, hn, hp, off, hsize[r])
        if status[node] == 0 or status[node] == NODE_OUTSIDE or tries[node] >= max_try:
            continue
        tries[node] += 1
        tu = nodes_uv[node, 0]
        tv = nodes_uv[node, 1]
        dx = tu - nodes_uv[parent, 0]
        dy = tv - nodes_uv[parent, 1]
        n_ok = match_node(
            kind,
            tmpl,
            srch,
            sizes,
            cams,
            tu,
            tv,
            res[parent],
            quad[parent],
            depth[parent],
            dx,
            dy,
            cfgs,
            ctrl,
            res[node],
            quad[node],
            ws,
            ws_big,
            tmp,
            tmpq,
            init,
            iq,
            epi,
        )
        done += 1
        if n_ok >= min_ok:
            status[node] = 0
            order[node] = chunk_id
            if ctrl[C_HASCAM] > 0.5:
                depth[node] = node_depth(cams, tu, tv, res[node])
            cost = node_cost(res[node])
            iy = node // grid_nx
            ix = node - iy * grid_nx
            for q in range(4):
                jx = ix + (1 if q == 0 else (-1 if q == 1 else 0))
                jy = iy + (1 if q == 2 else (-1 if q == 3 else 0))
                if jx < 0 or jy < 0 or jx >= grid_nx or jy >= grid_ny:
                    continue
                child = jy * grid_nx + jx
                if status[child] == 0 or status[child] == NODE_OUTSIDE or tries[child] >= max_try:
                    continue
                if restrict and label[child] != label[node]:
                    continue
                hsize[r] = _heap_push(hc, hn, hp, off, hsize[r], hcap[r], cost, child, node)
        else:
            # keep the first failing image's status as the node's status
            st = -1
            for j in range(k):
                s = int(res[node, j, K.OUT_STATUS])
                if s != 0 and st < 0:
                    st = s
            status[node] = st if st > 0 else 1
    if n_nodes < 0:
        return -1
    return done


# one small entry per kernel kind, the kind a compile-time constant: only the kernel in use is compiled
# (numba.literally of an argument would cost a dispatch retry on every call)
@njit(cache=True, nogil=True)
def _grow_quadratic_ic(
    r,
    tmpl,
    srch,
    sizes,
    cams,
    nodes_uv,
    grid_nx,
    grid_ny,
    label,
    status,
    res,
    quad,
    depth,
    tries,
    order,
    chunk_id,
    cfgs,
    ctrl,
    hc,
    hn,
    hp,
    hoff,
    hsize,
    hcap,
    budget,
):
    return _grow_one(
        literally(KIND_QUADRATIC_IC),
        r,
        tmpl,
        srch,
        sizes,
        cams,
        nodes_uv,
        grid_nx,
        grid_ny,
        label,
        status,
        res,
        quad,
        depth,
        tries,
        order,
        chunk_id,
        cfgs,
        ctrl,
        hc,
        hn,
        hp,
        hoff,
        hsize,
        hcap,
        budget,
    )


@njit(cache=True, nogil=True)
def _grow_quadratic_forward(
    r,
    tmpl,
    srch,
    sizes,
    cams,
    nodes_uv,
    grid_nx,
    grid_ny,
    label,
    status,
    res,
    quad,
    depth,
    tries,
    order,
    chunk_id,
    cfgs,
    ctrl,
    hc,
    hn,
    hp,
    hoff,
    hsize,
    hcap,
    budget,
):
    return _grow_one(
        literally(KIND_QUADRATIC_FORWARD),
        r,
        tmpl,
        srch,
        sizes,
        cams,
        nodes_uv,
        grid_nx,
        grid_ny,
        label,
        status,
        res,
        quad,
        depth,
        tries,
        order,
        chunk_id,
        cfgs,
        ctrl,
        hc,
        hn,
        hp,
        hoff,
        hsize,
        hcap,
        budget,
    )


@njit(cache=True, nogil=True)
def _grow_affine(
    r,
    tmpl,
    srch,
    sizes,
    cams,
    nodes_uv,
    grid_nx,
    grid_ny,
    label,
    status,
    res,
    quad,
    depth,
    tries,
    order,
    chunk_id,
    cfgs,
    ctrl,
    hc,
    hn,
    hp,
    hoff,
    hsize,
    hcap,
    budget,
):
    return _grow_one(
        literally(KIND_AFFINE),
        r,
        tmpl,
        srch,
        sizes,
        cams,
        nodes_uv,
        grid_nx,
        grid_ny,
        label,
        status,
        res,
        quad,
        depth,
        tries,
        order,
        chunk_id,
        cfgs,
        ctrl,
        hc,
        hn,
        hp,
        hoff,
        hsize,
        hcap,
        budget,
    )


#: kernel kind → growing entry (pops up to ``budget`` nodes from heap r; returns the node evaluations)
GROW_REGION = {
    KIND_QUADRATIC_IC: _grow_quadratic_ic,
    KIND_QUADRATIC_FORWARD: _grow_quadratic_forward,
    KIND_AFFINE: _grow_affine,
}


@njit(cache=True, nogil=True)
def _gap_heap(status, tries, res, grid_nx, grid_ny, max_try, hc, hn, hp, cap):
    """Push (node ← matched neighbour) for every unmatched ROI node next to a matched one."""
    size = 0
    for node in range(grid_nx * grid_ny):
        if status[node] == 0 or status[node] == NODE_OUTSIDE or tries[node] >= max_try:
            continue
        iy = node // grid_nx
        ix = node - iy * grid_nx
        for q in range(4):
            jx = ix + (1 if q == 0 else (-1 if q == 1 else 0))
            jy = iy + (1 if q == 2 else (-1 if q == 3 else 0))
            if jx < 0 or jy < 0 or jx >= grid_nx or jy >= grid_ny:
                continue
            nb = jy * grid_nx + jx
            if status[nb] == 0:
                size = _heap_push(hc, hn, hp, 0, size, cap, node_cost(res[nb]), node, nb)
    return size


@dataclass(frozen=True)
class GrowResult:
    """The dense grid after growing.

    grid_u (nx,), grid_v (ny,) template pixel coordinates of the grid columns / rows [px];
    status (ny, nx) int: 0 matched, ``NODE_OUTSIDE`` (-2), ``NODE_UNTRIED`` (-1), else the LSM status
    code that failed; out (ny, nx, k, N_OUT) the LSM output per search image (layout docs/lsm.md);
    region (ny, nx) Voronoi label (seed index); order (ny, nx) chunk in which the node was matched
    (-1: never); depth_mm (ny, nx) distance along the template ray (NaN without cameras);
    evaluations: number of node evaluations (each: one LSM per search image, plus retries).
    """

    grid_u: np.ndarray
    grid_v: np.ndarray
    status: np.ndarray
    out: np.ndarray
    region: np.ndarray
    order: np.ndarray
    depth_mm: np.ndarray
    evaluations: int

    @property
    def matched(self) -> np.ndarray:
        return self.status == 0

    @property
    def template_points(self) -> np.ndarray:
        """(m, 2) template pixels of the matched nodes (row-major)."""
        vv, uu = np.nonzero(self.matched)
        return np.c_[self.grid_u[uu], self.grid_v[vv]]


def _cfgs(params, interpolation_code=None) -> np.ndarray:
    interp = params.interpolation
    c = np.zeros((4, K.N_CFG))
    c[0] = params.lsm_params(False).config(interp)
    c[1] = params.lsm_params(True).config(interp)
    c[:2, Q.CFG_WARP_ORDER] = 2.0 if params.warp == "quadratic" else 1.0
    c[2] = c[0]
    c[3] = c[1]
    c[2, K.CFG_EPI_WEIGHT] = 0.0
    c[3, K.CFG_EPI_WEIGHT] = 0.0
    return c


def grow(
    template,
    search,
    sizes,
    cams_packed,
    seeds_uv,
    seeds_out,
    seeds_depth,
    roi_mask,
    params,
    *,
    has_cameras: bool,
    min_images: int = 1,
    max_tries: int = 2,
    chunk_nodes: int = 4000,
    callback=None,
    seeds_quadratic=None,
    geometric_start_zncc: float = 0.6,
) -> GrowResult:
    """Grow dense correspondences from matched seeds (low level; :func:`dapuzzo_nb.matching.dense.match_dense` wraps
    it).

    template (h, w) and search (k, H, W) float64 in the kernel's representation (``prepare_image``;
    smaller search images zero-padded, their real sizes (k, 2) in ``sizes``); cams_packed (k+1,
    N_PACKED) template first (zeros without cameras); seeds_uv (ns, 2) template pixels, seeds_out
    (ns, k, N_OUT) their LSM results, seeds_depth (ns,) [mm]; roi_mask (h, w) bool;
    params: :class:`~dapuzzo_nb.matching.presets.DenseParams`. callback(result_so_far, fraction) is
    called after each chunk of about ``chunk_nodes`` evaluations. seeds_quadratic: optional (ns, k, 6)
    quadratic terms a3 a4 a5 b3 b4 b5 of the seeds' LSM (default 0). geometric_start_zncc: a search image
    lost at the parent is tried again from the geometry (parent's depth) only where the ZNCC of that start
    reaches this value (else status ZNCC_LOW).
    """
    params = params.validated()
    tmpl = np.ascontiguousarray(template, dtype=np.float64)
    srch = np.ascontiguousarray(search, dtype=np.float64)
    if srch.ndim != 3 or tmpl.ndim != 2:
        raise InputError("grow: template must be (h, w) and search (k, H, W)")
    k = srch.shape[0]
    h, w = tmpl.shape
    mask = np.asarray(roi_mask, bool)
    if mask.shape != (h, w):
        raise InputError(f"grow: ROI mask shape {mask.shape} differs from the template image {(h, w)}")
    seeds_uv = np.asarray(seeds_uv, float).reshape(-1, 2)
    ns = len(seeds_uv)
    seeds_out = np.ascontiguousarray(seeds_out, dtype=np.float64).reshape(ns, k, K.N_OUT)
    ps = int(params.pixel_shift)
    hb = max(params.patch_size, params.bigger_patch_size) // 2 + 2
    grid_u = np.arange(hb, w - hb, ps, dtype=np.float64)
    grid_v = np.arange(hb, h - hb, ps, dtype=np.float64)
    nx, ny = len(grid_u), len(grid_v)
    if nx == 0 or ny == 0:
        raise InputError(f"grow: template image {w}x{h} too small for patch {params.bigger_patch_size} px")
    gu, gv = np.meshgrid(grid_u, grid_v)
    inroi = mask[gv.astype(int), gu.astype(int)].ravel()
    n_nodes = nx * ny
    nodes_uv = np.zeros((n_nodes + ns, 2))
    nodes_uv[:n_nodes, 0] = gu.ravel()
    nodes_uv[:n_nodes, 1] = gv.ravel()
    nodes_uv[n_nodes:] = seeds_uv
    status = np.where(inroi, NODE_UNTRIED, NODE_OUTSIDE).astype(np.int64)
    status = np.concatenate([status, np.zeros(ns, np.int64)])  # seeds: matched
    res = np.full((n_nodes + ns, k, K.N_OUT), np.nan)
    res[n_nodes:] = seeds_out
    quad = np.zeros((n_nodes + ns, k, 6))
    if seeds_quadratic is not None:
        quad[n_nodes:] = np.nan_to_num(np.asarray(seeds_quadratic, dtype=np.float64).reshape(ns, k, 6))
    grow_region = GROW_REGION[Q.kernel_kind(params.warp)]
    depth = np.full(n_nodes + ns, np.nan)
    depth[n_nodes:] = np.asarray(seeds_depth, float).reshape(ns)
    tries = np.zeros(n_nodes + ns, np.int64)
    order = np.full(n_nodes + ns, -1, np.int64)
    # Voronoi labels of the nodes (nearest seed on the voronoi raster)
    from dapuzzo_nb.matching.roi import voronoi_labels

    lab_img = voronoi_labels(seeds_uv, (w, h), params.voronoi)
    label = np.concatenate([lab_img[gv.astype(int), gu.astype(int)].ravel(), np.arange(ns)]).astype(np.int64)
    counts = np.bincount(label[:n_nodes][inroi], minlength=ns)
    hcap = 4 * counts + 8
    hoff = np.concatenate([[0], np.cumsum(hcap)[:-1]]).astype(np.int64)
    total = int(hcap.sum())
    hc = np.empty(total)
    hn = np.empty(total, np.int64)
    hp = np.empty(total, np.int64)
    hsize = np.zeros(ns, np.int64)
    cost0 = np.array(
        [
            float(
                np.mean(
                    np.hypot(seeds_out[s, :, K.OUT_SIGMA_U], seeds_out[s, :, K.OUT_SIGMA_V])[
                        seeds_out[s, :, K.OUT_STATUS] == 0
                    ]
                )
            )
            if (seeds_out[s, :, K.OUT_STATUS] == 0).any()
            else np.inf
            for s in range(ns)
        ]
    )
    for s in range(ns):
        iu = int(np.clip(np.rint((seeds_uv[s, 0] - grid_u[0]) / ps), 0, nx - 1))
        iv = int(np.clip(np.rint((seeds_uv[s, 1] - grid_v[0]) / ps), 0, ny - 1))
        node = iv * nx + iu
        if not np.isfinite(cost0[s]) or not inroi[node] or label[node] != s:
            continue
        hsize[s] = _heap_push_py(hc, hn, hp, hoff[s], hsize[s], hcap[s], cost0[s], node, n_nodes + s)
    cfgs = _cfgs(params)
    ctrl = np.zeros(N_CTRL)
    ctrl[C_NS] = params.no_search_shift * ps
    ctrl[C_S] = params.search_shift * ps
    ctrl[C_SMALL] = params.max_shift_small
    ctrl[C_BIG] = 1.0 if params.bigger_patch else 0.0
    ctrl[C_MINOK] = max(1, min(int(min_images), k))
    ctrl[C_MAXTRY] = int(max_tries)
    ctrl[C_HASCAM] = 1.0 if has_cameras else 0.0
    ctrl[C_RESTRICT] = 1.0
    ctrl[C_MINZNCC] = float(geometric_start_zncc)
    sizes = np.ascontiguousarray(sizes, dtype=np.float64).reshape(k, 2)
    cams = np.array(cams_packed, dtype=np.float64, order="C")
    cams.setflags(write=False)  # the type of Camera.packed(): the camera kernels compiled for it are reused
    n_in = max(1, int(inroi.sum()))
    evaluations = 0
    chunk = 0
    budget = max(1, int(chunk_nodes) // max(1, ns))

    def snapshot(copy=True):
        return _result(
            grid_u,
            grid_v,
            status[:n_nodes],
            res[:n_nodes],
            label[:n_nodes],
            order[:n_nodes],
            depth[:n_nodes],
            evaluations,
            nx,
            ny,
            k,
            copy,
        )

    def run_region(r, chunk_id, bud, hc_, hn_, hp_, hoff_, hsize_, hcap_):
        return int(
            grow_region(
                r,
                tmpl,
                srch,
                sizes,
                cams,
                nodes_uv,
                nx,
                ny,
                label,
                status,
                res,
                quad,
                depth,
                tries,
                order,
                chunk_id,
                cfgs,
                ctrl,
                hc_,
                hn_,
                hp_,
                hoff_,
                hsize_,
                hcap_,
                bud,
            )
        )

    n_threads = max(1, min(os.cpu_count() or 1, ns))
    with ThreadPoolExecutor(max_workers=n_threads) as pool:
        while hsize.sum() > 0:
            # largest regions first: the two threads finish together (longest-processing-time order)
            active = sorted((int(r) for r in np.nonzero(hsize > 0)[0]), key=lambda r: -counts[r])
            bud = budget if callback else 1 << 60
            # regions share no node: their heaps run in parallel threads (the kernels release the GIL)
            done = pool.map(lambda r, c=chunk, b=bud: run_region(r, c, b, hc, hn, hp, hoff, hsize, hcap), active)
            evaluations += sum(done)
            chunk += 1
            if callback is not None:
                callback(snapshot(), min(1.0, float((status[:n_nodes] >= 0).sum()) / n_in))
    if params.close_the_gaps:
        ctrl[C_RESTRICT] = 0.0
        ctrl[C_MAXTRY] = int(max_tries) + 1
        cap = 5 * n_nodes + 8
        hc2 = np.empty(cap)
        hn2 = np.empty(cap, np.int64)
        hp2 = np.empty(cap, np.int64)
        hs2 = np.array([_gap_heap(status, tries, res, nx, ny, int(ctrl[C_MAXTRY]), hc2, hn2, hp2, cap)], np.int64)
        hoff2 = np.zeros(1, np.int64)
        hcap2 = np.array([cap], np.int64)
        while hs2[0] > 0:
            evaluations += run_region(
                0, chunk, int(chunk_nodes) if callback else 1 << 60, hc2, hn2, hp2, hoff2, hs2, hcap2
            )
            chunk += 1
            if callback is not None:
                callback(snapshot(), min(1.0, float((status[:n_nodes] >= 0).sum()) / n_in))
    return snapshot(copy=False)


def _heap_push_py(hc, hn, hp, off, size, cap, cost, node, parent):
    return int(_heap_push(hc, hn, hp, int(off), int(size), int(cap), float(cost), int(node), int(parent)))


def _result(grid_u, grid_v, status, res, label, order, depth, evaluations, nx, ny, k, copy=True) -> GrowResult:
    """The grid arrays as a GrowResult (``copy=False``: views of the growing's arrays, for the final result)."""

    def c(a):
        return a.copy() if copy else a

    return GrowResult(
        grid_u=grid_u,
        grid_v=grid_v,
        status=c(status.reshape(ny, nx)),
        out=c(res.reshape(ny, nx, k, K.N_OUT)),
        region=c(label.reshape(ny, nx)),
        order=c(order.reshape(ny, nx)),
        depth_mm=c(depth.reshape(ny, nx)),
        evaluations=int(evaluations),
    )


__all__ = ["GrowResult", "grow", "match_node", "NODE_OUTSIDE", "NODE_UNTRIED"]
