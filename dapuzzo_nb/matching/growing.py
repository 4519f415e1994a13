"""Dense region growing from seed points (thesis 4.2.3, summarised in 8.1.2; Pan 2009 reliability guided).

The template points form a regular grid of ``pixel_shift`` pixels inside the ROI. From each seed the
correspondences grow through its Voronoi region by horizontal and vertical shifts: a new grid node
starts from its matched neighbour's parameters (position predicted by the neighbour's warp, same shape and
radiometric parameters; epipolar line at the neighbour's depth), and the best-quality points (smallest LSM σ
of the matched position) are expanded first (a binary min-heap per region). The regions grow in parallel
threads (the numba kernel releases the GIL; regions share no node). Table C.1 logic per search image
(docs/matching.md):

- displacement from the prediction ≤ ``no_search_shift·pixel_shift`` [px]: accepted;
- up to ``search_shift·pixel_shift``: verified by a second LSM with the bigger patch from the same
  start; kept only if both agree within ``max x,y small`` [px];
- larger, or LSM rejected: with ``bigger patch`` the point is matched again with the bigger patch.

A search image in which the neighbour was not matched is started from the geometry instead (the
template ray at the neighbour's depth projected into it), so an image lost in one place comes back.

``close the gaps``: afterwards one sequential heap, seeded with every matched node next to an
unmatched one, grows across region borders (each node gets ``max_tries`` attempts in all).
The work is done in chunks so that a callback can follow the progress (real-time view).
"""

from __future__ import annotations

from collections import namedtuple
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np
from numba import literally, njit

from dapuzzo_nb import status as S
from dapuzzo_nb.camera import kernels as CK
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching import lsm_core as C
from dapuzzo_nb.matching.lsm_core import KIND_AFFINE_FORWARD, KIND_AFFINE_IC, KIND_QUADRATIC_FORWARD, KIND_QUADRATIC_IC
from dapuzzo_nb.matching.lsm_kernels import lsm_match, lsm_template
from dapuzzo_nb.matching.region_heaps import Heaps, heap_pop, heap_push
from dapuzzo_nb.matching.roi import voronoi_labels
from dapuzzo_nb.threads import thread_count

#: control of the growing (numba named tuple): ns / s: "no search shift" / "search shift" [px]; small: "max x,y
#: small" [px]; bigger: retry with the bigger patch; min_ok: search images a node needs; max_try: attempts per
#: node; has_cam: cameras given (epipolar lines, depths, geometric restarts); restrict: stay inside the Voronoi
#: region; min_zncc: ZNCC a geometric restart needs before LSM
GrowControl = namedtuple(
    "GrowControl", ["ns", "s", "small", "bigger", "min_ok", "max_try", "has_cam", "restrict", "min_zncc"]
)
#: the images of one multi-image set: template (h, w), search (k, H, W), sizes (k, 2) real (w, h) of the
#: zero-padded search images, cams (k+1, N_PACKED) template first
Images = namedtuple("Images", ["template", "search", "sizes", "cams"])
#: the grid (arrays shared with Python): nodes_uv (nodes, 2) [px], nx, ny, label (Voronoi region), status,
#: res (nodes, k, N_OUT), depth [mm], tries, order (chunk of the match)
Grid = namedtuple("Grid", ["nodes_uv", "nx", "ny", "label", "status", "res", "depth", "tries", "order"])


@njit(cache=True, nogil=True, fastmath=False)
def _inside_real(out, w, h, hx, hy):
    """The matched (affine part of the) search patch lies inside the real image size (w, h) (padded stacks)."""
    a0 = out[C.OUT_A0]
    a1 = out[C.OUT_A0 + 1]
    a2 = out[C.OUT_A0 + 2]
    b0 = out[C.OUT_A0 + 3]
    b1 = out[C.OUT_A0 + 4]
    b2 = out[C.OUT_A0 + 5]
    ru = abs(a1) * hx + abs(a2) * hy + 1.0
    rv = abs(b1) * hx + abs(b2) * hy + 1.0
    return a0 - ru >= 0.0 and b0 - rv >= 0.0 and a0 + ru <= w - 1.0 and b0 + rv <= h - 1.0


@njit(cache=True, nogil=True, fastmath=False)
def predict(pout, dx, dy, init):
    """The parent's warp (kernel output ``pout``) re-centred on the child at template offset (dx, dy) [px]:
    the start ``init`` (14: a0 a1 a2 b0 b1 b2 rs rt a3 a4 a5 b3 b4 b5)."""
    a0 = pout[C.OUT_A0]
    a1 = pout[C.OUT_A0 + 1]
    a2 = pout[C.OUT_A0 + 2]
    b0 = pout[C.OUT_A0 + 3]
    b1 = pout[C.OUT_A0 + 4]
    b2 = pout[C.OUT_A0 + 5]
    a3, a4, a5 = pout[C.OUT_Q0], pout[C.OUT_Q0 + 1], pout[C.OUT_Q0 + 2]
    b3, b4, b5 = pout[C.OUT_Q0 + 3], pout[C.OUT_Q0 + 4], pout[C.OUT_Q0 + 5]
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
    init[6] = pout[C.OUT_RS]
    init[7] = pout[C.OUT_RT]
    init[8], init[9], init[10], init[11], init[12], init[13] = a3, a4, a5, b3, b4, b5


@njit(cache=True, nogil=True, fastmath=False)
def _predict_depth(tcam, scam, tu, tv, t, init):
    """Start from the geometry when the neighbour was not matched in this image: the template ray at
    the neighbour's depth t [mm] projected into the search camera, affine from the projections of the
    rays through (tu+1, tv) and (tu, tv+1) at the same distance; rs = 0, rt = 1, second order 0."""
    if not np.isfinite(t):
        return False
    cx, cy, cz = tcam[CK.P_X0], tcam[CK.P_X0 + 1], tcam[CK.P_X0 + 2]
    d0x, d0y, d0z = CK.unit_ray(tcam, tu, tv)
    d1x, d1y, d1z = CK.unit_ray(tcam, tu + 1.0, tv)
    d2x, d2y, d2z = CK.unit_ray(tcam, tu, tv + 1.0)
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
    for q in range(8, 14):
        init[q] = 0.0
    return True


@njit(cache=True, nogil=True, fastmath=False)
def _prediction_zncc(tmpl, srch, tu, tv, init, hx, hy, mode):
    """ZNCC of the template patch at (tu, tv) [px] and the search patch under the affine start ``init``
    (−2 if that patch leaves the search image): a cheap check of a geometric start before LSM."""
    lo, hi = C.interp_margin(mode)
    if not C.patch_inside(srch, init[0], init[1], init[2], init[3], init[4], init[5], hx, hy, lo, hi):
        return -2.0
    n = (2 * hx + 1) * (2 * hy + 1)
    sf = 0.0
    sg = 0.0
    sff = 0.0
    sgg = 0.0
    sfg = 0.0
    for i in range(-hy, hy + 1):
        for j in range(-hx, hx + 1):
            f = C.sample(tmpl, tu + j, tv + i, mode)
            g = C.sample(srch, init[0] + init[1] * j + init[2] * i, init[3] + init[4] * j + init[5] * i, mode)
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


@njit(nogil=True, inline="always", fastmath=False)
def match_node(kind, im, tu, tv, pout, pdepth, dx, dy, cfgs, ctrl, out, ws, ws_big, tmp, init, epi):
    """LSM of one template point (tu, tv) [px] in every search image with kernel ``kind`` (a compile-time
    constant ``lsm_core.KIND_*``), started from the parent's results ``pout`` (k, N_OUT) at offset (dx, dy)
    [px]; fills ``out`` (k, N_OUT); returns the number of accepted search images (images after a failure that
    leaves fewer than ctrl.min_ok reachable are not tried: NOT_TRIED). The template side is computed once per
    patch size and shared by all search images. cfgs: the LSM options (normal, bigger, normal / bigger
    without the epipolar line)."""
    k = im.search.shape[0]
    n_ok = 0
    hxb = cfgs[1].half_x
    hyb = cfgs[1].half_y
    st_norm = -1  # template side of the normal / bigger patch: -1 = not prepared yet
    st_big = -1
    for j in range(k):
        o = C.sub_view(out, j)  # no reference counting (lsm_core.sub_view)
        if n_ok + (k - j) < ctrl.min_ok:
            C.fail_out(o, S.NOT_TRIED)  # the node cannot reach min_ok any more
            continue
        parent_ok = pout[j, C.OUT_STATUS] == 0.0
        if parent_ok:
            predict(C.sub_view(pout, j), dx, dy, init)
        elif ctrl.has_cam and _predict_depth(im.cams[0], im.cams[j + 1], tu, tv, pdepth, init):
            # the image was lost at the parent (occlusion, oblique view): LSM only if the geometric start
            # correlates (most such starts fail after many iterations otherwise)
            zc = _prediction_zncc(
                im.template, C.sub_view(im.search, j), tu, tv, init, cfgs[0].half_x, cfgs[0].half_y, cfgs[0].interp
            )
            if zc < ctrl.min_zncc:
                C.fail_out(o, S.LEFT_IMAGE if zc < -1.5 else S.ZNCC_LOW)
                continue
        else:
            C.fail_out(o, S.NO_PARENT)
            continue
        use_epi = False
        if ctrl.has_cam:
            use_epi = CK.epipolar_line_at_depth(im.cams[0], im.cams[j + 1], tu, tv, pdepth, epi)
        c_norm = cfgs[0] if use_epi else cfgs[2]
        c_big = cfgs[1] if use_epi else cfgs[3]
        w = im.sizes[j, 0]
        h = im.sizes[j, 1]
        if st_norm < 0:
            st_norm = lsm_template(kind, im.template, tu, tv, c_norm, ws)
        if st_norm != 0:
            C.fail_out(o, st_norm)
            st = st_norm
        else:
            st = lsm_match(kind, C.sub_view(im.search, j), init, c_norm, epi, o, ws)
        if st == 0 and not _inside_real(o, w, h, c_norm.half_x, c_norm.half_y):
            st = S.LEFT_IMAGE
        if st == 0:
            d = max(abs(o[C.OUT_SHIFT_U]), abs(o[C.OUT_SHIFT_V]))
            if d > ctrl.s:
                st = S.SHIFT_EXCEEDED
            elif d > ctrl.ns:
                # verification with the bigger patch from the same start
                if st_big < 0:
                    st_big = lsm_template(kind, im.template, tu, tv, c_big, ws_big)
                st2 = st_big
                if st2 == 0:
                    st2 = lsm_match(kind, C.sub_view(im.search, j), init, c_big, epi, tmp, ws_big)
                if st2 != 0 or max(abs(tmp[C.OUT_U] - o[C.OUT_U]), abs(tmp[C.OUT_V] - o[C.OUT_V])) > ctrl.small:
                    st = S.SHIFT_EXCEEDED
        # bigger-patch retry only where the parent matched this image (not in its occluded / failed areas)
        if st != 0 and ctrl.bigger and parent_ok:
            if st_big < 0:
                st_big = lsm_template(kind, im.template, tu, tv, c_big, ws_big)
            if st_big != 0:
                C.fail_out(o, st_big)
                st = st_big
            else:
                st = lsm_match(kind, C.sub_view(im.search, j), init, c_big, epi, o, ws_big)
            if st == 0 and not _inside_real(o, w, h, hxb, hyb):
                st = S.LEFT_IMAGE
            if st == 0 and max(abs(o[C.OUT_SHIFT_U]), abs(o[C.OUT_SHIFT_V])) > ctrl.s:
                st = S.SHIFT_EXCEEDED
        o[C.OUT_STATUS] = st
        if st == 0:
            n_ok += 1
    return n_ok


@njit(cache=True, nogil=True, fastmath=False)
def node_cost(out):
    """Quality key of a matched node: mean σ of the matched positions [px] over its accepted images."""
    s = 0.0
    m = 0
    for j in range(out.shape[0]):
        if out[j, C.OUT_STATUS] == 0.0:
            s += np.sqrt(out[j, C.OUT_SIGMA_U] ** 2 + out[j, C.OUT_SIGMA_V] ** 2)
            m += 1
    return s / m if m > 0 else np.inf


@njit(cache=True, nogil=True, fastmath=False)
def node_depth(cams, tu, tv, out):
    for j in range(out.shape[0]):
        if out[j, C.OUT_STATUS] == 0.0:
            return CK.ray_depth(cams[0], cams[j + 1], tu, tv, out[j, C.OUT_U], out[j, C.OUT_V])
    return np.nan


@njit(nogil=True, inline="always", fastmath=False)
def _grow_one(kind, r, im, g, hp, cfgs, ctrl, chunk_id, budget):
    """Pop up to ``budget`` nodes from heap r; returns the number of LSM node evaluations."""
    k = im.search.shape[0]
    ws = np.empty(C.workspace_size(max(1, cfgs[0].half_x), max(1, cfgs[0].half_y)))
    ws_big = np.empty(C.workspace_size(max(1, cfgs[1].half_x), max(1, cfgs[1].half_y)))
    tmp = np.empty(C.N_OUT)
    init = np.empty(14)
    epi = np.zeros(4)
    done = 0
    off = hp.off[r]
    while hp.size[r] > 0 and done < budget:
        node = hp.node[off]
        parent = hp.parent[off]
        hp.size[r] = heap_pop(hp.cost, hp.node, hp.parent, off, hp.size[r])
        if g.status[node] == 0 or g.status[node] == S.OUTSIDE_ROI or g.tries[node] >= ctrl.max_try:
            continue
        g.tries[node] += 1
        tu = g.nodes_uv[node, 0]
        tv = g.nodes_uv[node, 1]
        dx = tu - g.nodes_uv[parent, 0]
        dy = tv - g.nodes_uv[parent, 1]
        n_ok = match_node(
            kind,
            im,
            tu,
            tv,
            g.res[parent],
            g.depth[parent],
            dx,
            dy,
            cfgs,
            ctrl,
            g.res[node],
            ws,
            ws_big,
            tmp,
            init,
            epi,
        )
        done += 1
        if n_ok >= ctrl.min_ok:
            g.status[node] = 0
            g.order[node] = chunk_id
            if ctrl.has_cam:
                g.depth[node] = node_depth(im.cams, tu, tv, g.res[node])
            cost = node_cost(g.res[node])
            iy = node // g.nx
            ix = node - iy * g.nx
            for q in range(4):
                jx = ix + (1 if q == 0 else (-1 if q == 1 else 0))
                jy = iy + (1 if q == 2 else (-1 if q == 3 else 0))
                if jx < 0 or jy < 0 or jx >= g.nx or jy >= g.ny:
                    continue
                child = jy * g.nx + jx
                if g.status[child] == 0 or g.status[child] == S.OUTSIDE_ROI or g.tries[child] >= ctrl.max_try:
                    continue
                if ctrl.restrict and g.label[child] != g.label[node]:
                    continue
                hp.size[r] = heap_push(hp.cost, hp.node, hp.parent, off, hp.size[r], hp.cap[r], cost, child, node)
        else:
            # keep the first failing image's status as the node's status
            st = -1
            for j in range(k):
                s = int(g.res[node, j, C.OUT_STATUS])
                if s != 0 and st < 0:
                    st = s
            g.status[node] = st if st > 0 else S.NOT_CONVERGED
    return done


# one small entry per kernel kind, the kind a compile-time constant: only the kernel in use is compiled
@njit(cache=True, nogil=True, fastmath=False)
def _grow_quadratic_ic(r, im, g, hp, cfgs, ctrl, chunk_id, budget):
    return _grow_one(literally(KIND_QUADRATIC_IC), r, im, g, hp, cfgs, ctrl, chunk_id, budget)


@njit(cache=True, nogil=True, fastmath=False)
def _grow_quadratic_forward(r, im, g, hp, cfgs, ctrl, chunk_id, budget):
    return _grow_one(literally(KIND_QUADRATIC_FORWARD), r, im, g, hp, cfgs, ctrl, chunk_id, budget)


@njit(cache=True, nogil=True, fastmath=False)
def _grow_affine_ic(r, im, g, hp, cfgs, ctrl, chunk_id, budget):
    return _grow_one(literally(KIND_AFFINE_IC), r, im, g, hp, cfgs, ctrl, chunk_id, budget)


@njit(cache=True, nogil=True, fastmath=False)
def _grow_affine_forward(r, im, g, hp, cfgs, ctrl, chunk_id, budget):
    return _grow_one(literally(KIND_AFFINE_FORWARD), r, im, g, hp, cfgs, ctrl, chunk_id, budget)


#: kernel kind → growing entry (pops up to ``budget`` nodes from heap r; returns the node evaluations)
GROW_REGION = {
    KIND_QUADRATIC_IC: _grow_quadratic_ic,
    KIND_QUADRATIC_FORWARD: _grow_quadratic_forward,
    KIND_AFFINE_IC: _grow_affine_ic,
    KIND_AFFINE_FORWARD: _grow_affine_forward,
}


@njit(cache=True, nogil=True, fastmath=False)
def _gap_heap(status, tries, res, grid_nx, grid_ny, max_try, hc, hn, hp, cap):
    """Push (node ← matched neighbour) for every unmatched ROI node next to a matched one."""
    size = 0
    for node in range(grid_nx * grid_ny):
        if status[node] == 0 or status[node] == S.OUTSIDE_ROI or tries[node] >= max_try:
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
                size = heap_push(hc, hn, hp, 0, size, cap, node_cost(res[nb]), node, nb)
    return size


@njit(cache=True, nogil=True, fastmath=False)
def _push_frontier(nodes, status, res, label, grid_nx, grid_ny, hc, hn, hp, off, size, cap):
    """Push (neighbour ← node) on the neighbour's region heap for every not yet matched ROI neighbour of the
    given matched ``nodes`` in the same Voronoi region (the pre-matched nodes of a resumed run)."""
    for i in range(nodes.shape[0]):
        node = nodes[i]
        iy = node // grid_nx
        ix = node - iy * grid_nx
        cost = node_cost(res[node])
        r = label[node]
        for q in range(4):
            jx = ix + (1 if q == 0 else (-1 if q == 1 else 0))
            jy = iy + (1 if q == 2 else (-1 if q == 3 else 0))
            if jx < 0 or jy < 0 or jx >= grid_nx or jy >= grid_ny:
                continue
            child = jy * grid_nx + jx
            if status[child] == 0 or status[child] == S.OUTSIDE_ROI or label[child] != r:
                continue
            size[r] = heap_push(hc, hn, hp, off[r], size[r], cap[r], cost, child, node)


@dataclass(frozen=True)
class GrowResult:
    """The dense grid after growing.

    grid_u (nx,), grid_v (ny,) template pixel coordinates of the grid columns / rows [px];
    status (ny, nx) int: 0 matched, ``OUTSIDE_ROI`` (-2), ``NOT_REACHED`` (-1), else the status code
    (:mod:`dapuzzo_nb.status`) that failed; out (ny, nx, k, N_OUT) the LSM output per search image (layout
    ``lsm_core.OUT_*``); region (ny, nx) Voronoi label (seed index); order (ny, nx) chunk in which the node
    was matched (-1: never); depth_mm (ny, nx) distance along the template ray (NaN without cameras);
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

    def without_lsm_results(self) -> GrowResult:
        """The same grid without the per-node LSM results: ``out`` becomes an empty (ny, nx, k, 0) array. For a
        caller that has taken the matched points (the :class:`~dapuzzo_nb.matching.dense.DenseResult` holds them
        in ``multi``) and keeps the statuses only: at 800 × 600 px and a pixel shift of 1 with two search images the
        results are about 200 MB."""
        ny, nx, k = self.out.shape[:3]
        return replace(self, out=np.empty((ny, nx, k, 0)))

    def replace_status(self, status) -> GrowResult:
        """The same grid with a new node status (ny, nx) (the filters' result)."""
        st = np.asarray(status).reshape(self.status.shape)
        return GrowResult(
            self.grid_u, self.grid_v, st, self.out, self.region, self.order, self.depth_mm, self.evaluations
        )


def _check_prematched(prematched, n_nodes: int, k: int):
    try:
        nodes, out, depth = prematched
    except (TypeError, ValueError):
        raise InputError("grow: prematched must be (nodes, out, depth)") from None
    nodes = np.asarray(nodes)
    if nodes.ndim != 1 or (nodes.size and not np.issubdtype(nodes.dtype, np.integer)):
        raise InputError(f"grow: prematched nodes must be a 1-D integer array, got {nodes.dtype} {nodes.shape}")
    nodes = nodes.astype(np.int64)
    m = len(nodes)
    out = np.asarray(out, dtype=np.float64)
    depth = np.asarray(depth, dtype=np.float64).reshape(-1)
    if out.shape != (m, k, C.N_OUT) or depth.shape != (m,):
        raise InputError(
            f"grow: prematched out {out.shape} / depth {depth.shape} do not match {m} nodes x {k} search images"
        )
    if m and (nodes.min() < 0 or nodes.max() >= n_nodes or len(np.unique(nodes)) != m):
        raise InputError(f"grow: prematched nodes must be distinct grid indices in 0..{n_nodes - 1}")
    return nodes, out, depth


def grid_nodes(size, params) -> tuple[np.ndarray, np.ndarray]:
    """The template grid (grid_u (nx,), grid_v (ny,)) [px] of ``params.pixel_shift`` inside the border that the
    normal patch needs, for an image of size (w, h) (nearer the border than the bigger patch allows, a node is
    matched with the normal patch only: its bigger-patch verification and retry fail with TEMPLATE_BORDER)."""
    w, h = size
    ps = int(params.pixel_shift)
    hb = params.patch_size // 2 + 2
    return np.arange(hb, w - hb, ps, dtype=np.float64), np.arange(hb, h - hb, ps, dtype=np.float64)


def _configs(params):
    """The four LSM option sets of the growing: normal, bigger, normal / bigger without the epipolar line."""
    normal = params.lsm_params(False)
    bigger = params.lsm_params(True)
    epi = bool(params.use_epipolar)
    return (
        normal.kernel_config(epi),
        bigger.kernel_config(epi),
        normal.kernel_config(False),
        bigger.kernel_config(False),
    )


#: spare rows for seeds behind the grid nodes in the LSM results array, so that a restart's seeds fit (reuse_initial)
SEED_ROWS = 256


def _results_array(initial: GrowResult | None, n_nodes: int, ns: int, k: int) -> np.ndarray:
    """The (n_nodes + ns, k, N_OUT) LSM results of a growing: grid nodes, then seeds; NaN where not evaluated.

    With ``initial`` (its arrays may be reused) the array that holds ``initial.out`` when it has the room, its node
    rows as they are (the caller clears what it does not keep); else a new array with ``SEED_ROWS`` spare seed rows."""
    if initial is not None:
        base = initial.out.base
        if (
            isinstance(base, np.ndarray)
            and base.ndim == 3
            and base.shape[1:] == (k, C.N_OUT)
            and base.shape[0] >= n_nodes + ns
            and base.flags.c_contiguous
            and base.__array_interface__["data"][0] == initial.out.__array_interface__["data"][0]
        ):
            return base[: n_nodes + ns]
    full = _nan_array(n_nodes + max(ns, SEED_ROWS), k, C.N_OUT)
    return full[: n_nodes + ns]


@njit(cache=True, nogil=True, fastmath=False)
def _nan_array(n, k, m):
    """np.full((n, k, m), nan) allocated by numba: numpy advises the kernel to back arrays of 4 MB and more with
    transparent huge pages, and where the kernel compacts memory for that on the first fault (THP defrag
    "madvise"), the first such array of a process stalled: 1.4 s for these 192 MB (800 x 600 px, pixel shift 1, two
    search images) against 0.1 s without the advice (docs/performance.md)."""
    a = np.empty((n, k, m))
    a[:] = np.nan
    return a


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
    geometric_start_zncc: float = 0.6,
    prematched=None,
    initial: GrowResult | None = None,
    retry=None,
    reuse_initial: bool = False,
) -> GrowResult:
    """Grow dense correspondences from matched seeds (low level; :func:`dapuzzo_nb.matching.dense.match_dense`
    wraps it).

    template (h, w) and search (k, H, W) float64 in the kernel's representation (``prepare_image``;
    smaller search images zero-padded, their real sizes (k, 2) in ``sizes``); cams_packed (k+1,
    N_PACKED) template first (zeros without cameras); seeds_uv (ns, 2) template pixels, seeds_out
    (ns, k, N_OUT) their LSM results (second-order terms included), seeds_depth (ns,) [mm]; roi_mask (h, w)
    bool; params: :class:`~dapuzzo_nb.matching.presets.DenseParams`. callback(fraction, grid) is called after
    each chunk of about ``chunk_nodes`` evaluations with the fraction of the ROI's nodes decided so far and the
    grid as it stands (views of the live arrays, not a copy: read it in the callback, keep nothing; the nodes
    matched in the last chunk have ``grid.order == chunk``). geometric_start_zncc: a search image lost at the
    parent is tried again from the geometry (parent's depth) only where the ZNCC of that start reaches this value
    (else status ZNCC_LOW).

    prematched: optional (nodes (m,) flat grid indices ``iv * nx + iu``, out (m, k, N_OUT), depth (m,) [mm]) of
    nodes already matched, e.g. by an interrupted run (its partial-results log): they are marked matched with
    that LSM output and depth, and the growing continues from their frontier (their unmatched neighbours are
    pushed on the region heaps) as well as from the seeds. Nodes outside the ROI are ignored.

    initial: the grid of an earlier growing of the same images and grid (a restart from new seeds): its matched
    nodes are kept as they are (never matched again, they stop the new regions), its failed nodes keep their
    status and are tried again only where ``retry`` (ny, nx) bool allows (default: all of them); the new chunks are
    numbered after its last. reuse_initial: the new grid's LSM results are written into ``initial``'s arrays where
    they fit (``initial`` is then changed in place and must not be used afterwards): no second array of the size of
    ``initial.out`` (about 200 MB at 800 × 600 px, a pixel shift of 1 and two search images; allocating and
    faulting it in took 0.1-0.3 s per restart)."""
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
    seeds_out = np.ascontiguousarray(seeds_out, dtype=np.float64).reshape(ns, k, C.N_OUT)
    ps = int(params.pixel_shift)
    grid_u, grid_v = grid_nodes((w, h), params)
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
    status = np.where(inroi, S.NOT_REACHED, S.OUTSIDE_ROI).astype(np.int64)
    status = np.concatenate([status, np.zeros(ns, np.int64)])  # seeds: matched
    res = _results_array(initial if reuse_initial else None, n_nodes, ns, k)
    res[n_nodes:] = seeds_out
    depth = np.full(n_nodes + ns, np.nan)
    depth[n_nodes:] = np.asarray(seeds_depth, float).reshape(ns)
    tries = np.zeros(n_nodes + ns, np.int64)
    order = np.full(n_nodes + ns, -1, np.int64)
    chunk0 = 0
    if initial is not None:
        if initial.status.shape != (ny, nx) or initial.out.shape[2] != k:
            raise InputError(
                f"grow: the initial grid {initial.status.shape} with {initial.out.shape[2]} search images does not "
                f"fit this grid {(ny, nx)} with {k}"
            )
        prev = np.asarray(initial.status).ravel()
        kept = prev == 0
        status[:n_nodes] = np.where(inroi, np.where(kept | (prev > 0), prev, S.NOT_REACHED), S.OUTSIDE_ROI)
        have = inroi & (kept | (prev > 0))  # matched or failed: their LSM results (diagnostics) come along
        if np.may_share_memory(res, initial.out):  # reused in place: clear the rest
            res[:n_nodes][~have] = np.nan
        else:
            res[:n_nodes][have] = np.asarray(initial.out).reshape(n_nodes, k, C.N_OUT)[have]
        depth[:n_nodes][have] = np.asarray(initial.depth_mm).ravel()[have]
        order[:n_nodes] = np.asarray(initial.order).ravel()
        if retry is not None:
            again = np.asarray(retry, bool).reshape(n_nodes)
            tries[:n_nodes][(prev > 0) & ~again] = int(max_tries) + 1  # past every attempt, the gap closing's too
        chunk0 = int(max(0, order.max() + 1))
        previous_evaluations = int(initial.evaluations)
    else:
        previous_evaluations = 0
    # Voronoi labels of the nodes (nearest seed on the voronoi raster)
    lab_img = voronoi_labels(seeds_uv, (w, h), params.voronoi)
    label = np.concatenate([lab_img[gv.astype(int), gu.astype(int)].ravel(), np.arange(ns)]).astype(np.int64)
    counts = np.bincount(label[:n_nodes][inroi], minlength=ns)
    hcap = (4 * counts + 8).astype(np.int64)
    hoff = np.concatenate([[0], np.cumsum(hcap)[:-1]]).astype(np.int64)
    total = int(hcap.sum())
    heaps = Heaps(
        np.empty(total), np.empty(total, np.int64), np.empty(total, np.int64), hoff, np.zeros(ns, np.int64), hcap
    )
    ok_seed = seeds_out[:, :, C.OUT_STATUS] == 0
    sig = np.hypot(seeds_out[:, :, C.OUT_SIGMA_U], seeds_out[:, :, C.OUT_SIGMA_V])
    cost0 = np.where(
        ok_seed.any(axis=1), np.where(ok_seed, sig, 0.0).sum(axis=1) / np.maximum(ok_seed.sum(1), 1), np.inf
    )
    for s in range(ns):
        iu = int(np.clip(np.rint((seeds_uv[s, 0] - grid_u[0]) / ps), 0, nx - 1))
        iv = int(np.clip(np.rint((seeds_uv[s, 1] - grid_v[0]) / ps), 0, ny - 1))
        node = iv * nx + iu
        if not np.isfinite(cost0[s]) or not inroi[node] or label[node] != s:
            continue
        heaps.size[s] = heap_push(
            heaps.cost,
            heaps.node,
            heaps.parent,
            int(hoff[s]),
            int(heaps.size[s]),
            int(hcap[s]),
            float(cost0[s]),
            int(node),
            int(n_nodes + s),
        )
    if prematched is not None:
        pre_nodes, pre_out, pre_depth = _check_prematched(prematched, n_nodes, k)
        pre_nodes, pre_out, pre_depth = (a[inroi[pre_nodes]] for a in (pre_nodes, pre_out, pre_depth))
        status[pre_nodes] = 0
        res[pre_nodes] = pre_out
        depth[pre_nodes] = pre_depth
        order[pre_nodes] = 0
        _push_frontier(pre_nodes, status, res, label, nx, ny, *heaps)
    cfgs = _configs(params)
    ctrl = GrowControl(
        ns=float(params.no_search_shift * ps),
        s=float(params.search_shift * ps),
        small=float(params.max_shift_small),
        bigger=bool(params.bigger_patch),
        min_ok=int(max(1, min(int(min_images), k))),
        max_try=int(max_tries),
        has_cam=bool(has_cameras),
        restrict=True,
        min_zncc=float(geometric_start_zncc),
    )
    cams = np.array(cams_packed, dtype=np.float64, order="C")
    cams.setflags(write=False)  # the type of Camera.packed(): the camera kernels compiled for it are reused
    im = Images(tmpl, srch, np.ascontiguousarray(sizes, dtype=np.float64).reshape(k, 2), cams)
    g = Grid(nodes_uv, nx, ny, label, status, res, depth, tries, order)
    grow_region = GROW_REGION[params.lsm.kind]
    n_in = max(1, int(inroi.sum()))
    evaluations = previous_evaluations
    chunk = chunk0
    budget = max(1, int(chunk_nodes) // max(1, ns))

    def view() -> GrowResult:
        """The grid as it stands, as views of the growing's arrays (no copy)."""
        return GrowResult(
            grid_u,
            grid_v,
            status[:n_nodes].reshape(ny, nx),
            res[:n_nodes].reshape(ny, nx, k, C.N_OUT),
            label[:n_nodes].reshape(ny, nx),
            order[:n_nodes].reshape(ny, nx),
            depth[:n_nodes].reshape(ny, nx),
            int(evaluations),
        )

    def report():
        if callback is not None:
            callback(min(1.0, float((status[:n_nodes] >= 0).sum()) / n_in), view())

    n_threads = max(1, min(thread_count(), ns))
    with ThreadPoolExecutor(max_workers=n_threads) as pool:
        while heaps.size.sum() > 0:
            # largest regions first: the threads finish together (longest-processing-time order)
            active = sorted((int(r) for r in np.nonzero(heaps.size > 0)[0]), key=lambda r: -counts[r])
            bud = budget if callback else 1 << 60
            # regions share no node: their heaps run in parallel threads (the kernels release the GIL)
            done = pool.map(lambda r, c=chunk, b=bud: int(grow_region(r, im, g, heaps, cfgs, ctrl, c, b)), active)
            evaluations += sum(done)
            chunk += 1
            report()
    if params.close_the_gaps:
        ctrl = ctrl._replace(restrict=False, max_try=int(max_tries) + 1)
        cap = 5 * n_nodes + 8
        hc2, hn2, hp2 = np.empty(cap), np.empty(cap, np.int64), np.empty(cap, np.int64)
        size2 = _gap_heap(status, tries, res, nx, ny, int(ctrl.max_try), hc2, hn2, hp2, cap)
        gap = Heaps(hc2, hn2, hp2, np.zeros(1, np.int64), np.array([size2], np.int64), np.array([cap], np.int64))
        while gap.size[0] > 0:
            evaluations += int(grow_region(0, im, g, gap, cfgs, ctrl, chunk, int(chunk_nodes) if callback else 1 << 60))
            chunk += 1
            report()
    return view()


__all__ = [
    "GrowResult",
    "grow",
    "grid_nodes",
    "match_node",
    "predict",
    "GrowControl",
]
