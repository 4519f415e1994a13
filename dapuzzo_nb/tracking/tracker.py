"""Tracking in multi-image space (thesis 7.1.1, fig. 7.2-7.4): one time step i → i+1 of every tracked point.

For every camera independently: (1) a linear prediction from frames i−1 and i; (2) the best ZNCC position in a
search box around it (``search``; ``first_search`` where no prediction exists); (3) the temporal LSM at that
position. Then the spatial LSM (the template camera against each other camera at frame i+1, with the epipolar
constraint) checks the temporal results; where they differ by more than ``max_diff`` the search is repeated
once in the ``large_search`` box and LSM again; a second rejection ends the point in that camera. A point ends
when its template camera loses it or fewer than ``min_cameras`` cameras keep it; every end carries a status
(:mod:`dapuzzo_nb.status`). The 3-D position is the forward intersection of the kept rays with its covariance.

The temporal LSM's template is every point's own patch (:mod:`dapuzzo_nb.tracking.kernels`): in the
"frame-to-frame" mode (the thesis) the patch of frame i, in the "reference" mode the patch of the frame where the
trajectory started, its shape parameters carried forward (DIC's reference correlation against drift); where the
reference no longer matches, the frame-to-frame match is taken and the reference moves to frame i.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from dapuzzo_nb import status as S
from dapuzzo_nb.camera.intersection import forward_intersection
from dapuzzo_nb.matching import lsm_core as C
from dapuzzo_nb.matching.lsm import INTERPOLATIONS, lsm_rows
from dapuzzo_nb.matching.search import ncc_search_box
from dapuzzo_nb.threads import run_tasks, thread_count
from dapuzzo_nb.tracking.kernels import (
    PatchPool,
    epipolar_lines_at_depth,
    extract_patches,
    patch_half,
    temporal_lsm,
)
from dapuzzo_nb.tracking.options import TrackParams


@dataclass
class TrackState:
    """The tracker's working memory: the tracked points at the current frame (arrays of n points, k cameras).

    frame; point_id (n,); origin (n,) (0 first cloud, 1 refill); start (n,) first frame; uv (n, k, 2) current image
    positions [px] (NaN: lost in that camera); uv_prev (n, k, 2) at the previous frame (NaN: none); sigma_uv (n,
    k, 2) [px]; pool: the reference patches (:class:`~dapuzzo_nb.tracking.kernels.PatchPool`, shared by the states
    of a run), slot (n,) each point's patch there, taken at frame ref_frame (n, k) at ref_uv (n, k, 2); warp (n, k,
    6) a1 a2 b1 b2 rs rt from the reference patch to the current frame; spatial (n, k, 4) a1 a2 b1 b2 from the
    template camera to each camera (the spatial LSM's start).
    """

    frame: int
    point_id: np.ndarray
    origin: np.ndarray
    start: np.ndarray
    uv: np.ndarray
    uv_prev: np.ndarray
    sigma_uv: np.ndarray
    pool: PatchPool
    slot: np.ndarray
    ref_frame: np.ndarray
    ref_uv: np.ndarray
    warp: np.ndarray
    spatial: np.ndarray

    ARRAYS = (
        "point_id",
        "origin",
        "start",
        "uv",
        "uv_prev",
        "sigma_uv",
        "slot",
        "ref_frame",
        "ref_uv",
        "warp",
        "spatial",
    )

    def __len__(self) -> int:
        return len(self.point_id)

    def subset(self, keep) -> TrackState:
        m = np.asarray(keep)
        arrays = {f: getattr(self, f)[m] for f in self.ARRAYS}
        return TrackState(frame=self.frame, pool=self.pool, **arrays)

    @classmethod
    def concat(cls, a: TrackState, b: TrackState) -> TrackState:
        if a.pool is not b.pool:
            raise ValueError("TrackState.concat: the states must share their patch pool")
        arrays = {f: np.concatenate([getattr(a, f), getattr(b, f)]) for f in cls.ARRAYS}
        return cls(frame=a.frame, pool=a.pool, **arrays)


def new_state(frame, point_id, uv, sigma_uv, spatial, images, params: TrackParams, origin=0, pool=None) -> TrackState:
    """Points starting at ``frame`` at image positions uv (n, k, 2) (NaN where a camera does not see them), with
    σ (n, k, 2) and the template → camera affines (n, k, 4); their reference patches from ``images`` (the
    frame's images, kernel representation) into ``pool`` (a new one when None)."""
    uv = np.asarray(uv, float)
    n, k = uv.shape[:2]
    half = patch_half(*_half(params.lsm))
    mode = INTERPOLATIONS[params.lsm.interpolation]
    if pool is None:
        pool = PatchPool.for_lsm(k, params.lsm)
    slot = pool.alloc(n)
    uv = uv.copy()
    for c in range(k):
        p, ok = extract_patches(images[c], uv[:, c], half, mode)
        uv[~ok, c] = np.nan  # a point too close to the border is not started in that camera
        pool.store(c, slot, p)
    warp = np.zeros((n, k, 6))
    warp[:, :, [0, 3, 5]] = (1.0, 1.0, 1.0)  # a1 = b2 = rt = 1
    return TrackState(
        frame=int(frame),
        point_id=np.asarray(point_id, np.int64),
        origin=np.full(n, origin, np.int8),
        start=np.full(n, int(frame), np.int64),
        uv=uv,
        uv_prev=np.full_like(uv, np.nan),
        sigma_uv=np.asarray(sigma_uv, float).copy(),
        pool=pool,
        slot=slot,
        ref_frame=np.full((n, k), int(frame), np.int64),
        ref_uv=uv.copy(),
        warp=warp,
        spatial=np.asarray(spatial, float).copy(),
    )


def _half(lsm):
    px, py = lsm.patch_xy
    return px // 2, py // 2


@dataclass(frozen=True)
class StepResult:
    """One time step: the new state (points tracked into frame+1), the points that ended there (ids and
    statuses), the 3-D positions and covariances of the new state's points (None in 2-D mode) and counts."""

    state: TrackState
    ended_id: np.ndarray
    ended_status: np.ndarray
    xyz: np.ndarray | None
    cov: np.ndarray | None
    counts: dict


# ---- predictions --------------------------------------------------------------------------------
def _neighbour_motion(uv_from, motion, uv_query, k=8, reach=None):
    """Median image motion of the ``k`` nearest points (positions uv_from with motions motion) of each query
    point, NaN where fewer than 3 are within ``reach`` [px]."""
    out = np.full((len(uv_query), 2), np.nan)
    if len(uv_from) < 3 or len(uv_query) == 0:
        return out
    kk = min(k, len(uv_from))
    d, j = cKDTree(uv_from).query(uv_query, k=kk, distance_upper_bound=np.inf if reach is None else reach)
    d = d.reshape(len(uv_query), kk)
    j = j.reshape(len(uv_query), kk)
    valid = np.isfinite(d)
    m = np.where(valid[..., None], motion[np.minimum(j, len(uv_from) - 1)], np.nan)
    enough = valid.sum(axis=1) >= 3
    out[enough] = np.nanmedian(m[enough], axis=1)
    return out


def _sparse_sample(uv, cell):
    """Indices of about one point per cell of size ``cell`` [px] (the first of each cell)."""
    keys = np.floor(uv / cell).astype(np.int64)
    _, first = np.unique(keys[:, 0] * 1_000_003 + keys[:, 1], return_index=True)
    return np.sort(first)


def _parts(idx, jobs_per_part):
    """``idx`` cut into interleaved parts (every part covers the whole image) so that ``jobs_per_part`` such
    cuts give about two tasks per thread; no part of fewer than 512 points."""
    want = max(1, round(2 * thread_count() / max(1, jobs_per_part)))
    m = max(1, min(want, len(idx) // 512))
    return [idx[i::m] for i in range(m)] if len(idx) else []


# ---- one camera ---------------------------------------------------------------------------------
def _search_and_lsm(c, idx, state, img_i, img_n, centres, box, params, kind, cfg):
    """ZNCC search in a box of ``box`` px around ``centres`` (len(idx), 2), then the temporal LSM of camera c.
    Returns (rows (len(idx), N_OUT), status (len(idx),)); in the reference mode a rejected reference match is
    retried frame to frame (rows then flagged in ``retried``)."""
    uv_i = state.uv[idx, c]
    s = ncc_search_box(
        img_i,
        img_n,
        uv_i,
        centres,
        patch=params.cc_patch,
        search_size=int(box),
        step=params.search_step,
        min_zncc=params.min_zncc,
        refine=False,  # the grid's best, as the thesis (refined where below min_zncc); the LSM follows
        grid_parabola=True,  # to sub-pixel from the grid's own correlations: a closer start, fewer LSM iterations
    )
    n = len(idx)
    rows = np.full((n, C.N_OUT), np.nan)
    rows[:, C.OUT_STATUS] = np.where(
        s.status == S.SEARCH_FAILED,
        S.TRACK_SEARCH_FAILED,
        np.where(s.status == S.TEMPLATE_BORDER, S.TRACK_LEFT_IMAGE, S.TRACK_SEARCH_FAILED),
    )
    found = s.found
    reanchor = np.zeros(n, bool)
    if not found.any():
        return rows, reanchor
    f = np.nonzero(found)[0]
    init = np.zeros((len(f), 14))
    init[:, 0] = s.points[f, 0]
    init[:, 3] = s.points[f, 1]
    half = patch_half(cfg.half_x, cfg.half_y)
    mode = cfg.interp
    if params.mode == "reference":
        carried = state.warp[idx[f], c]
        init[:, [1, 2, 4, 5, 6, 7]] = carried  # a1 a2 b1 b2 rs rt carried from the reference
        strained = _strained(carried, params.second_order_strain)
        out = np.empty((len(f), C.N_OUT))
        a = np.nonzero(~strained)[0]
        if len(a):
            out[a] = temporal_lsm(
                kind, state.pool.patches[c], img_n, init[a], cfg, slots=state.slot[idx[f[a]]], pool=state.pool, camera=c
            )
        q = np.nonzero(strained)[0]
        if len(q):  # the second-order shape function, its Hessian not cached (the pool holds the affine ones)
            lsm2 = params.second_order_lsm
            out[q] = temporal_lsm(
                lsm2.kind,
                state.pool.patches[c],
                img_n,
                init[q],
                lsm2.kernel_config(epipolar=False),
                slots=state.slot[idx[f[q]]],
            )
        bad = out[:, C.OUT_STATUS] != S.OK
        if bad.any():
            b = np.nonzero(bad)[0]
            patches, ok = extract_patches(img_i, uv_i[f[b]], half, mode)
            init2 = np.zeros((len(b), 14))
            init2[:, 0] = s.points[f[b], 0]
            init2[:, 3] = s.points[f[b], 1]
            init2[:, [1, 5, 7]] = 1.0
            out2 = temporal_lsm(kind, patches, img_n, init2, cfg)
            good2 = (out2[:, C.OUT_STATUS] == S.OK) & ok
            out[b[good2]] = out2[good2]
            reanchor[f[b[good2]]] = True
    else:
        patches, ok = extract_patches(img_i, uv_i[f], half, mode)
        init[:, [1, 5, 7]] = 1.0
        out = temporal_lsm(kind, patches, img_n, init, cfg)
        out[~ok, C.OUT_STATUS] = S.TEMPLATE_BORDER
    rows[f] = out
    st = out[:, C.OUT_STATUS]
    rows[f, C.OUT_STATUS] = np.where(
        st == S.OK,
        S.OK,
        np.where((st == S.LEFT_IMAGE) | (st == S.TEMPLATE_BORDER), S.TRACK_LEFT_IMAGE, S.TRACK_TEMPORAL_REJECTED),
    )
    return rows, reanchor


def _strained(carried, limit) -> np.ndarray:
    """Where the carried affine part (a1 a2 b1 b2 of ``carried`` (n, ≥ 4)) is strained beyond ``limit``: the largest
    |σᵢ − 1| of its singular values (all False for None)."""
    if limit is None or len(carried) == 0:
        return np.zeros(len(carried), bool)
    sv = np.linalg.svd(carried[:, :4].reshape(-1, 2, 2), compute_uv=False)
    with np.errstate(invalid="ignore"):
        return np.nanmax(np.abs(sv - 1.0), axis=1) > limit


def _predictions(c, idx, state, params):
    """(centres (len(idx), 2), box (len(idx),)) of camera c: linear prediction and the small box where the point
    has a previous frame; else the neighbours' motion and the small box; else the first-search box (for all such
    points, or a sparse sample of them with the others predicted from the sample after it is searched: the
    caller runs the sample first, see :func:`_first_step_sample`)."""
    uv = state.uv[idx, c]
    prev = state.uv_prev[idx, c]
    has_prev = np.isfinite(prev).all(axis=1)
    centres = uv.copy()
    box = np.full(len(idx), params.first_search)
    centres[has_prev] = 2.0 * uv[has_prev] - prev[has_prev]
    box[has_prev] = params.search
    need = ~has_prev
    if need.any() and has_prev.sum() >= 3:
        m = _neighbour_motion(uv[has_prev], uv[has_prev] - prev[has_prev], uv[need], reach=4.0 * params.tessel)
        okm = np.isfinite(m).all(axis=1)
        sel = np.nonzero(need)[0][okm]
        centres[sel] = uv[sel] + m[okm]
        box[sel] = params.search
    return centres, box


def track_camera(c, idx, state, img_i, img_n, params, kind, cfg, retry=None):
    """Temporal tracking of the points ``idx`` in camera c (steps 1-3); returns (rows, reanchor). ``retry``:
    a mask of points to search again in the large box around their prediction (the second try)."""
    centres, box = _predictions(c, idx, state, params)
    if retry is not None:
        box = np.full(len(idx), params.large_search)
    rows = np.full((len(idx), C.N_OUT), np.nan)
    reanchor = np.zeros(len(idx), bool)
    first = box == params.first_search
    if first.any() and params.first_search_mode == "sparse" and retry is None:
        # a sparse sample searched in the first box; the other first-step points predicted from it
        fi = np.nonzero(first)[0]
        sample = fi[_sparse_sample(state.uv[idx[fi], c], max(params.tessel, params.first_search / 4))]
        r, a = _search_and_lsm(
            c, idx[sample], state, img_i, img_n, centres[sample], params.first_search, params, kind, cfg
        )
        rows[sample], reanchor[sample] = r, a
        ok = r[:, C.OUT_STATUS] == S.OK
        rest = np.setdiff1d(fi, sample)
        if ok.sum() >= 3 and len(rest):
            motion = r[ok][:, [C.OUT_U, C.OUT_V]] - state.uv[idx[sample[ok]], c]
            m = _neighbour_motion(state.uv[idx[sample[ok]], c], motion, state.uv[idx[rest], c])
            okm = np.isfinite(m).all(axis=1)
            centres[rest[okm]] = state.uv[idx[rest[okm]], c] + m[okm]
            box[rest[okm]] = params.search
        box[sample] = -1  # done
    for b in np.unique(box):
        if b < 0:
            continue
        sel = np.nonzero(box == b)[0]
        r, a = _search_and_lsm(c, idx[sel], state, img_i, img_n, centres[sel], b, params, kind, cfg)
        rows[sel], reanchor[sel] = r, a
    return rows, reanchor


# ---- the spatial check ------------------------------------------------------------------------------
def spatial_check(t, c, uv_t, uv_c, rows_t, rows_c, spatial_init, img_t_next, img_c_next, cams, params):
    """Spatial LSM template camera t → camera c at frame i+1 (epipolar constraint at the current depth) started
    at the temporal result of c; the two agree when they differ by at most max(max_diff % of the point's image
    motion in c, three standard deviations of their difference). Returns (agree (n,), spatial rows (n, N_OUT),
    status (n,) for the disagreeing)."""
    n = len(uv_t)
    agree = np.zeros(n, bool)
    status = np.full(n, S.TRACK_SPATIAL_REJECTED)
    srows = np.full((n, C.N_OUT), np.nan)
    new_t = rows_t[:, [C.OUT_U, C.OUT_V]]
    new_c = rows_c[:, [C.OUT_U, C.OUT_V]]
    ok = np.isfinite(new_t).all(axis=1) & np.isfinite(new_c).all(axis=1)
    if not ok.any():
        return agree, srows, status
    sel = np.nonzero(ok)[0]
    epi, eok = epipolar_lines_at_depth(cams[t], cams[c], new_t[sel], new_c[sel])
    use = eok & (params.spatial.epi_weight > 0)
    r = np.full((len(sel), C.N_OUT), np.nan)
    todo = np.ones(len(sel), bool)
    motion = np.hypot(new_c[sel, 0] - uv_c[sel, 0], new_c[sel, 1] - uv_c[sel, 1])
    s_t = np.hypot(rows_c[sel, C.OUT_SIGMA_U], rows_c[sel, C.OUT_SIGMA_V])

    def agreeing(rr):
        d = np.hypot(rr[:, C.OUT_U] - new_c[sel, 0], rr[:, C.OUT_V] - new_c[sel, 1])
        s_s = np.hypot(rr[:, C.OUT_SIGMA_U], rr[:, C.OUT_SIGMA_V])
        tol = np.maximum(params.max_diff_pct / 100.0 * motion, 3.0 * np.hypot(s_t, s_s))
        return (rr[:, C.OUT_STATUS] == S.OK) & (d <= tol)

    # the spatial LSM's own shape function, then the other one where that fails or disagrees: the affine
    # one is biased by the surface's curvature between two views, the second-order one needs more pixels per
    # parameter (oblique or weakly textured patches); the check needs a spatial match, not a shape function
    other = "quadratic" if params.spatial.warp == "affine" else "affine"
    a = np.zeros(len(sel), bool)
    models = (params.spatial, params.spatial.replace(warp=other)) if params.spatial_retry else (params.spatial,)
    for params_s in models:
        rr = np.full((len(sel), C.N_OUT), np.nan)
        for with_epi in (True, False):
            m = todo & (use if with_epi else ~use)
            if not m.any():
                continue
            ss = sel[m]
            rr[m] = lsm_rows(
                img_t_next,
                img_c_next,
                new_t[ss],
                new_c[ss],
                params=params_s,
                epipolar=epi[m] if with_epi else None,
                init_affine=spatial_init[ss],
            )
        ag = agreeing(rr) & todo
        # keep the first model's rows unless the second agrees
        keep = todo & (ag | ~np.isfinite(r[:, C.OUT_STATUS]))
        r[keep] = rr[keep]
        a |= ag
        todo &= ~ag
        if not todo.any():
            break
    srows[sel] = r
    good = r[:, C.OUT_STATUS] == S.OK
    agree[sel] = a
    status[sel] = np.where(good, S.TRACK_MAX_DIFF, S.TRACK_SPATIAL_REJECTED)
    return agree, srows, status


# ---- one time step -------------------------------------------------------------------------------
def track_step(state: TrackState, images_i, images_next, cams, params: TrackParams, *, template: int = 0) -> StepResult:
    """Track every point of ``state`` (frame i) into frame i+1.

    images_i, images_next: the k cameras' images of frames i and i+1 (float64 grey, the LSM's representation);
    cams: the k cameras (None in 2-D mode); template: the template camera's index.
    """
    k = len(images_i)
    n = len(state)
    kind = params.lsm.kind
    cfg = params.lsm.kernel_config(epipolar=False)
    new_uv = np.full((n, k, 2), np.nan)
    new_sig = np.full((n, k, 2), np.nan)
    last_status = np.full((n, k), S.OK, np.int64)
    rows_all = np.full((n, k, C.N_OUT), np.nan)
    reanchor = np.zeros((n, k), bool)
    # cameras and interleaved parts of their points are the parallel grain (the kernels inside run serially):
    # the Python between the kernels of one part then overlaps the kernels of another
    jobs = []
    for c in range(k):
        idx = np.nonzero(np.isfinite(state.uv[:, c, 0]))[0]
        jobs += [(c, part) for part in _parts(idx, k)]

    def temporal(c, idx):
        return lambda: track_camera(c, idx, state, images_i[c], images_next[c], params, kind, cfg)

    for (c, idx), (r, a) in zip(jobs, run_tasks(temporal(c, idx) for c, idx in jobs)):
        rows_all[idx, c] = r
        reanchor[idx, c] = a
    three_d = cams is not None and k >= 2
    spatial_rows = np.full((n, k, C.N_OUT), np.nan)
    seen = np.isfinite(state.uv[:, :, 0])

    def temporal_ok(c):
        return rows_all[:, c, C.OUT_STATUS] == S.OK

    def retry(c, mask):
        """The second try of camera c for the points in ``mask``: the large search box around the prediction."""
        idx = np.nonzero(mask)[0]
        if len(idx) == 0:
            return
        r, a = track_camera(c, idx, state, images_i[c], images_next[c], params, kind, cfg, retry=True)
        okr = r[:, C.OUT_STATUS] == S.OK
        rows_all[idx[okr], c] = r[okr]
        reanchor[idx[okr], c] = a[okr]
        rows_all[idx[~okr], c, C.OUT_STATUS] = r[~okr, C.OUT_STATUS]

    agree = np.zeros((n, k), bool)
    if three_d:
        others = [c for c in range(k) if c != template]

        def check(c, mask):
            """The spatial check of camera c for the points in ``mask`` (the template's temporal result done)."""
            sel = np.nonzero(mask & temporal_ok(template) & temporal_ok(c))[0]
            agree[mask, c] = False
            if len(sel):
                a, sr, st = spatial_check(
                    template,
                    c,
                    state.uv[sel, template],
                    state.uv[sel, c],
                    rows_all[sel, template],
                    rows_all[sel, c],
                    state.spatial[sel, c],
                    images_next[template],
                    images_next[c],
                    cams,
                    params,
                )
                agree[sel, c] = a
                spatial_rows[sel, c] = sr
                last_status[sel[~a], c] = st[~a]

        def check_part(c, idx):
            def run():
                m = np.zeros(n, bool)
                m[idx] = True
                check(c, m)

            return run

        run_tasks(check_part(c, idx) for c in others for idx in _parts(np.nonzero(seen[:, c])[0], len(others)))
        # the second try: the template camera where its temporal LSM failed or no camera agreed with it, then
        # every camera that does not agree (again) with the template
        redo_t = seen[:, template] & (~temporal_ok(template) | ~np.any(agree[:, others], axis=1))
        retry(template, redo_t)
        for c in others:
            redo = seen[:, c] & (~agree[:, c] | redo_t)
            retry(c, redo)
            check(c, redo)
        agree[:, template] = temporal_ok(template)
        for c in range(k):
            failed = seen[:, c] & ~temporal_ok(c)
            last_status[failed, c] = rows_all[failed, c, C.OUT_STATUS]
    else:
        for c in range(k):
            retry(c, seen[:, c] & ~temporal_ok(c))  # 2-D mode: the second try in the large box
            agree[:, c] = temporal_ok(c)
            failed = seen[:, c] & ~temporal_ok(c)
            last_status[failed, c] = rows_all[failed, c, C.OUT_STATUS]
    # who survives
    keep_cam = agree & np.isfinite(state.uv[:, :, 0])
    n_cam = keep_cam.sum(axis=1)
    alive = n_cam >= params.min_cameras
    if three_d:
        alive &= keep_cam[:, template]
    for c in range(k):
        m = keep_cam[:, c]
        new_uv[m, c] = rows_all[m, c][:, [C.OUT_U, C.OUT_V]]
        new_sig[m, c] = rows_all[m, c][:, [C.OUT_SIGMA_U, C.OUT_SIGMA_V]]
    # end statuses: the template camera's reason, else the last reason of the camera that fell short
    ended = ~alive
    reason = np.full(n, S.TRACK_OCCLUDED, np.int64)
    if ended.any():
        lt = last_status[:, template] if three_d else last_status[:, 0]
        t_lost = ~keep_cam[:, template] if three_d else ~keep_cam[:, 0]
        reason = np.where(t_lost & (lt != S.OK), lt, reason)
        other = ~t_lost
        if other.any():
            worst = np.max(np.where(keep_cam, 0, last_status), axis=1)
            reason = np.where(other & (worst > 0), worst, reason)
    xyz = cov = None
    if three_d and alive.any():
        a_idx = np.nonzero(alive)[0]
        inter = forward_intersection(
            cams, new_uv[a_idx], np.nan_to_num(new_sig[a_idx], nan=1.0) + 1e-6, variance="pooled", blunder_mm=None
        )
        bad3 = ~np.isfinite(inter.xyz).all(axis=1) | (inter.status != S.OK)
        if bad3.any():
            alive[a_idx[bad3]] = False
            reason[a_idx[bad3]] = S.TRACK_NO_3D
            ended = ~alive
        a_idx = np.nonzero(alive)[0]
        good = ~bad3
        xyz = inter.xyz[good]
        cov = inter.cov[good]
    # the new state (the patch slots of the ended points are free again)
    state.pool.release(state.slot[~alive])
    st = state.subset(alive)
    st.frame = state.frame + 1
    st.uv_prev = state.uv[alive].copy()
    st.uv_prev[~keep_cam[alive]] = np.nan
    st.uv = new_uv[alive]
    st.sigma_uv = new_sig[alive]
    ra = reanchor[alive]
    rows = rows_all[alive]
    if params.mode == "reference":
        # the carried shape (reference patch → frame i+1); where the frame-to-frame fallback was used the reference
        # moves to frame i: its patch from images_i at the old position, the shape the fallback's
        half = patch_half(cfg.half_x, cfg.half_y)
        for c in range(k):
            m = keep_cam[alive, c]
            st.warp[m, c] = rows[m, c][:, [C.OUT_A0 + 1, C.OUT_A0 + 2, C.OUT_A0 + 4, C.OUT_A0 + 5, C.OUT_RS, C.OUT_RT]]
            re = np.nonzero(ra[:, c] & m)[0]
            if len(re):
                old = state.uv[alive][re, c]
                p, ok = extract_patches(images_i[c], old, half, cfg.interp)
                st.pool.store(c, st.slot[re[ok]], p[ok])
                st.ref_frame[re[ok], c] = state.frame
                st.ref_uv[re[ok], c] = old[ok]
    if three_d:
        for c in range(k):
            if c == template:
                continue
            sr = spatial_rows[alive, c]
            m = (sr[:, C.OUT_STATUS] == S.OK) & keep_cam[alive, c]
            st.spatial[m, c] = sr[m][:, [C.OUT_A0 + 1, C.OUT_A0 + 2, C.OUT_A0 + 4, C.OUT_A0 + 5]]
    counts = {"tracked": int(alive.sum()), "ended": int(ended.sum())}
    return StepResult(st, state.point_id[ended], reason[ended], xyz, cov, counts)


__all__ = ["TrackState", "StepResult", "new_state", "track_step", "track_camera", "spatial_check"]
