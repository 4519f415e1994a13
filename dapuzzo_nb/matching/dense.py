"""Dense multi-image matching: one multi-image set → correspondences (thesis chapter 4 strategy, 8.1.2).

:func:`match_dense`: seeds (manual / semi-automatic / automatic) → ROI → Voronoi regions → region
growing (:mod:`dapuzzo_nb.matching.growing`) → grid regularization and neighbourhood filter
(:mod:`dapuzzo_nb.matching.filters`). Without cameras the whole chain runs unconstrained (no epipolar
line). Arrays, cameras and options in, a :class:`DenseResult` out; the forward intersection of the matches is
the surface step (:func:`dapuzzo_nb.surface.cloud_from_dense`), reading sessions the pipeline layer
(:func:`dapuzzo_nb.pipeline.measure_session`).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from dapuzzo_nb import status as S
from dapuzzo_nb import validation as V
from dapuzzo_nb.camera import kernels as CK
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching import lsm_core as K
from dapuzzo_nb.matching.filters import grid_regularization, neighbourhood_filter
from dapuzzo_nb.matching.growing import GrowResult, grow
from dapuzzo_nb.matching.lsm import LSMResult, prepare_image
from dapuzzo_nb.matching.multi import MultiResult
from dapuzzo_nb.matching.presets import DenseParams, dense_preset
from dapuzzo_nb.matching.roi import overlap_mask, polygon_mask, unmatched_regions
from dapuzzo_nb.matching.seeds import (
    SeedMatches,
    automatic_seed_candidates,
    depth_range_from_disparity_px,
    match_seeds,
    search_depth_range_mm,
    unreached_seed_candidates,
)


class MatchingWarning(UserWarning):
    """Something the user should know (unconstrained mode, few points in untextured images)."""


@dataclass(frozen=True)
class DenseResult:
    """Dense correspondences of one multi-image set.

    grid: the :class:`GrowResult` after the filters (status per grid node); template_points (m, 2) [px]
    of the matched nodes; multi: :class:`MultiResult` (k, m) with the per-image LSM diagnostics;
    seeds: the matched seeds (of every round); roi_mask (h, w) bool; template / search camera names; constrained:
    epipolar geometry used; messages: warnings issued; timings_s: seconds per stage; params: the options used (the
    grey-level threshold converted for these images, ``sigma0_factor``); depth_range_mm: the seeds' search range
    (None without cameras); restarts: per restart round {candidates, accepted, new_nodes}.
    """

    grid: GrowResult
    template_points: np.ndarray
    multi: MultiResult
    seeds: SeedMatches
    roi_mask: np.ndarray
    template_name: str
    search_names: tuple[str, ...]
    constrained: bool
    messages: tuple[str, ...] = ()
    timings_s: dict = field(default_factory=dict)
    params: DenseParams | None = None
    depth_range_mm: tuple[float, float] | None = None
    sigma0_factor: float = 1.0
    restarts: tuple = ()

    @property
    def n_points(self) -> int:
        return len(self.template_points)

    def without_grid_results(self) -> DenseResult:
        """The same result with the grid's per-node LSM results dropped (:meth:`GrowResult.without_lsm_results`):
        the matched points, their diagnostics (``multi``) and every node's status stay."""
        return replace(self, grid=self.grid.without_lsm_results())

    def coverage(self, reference_mask=None) -> float:
        """Fraction of the ROI grid nodes (or of those inside ``reference_mask`` (h, w)) that were matched."""
        g = self.grid
        gu, gv = np.meshgrid(g.grid_u.astype(int), g.grid_v.astype(int))
        inside = g.status != S.OUTSIDE_ROI
        if reference_mask is not None:
            inside &= np.asarray(reference_mask, bool)[gv, gu]
        n = int(inside.sum())
        return float((g.matched & inside).sum()) / n if n else 0.0


def _warn(messages: list, text: str):
    messages.append(text)
    warnings.warn(text, MatchingWarning, stacklevel=3)


def _stack(images, name="search_images"):
    imgs = [np.asarray(i) for i in images]
    for j, a in enumerate(imgs):
        if a.ndim != 2:
            raise InputError(f"{name}[{j}]: expected a 2-D grey image, got shape {a.shape}")
    H = max(a.shape[0] for a in imgs)
    W = max(a.shape[1] for a in imgs)
    stack = np.zeros((len(imgs), H, W))
    sizes = np.zeros((len(imgs), 2))
    for j, a in enumerate(imgs):
        stack[j, : a.shape[0], : a.shape[1]] = a
        sizes[j] = (a.shape[1], a.shape[0])
    return stack, sizes


def _grid_to_multi(grid: GrowResult) -> tuple[np.ndarray, MultiResult]:
    m = grid.matched
    tp = grid.template_points
    k = grid.out.shape[2]

    def image(j):  # one search image's rows (n, N_OUT), a copy (boolean index); not all k at once (memory)
        out = grid.out[:, :, j][m]
        for q in (K.OUT_ITER, K.OUT_N_PARAMS):
            out[:, q] = np.nan_to_num(out[:, q], nan=0.0)
        return LSMResult.from_kernel(out)

    per = tuple(image(j) for j in range(k))
    status = np.stack([p.status for p in per]) if k else np.zeros((0, len(tp)), np.int32)
    pts = np.stack([p.points for p in per])
    return tp, MultiResult(points=pts, status=status, per_image=per, search_status=np.zeros_like(status))


def match_dense(
    template_image,
    search_images,
    *,
    template_camera=None,
    search_cameras=None,
    params: DenseParams | str | None = None,
    seeds=None,
    seeds_given=None,
    seed_mode: str | None = None,
    n_auto_seeds: int = 40,
    roi_mask=None,
    roi_polygon=None,
    depth_range_mm=None,
    disparity_range_px=None,
    min_images: int | None = 1,
    filters: bool = True,
    callback=None,
    chunk_nodes: int = 4000,
    names=None,
    prematched=None,
) -> DenseResult:
    """Dense matching of a template against k ≥ 1 search images (thesis ch. 4 strategy).

    seeds: None (automatic: Förstner points) or (n, 2) template pixels; seeds_given: optional (k, n, 2)
    search positions (NaN = find it; all given = manual mode). roi_mask (h, w) bool or roi_polygon
    (m, 2) [px]; default with cameras: where every search camera sees the template at some depth of the
    seeds' depth range, without: the whole image. params: DenseParams or a preset name ("dummy", …).
    depth_range_mm (near, far) along the template viewing direction, or disparity_range_px (min, max) [px]
    (:func:`~dapuzzo_nb.matching.seeds.depth_range_from_disparity_px`; without cameras it sizes the box search):
    where the seeds are searched; default the whole image overlap
    (:func:`~dapuzzo_nb.matching.seeds.search_depth_range_mm`).
    min_images: search images a point must be matched in (default 1: two rays make a 3-D point, thesis
    5.1.1; None = all, so that every point has k + 1 rays — fewer points where one view is oblique:
    coverage 86-88 % instead of 97 % on the synthetic head). callback(fraction, grid): see
    :func:`~dapuzzo_nb.matching.growing.grow`.
    names: optional (template name, [search names]) for cameraless (unconstrained) runs.
    prematched: grid nodes already matched (a resumed run), passed to the first
    :func:`~dapuzzo_nb.matching.growing.grow`.
    After the growing, ``params.restarts`` rounds of new automatic seeds inside the large parts of the ROI that
    it did not reach grow again from there (already matched nodes are kept): a depth discontinuity or an
    occlusion ends a region, not the measurement.
    """
    t0 = time.perf_counter()
    timings = {}
    messages: list[str] = []
    if isinstance(params, str):
        params = dense_preset(params)
    params = (params or dense_preset("dummy")).validated()
    tmpl_raw = np.asarray(template_image, dtype=np.float64)
    if tmpl_raw.ndim != 2:
        raise InputError(f"template_image: expected a 2-D grey image, got shape {tmpl_raw.shape}")
    h, w = tmpl_raw.shape
    search_images = list(search_images)
    k = len(search_images)
    if k < 1:
        raise InputError("match_dense: at least one search image is needed (two cameras)")
    has_cams = template_camera is not None and search_cameras is not None
    min_images = k if min_images is None else int(min_images)
    if not 1 <= min_images <= k:
        raise InputError(f"min_images = {min_images}: must be in 1..{k} (the number of search images)")
    if depth_range_mm is not None and disparity_range_px is not None:
        raise InputError("match_dense: give a depth range or a disparity range, not both")
    if has_cams:
        search_cameras = list(search_cameras)
        if len(search_cameras) != k:
            raise InputError(f"match_dense: {k} search images but {len(search_cameras)} search cameras")
        if tuple(template_camera.size) != (w, h):
            raise InputError(
                f"template camera {template_camera.name!r}: size {template_camera.size} differs from the image {w}x{h}"
            )
        for cam, img in zip(search_cameras, search_images):
            if tuple(cam.size) != (np.shape(img)[1], np.shape(img)[0]):
                raise InputError(
                    f"camera {cam.name!r}: size {cam.size} differs from its image {np.shape(img)[1]}x{np.shape(img)[0]}"
                )
    else:
        if params.use_epipolar:
            _warn(messages, "no calibration: matching unconstrained (no epipolar line, no 3-D points)")
        params = params.replace(use_epipolar=False)
    # grey-level thresholds in the grey levels of these images (bit depth, noise)
    params, grey_factor = params.for_images(tmpl_raw, search_images)
    # ROI (explicit)
    if roi_polygon is not None:
        roi_mask = polygon_mask(roi_polygon, (w, h))
    if roi_mask is not None:
        roi_mask = np.asarray(roi_mask, bool)
        if roi_mask.shape != (h, w):
            raise InputError(f"ROI mask shape {roi_mask.shape} differs from the template image {(h, w)}")
        if not roi_mask.any():
            raise InputError("ROI is empty: no template pixel inside the region of interest")
    box_px = None
    user_range = depth_range_mm is not None or disparity_range_px is not None
    if has_cams:
        if disparity_range_px is not None:
            ranges = [
                depth_range_from_disparity_px(template_camera, c, disparity_range_px, mask=roi_mask)
                for c in search_cameras
            ]
            depth_range_mm = (min(r[0] for r in ranges), max(r[1] for r in ranges))
        if not user_range:
            depth_range_mm = search_depth_range_mm(
                template_camera, search_cameras, mask=roi_mask, margin_px=params.patch_size / 2
            )
        near, far = map(float, depth_range_mm)
        if not (0 < near < far < np.inf):
            raise InputError(f"depth range {depth_range_mm}: must satisfy 0 < near < far < inf (units of the cameras)")
        depth_range_mm = (near, far)
    elif disparity_range_px is not None:
        dmax = float(np.max(np.abs(np.asarray(disparity_range_px, float))))
        box_px = 2 * int(np.ceil(dmax)) + params.patch_size
    # seeds
    seed_border = params.bigger_patch_size // 2 + 2
    if seeds is None:
        mode = "automatic"
        cand = automatic_seed_candidates(tmpl_raw, n_seeds=n_auto_seeds, mask=roi_mask, border=seed_border)
        if len(cand) == 0:
            raise InputError("automatic seeds: no interest point found in the template (untextured image?)")
        tp = cand
        given = None
    else:
        tp = np.asarray(seeds, float).reshape(-1, 2)
        given = None if seeds_given is None else np.asarray(seeds_given, float).reshape(k, len(tp), 2)
        mode = seed_mode or ("manual" if given is not None and np.isfinite(given).all() else "semi-automatic")
        V.points_in_image(tp, (w, h), "seeds", roi_mask)
        if roi_mask is not None:
            inside = roi_mask[np.rint(tp[:, 1]).astype(int), np.rint(tp[:, 0]).astype(int)]
            if not inside.all():
                _warn(messages, f"{int((~inside).sum())} of {len(tp)} seed points lie outside the ROI and are ignored")
                tp = tp[inside]
                given = None if given is None else given[:, inside]
    seed_kw = dict(
        template_camera=template_camera if has_cams else None,
        search_cameras=search_cameras if has_cams else None,
        params=params,
        depth_range_mm=depth_range_mm,
        min_images=min_images,
        box_search_px=box_px,
    )
    sm = match_seeds(tmpl_raw, search_images, tp, given=given, mode=mode, **seed_kw)
    timings["seeds"] = time.perf_counter() - t0
    if not sm.accepted.any():
        rng = f" along the depths {depth_range_mm[0]:.4g}-{depth_range_mm[1]:.4g}" if has_cams else ""
        raise InputError(
            f"none of the {len(sm)} {mode} seed points could be matched{rng} "
            f"(statuses {S.status_counts(sm.status)}): untextured images, non-overlapping cameras, or a wrong "
            "depth / disparity range?"
        )
    _note_seeds(messages, sm, "seeds")
    # automatic ROI from the seeds' depth range
    if roi_mask is None:
        if has_cams:
            d = sm.depth_mm[sm.accepted]
            d = d[np.isfinite(d)]
            lo, hi = np.percentile(d, [5, 95]) if len(d) >= 5 else (d.min(), d.max())
            rng = (0.9 * lo, 1.1 * hi)
            if min_images < k:
                # a point seen by fewer cameras is still wanted: union over subsets is costly, use the whole image
                roi_mask = np.ones((h, w), bool)
            else:
                roi_mask = overlap_mask(
                    template_camera, search_cameras, rng, margin_px=params.patch_size / 2 + 1, n_depths=9, require="any"
                )
            if not roi_mask.any():
                raise InputError("cameras do not overlap for the seeds' depths: the automatic ROI is empty")
        else:
            roi_mask = np.ones((h, w), bool)
        inside = roi_mask[np.rint(sm.template[:, 1]).astype(int), np.rint(sm.template[:, 0]).astype(int)]
        sm = sm.subset(inside | ~sm.accepted) if inside[sm.accepted].any() else sm
    sm_ok = sm.subset(sm.accepted)
    # growing
    t1 = time.perf_counter()
    tmpl = prepare_image(tmpl_raw, params.lsm.interpolation, "template_image")
    stack, sizes = _stack(
        [prepare_image(s, params.lsm.interpolation, f"search_images[{j}]") for j, s in enumerate(search_images)]
    )
    cams = np.zeros((k + 1, CK.N_PACKED))
    if has_cams:
        cams[0] = template_camera.packed()
        for j, c in enumerate(search_cameras):
            cams[j + 1] = c.packed()

    def grow_from(seed_matches, initial=None, retry=None, prematched=None):
        # a restart writes into the previous grid's arrays (reuse_initial): that grid is replaced by the result
        return grow(
            tmpl,
            stack,
            sizes,
            cams,
            seed_matches.template,
            seed_matches.out,
            seed_matches.depth_mm,
            roi_mask,
            params,
            has_cameras=has_cams,
            min_images=min_images,
            callback=callback,
            chunk_nodes=chunk_nodes,
            initial=initial,
            retry=retry,
            prematched=prematched,
            reuse_initial=initial is not None,
        )

    g = grow_from(sm_ok, prematched=prematched)
    timings["growing"] = time.perf_counter() - t1
    # restarts: new seeds where the growing did not reach
    t_r = time.perf_counter()
    rounds = []
    all_seeds = [sm]
    tried = np.zeros((h, w), bool)
    _mark_tried(tried, sm.template, params.patch_size)
    cell = max(8.0, float(np.sqrt(roi_mask.sum() / max(1, n_auto_seeds))))
    # the restart seeds search the same range as the first ones: an object beyond a discontinuity may lie at any
    # depth (the range of the depths matched so far was tried: it found the same seeds on a real pair and missed a
    # plate in front of a wall)
    for _ in range(params.restarts):
        regions = unmatched_regions(g.status, params.pixel_shift, params.restart_min_patches * params.patch_size**2)
        cand = unreached_seed_candidates(
            tmpl_raw,
            g,
            roi_mask,
            regions,
            cell_px=cell,
            exclude=tried,
            border=seed_border,
            erode_px=params.patch_size // 2,
        )
        if len(cand) == 0:
            break
        _mark_tried(tried, cand, params.patch_size)
        sm_r = match_seeds(tmpl_raw, search_images, cand, mode="automatic", **seed_kw)
        all_seeds.append(sm_r)
        n_before = int(g.matched.sum())
        if sm_r.accepted.any():
            g = grow_from(sm_r.subset(sm_r.accepted), initial=g, retry=regions)
        rounds.append(
            {
                "candidates": len(cand),
                "accepted": int(sm_r.accepted.sum()),
                "new_nodes": int(g.matched.sum()) - n_before,
            }
        )
    timings["restarts"] = time.perf_counter() - t_r
    sm_all = _concat_seeds(all_seeds)
    t2 = time.perf_counter()
    if filters:
        n0 = int(g.matched.sum())
        st = grid_regularization(g.status, g.out, params.pixel_shift)
        n1 = int((st == 0).sum())
        st = neighbourhood_filter(st, g.out, params.pixel_shift, params.grid_size, tol_px=params.lsm.max_shift_xy)
        n2 = int((np.asarray(st) == 0).sum())
        g = g.replace_status(st)
        msg = S.discard_message(
            "filters",
            n0 - n2,
            n0,
            f"grid regularization ({n0 - n1}) and the neighbourhood filter ({n1 - n2}) of the matched nodes",
        )
        if msg:
            _warn(messages, msg)
    timings["filters"] = time.perf_counter() - t2
    tp_m, multi = _grid_to_multi(g)
    n_roi = int((g.status != S.OUTSIDE_ROI).sum())
    if n_roi and len(tp_m) < 0.05 * n_roi:
        _warn(
            messages,
            f"only {len(tp_m)} of {n_roi} grid nodes in the ROI matched: untextured images or a poor ROI/seeds? "
            "(see the node status in the result)",
        )
    t_names = template_camera.name if has_cams else (names[0] if names else "template")
    s_names = (
        tuple(c.name for c in search_cameras)
        if has_cams
        else (tuple(names[1]) if names else tuple(f"search{j}" for j in range(k)))
    )
    for j, name in enumerate(s_names):
        if len(tp_m) and not (multi.status[j] == 0).any():
            st_j = g.out[..., j, K.OUT_STATUS][np.isfinite(g.out[..., j, K.OUT_STATUS])]
            _warn(
                messages,
                f"search camera {name!r} contributes to no point (its LSM statuses: {S.status_counts(st_j)})",
            )
    timings["total"] = time.perf_counter() - t0
    return DenseResult(
        grid=g,
        template_points=tp_m,
        multi=multi,
        seeds=sm_all,
        roi_mask=roi_mask,
        template_name=t_names,
        search_names=s_names,
        constrained=bool(has_cams and params.use_epipolar),
        messages=tuple(messages),
        timings_s=timings,
        params=params,
        depth_range_mm=depth_range_mm,
        sigma0_factor=float(grey_factor),
        restarts=tuple(rounds),
    )


def _mark_tried(tried, pts, radius):
    """Mark disks of ``radius`` px around the template points (n, 2) in the (h, w) bool image ``tried``."""
    h, w = tried.shape
    r = int(radius)
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    disk = xx * xx + yy * yy <= r * r
    for u, v in np.rint(np.asarray(pts, float).reshape(-1, 2)).astype(int):
        u0, u1, v0, v1 = max(0, u - r), min(w, u + r + 1), max(0, v - r), min(h, v + r + 1)
        if u0 < u1 and v0 < v1:
            tried[v0:v1, u0:u1] |= disk[v0 - v + r : v1 - v + r, u0 - u + r : u1 - u + r]


def _concat_seeds(parts) -> SeedMatches:
    if len(parts) == 1:
        return parts[0]
    return SeedMatches(
        np.concatenate([p.template for p in parts]),
        np.concatenate([p.points for p in parts], axis=1),
        np.concatenate([p.out for p in parts]),
        np.concatenate([p.status for p in parts], axis=1),
        np.concatenate([p.accepted for p in parts]),
        np.concatenate([p.depth_mm for p in parts]),
        np.concatenate([p.residual_px for p in parts]),
        parts[0].mode,
    )


def _note_seeds(messages, sm: SeedMatches, step: str):
    """A message when more than a small share of the seeds was rejected, with the reasons."""
    rej = ~sm.accepted
    if not rej.any():
        return
    st = sm.status[:, rej]
    first_bad = np.where((st != 0).any(axis=0), st[np.argmax(st != 0, axis=0), np.arange(st.shape[1])], 0)
    reasons = S.status_counts(first_bad)
    reasons.pop("ok", None)
    unverified = int((first_bad == 0).sum())
    rule = ", ".join(f"{k} {v}" for k, v in reasons.items())
    if unverified:
        rule += (", " if rule else "") + f"the multi-image verification {unverified}"
    # automatic seeds fail at corners on occlusion edges as a rule: said only when more than a quarter failed
    msg = S.discard_message(step, int(rej.sum()), len(sm), f"LSM / search ({rule})", share=0.25)
    if msg:
        _warn(messages, msg)


def status_summary(result: DenseResult) -> dict:
    """{status name: number of ROI grid nodes} (ok = matched, each failure, filters, not reached)."""
    st = result.grid.status
    return S.status_counts(st[st != S.OUTSIDE_ROI])


__all__ = ["DenseResult", "MatchingWarning", "match_dense", "status_summary"]
