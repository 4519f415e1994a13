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
from dataclasses import dataclass, field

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
from dapuzzo_nb.matching.roi import overlap_mask, polygon_mask
from dapuzzo_nb.matching.seeds import SeedMatches, automatic_seed_candidates, default_depth_range_mm, match_seeds


class MatchingWarning(UserWarning):
    """Something the user should know (unconstrained mode, few points in untextured images)."""


@dataclass(frozen=True)
class DenseResult:
    """Dense correspondences of one multi-image set.

    grid: the :class:`GrowResult` after the filters (status per grid node); template_points (m, 2) [px]
    of the matched nodes; multi: :class:`MultiResult` (k, m) with the per-image LSM diagnostics;
    seeds: the matched seeds; roi_mask (h, w) bool; template / search camera names; constrained:
    epipolar geometry used; messages: warnings issued; timings_s: seconds per stage.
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

    @property
    def n_points(self) -> int:
        return len(self.template_points)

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
    out = grid.out[m]  # (n, k, N_OUT), a copy (boolean index)
    for q in (K.OUT_ITER, K.OUT_N_PARAMS):
        out[..., q] = np.nan_to_num(out[..., q], nan=0.0)
    k = grid.out.shape[2]
    per = tuple(LSMResult.from_kernel(np.ascontiguousarray(out[:, j])) for j in range(k))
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
    (m, 2) [px]; default with cameras: where every search camera sees the template for the seeds'
    depth range, without: the whole image. params: DenseParams or a preset name ("dummy", …).
    min_images: search images a point must be matched in (default 1: two rays make a 3-D point, thesis
    5.1.1; None = all, so that every point has k + 1 rays — fewer points where one view is oblique:
    coverage 86-88 % instead of 97 % on the synthetic head). callback(fraction, grid): see
    :func:`~dapuzzo_nb.matching.growing.grow`.
    names: optional (template name, [search names]) for cameraless (unconstrained) runs.
    prematched: grid nodes already matched (a resumed run), passed to :func:`~dapuzzo_nb.matching.growing.grow`.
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
    # ROI (explicit)
    if roi_polygon is not None:
        roi_mask = polygon_mask(roi_polygon, (w, h))
    if roi_mask is not None:
        roi_mask = np.asarray(roi_mask, bool)
        if roi_mask.shape != (h, w):
            raise InputError(f"ROI mask shape {roi_mask.shape} differs from the template image {(h, w)}")
        if not roi_mask.any():
            raise InputError("ROI is empty: no template pixel inside the region of interest")
    if has_cams and depth_range_mm is None:
        depth_range_mm = default_depth_range_mm(template_camera, search_cameras)
        if roi_mask is None:
            broad = overlap_mask(
                template_camera, search_cameras, depth_range_mm, margin_px=0.0, n_depths=7, require="any", step_px=16
            )
            if not broad.any():
                raise InputError(
                    f"cameras do not overlap: no template pixel of {template_camera.name!r} is seen by "
                    f"{', '.join(c.name for c in search_cameras)} for depths "
                    f"{depth_range_mm[0]:.0f}-{depth_range_mm[1]:.0f} mm"
                )
    # seeds
    if seeds is None:
        mode = "automatic"
        cand = automatic_seed_candidates(
            tmpl_raw, n_seeds=n_auto_seeds, mask=roi_mask, border=params.bigger_patch_size // 2 + 2
        )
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
    sm = match_seeds(
        tmpl_raw,
        search_images,
        tp,
        template_camera=template_camera if has_cams else None,
        search_cameras=search_cameras if has_cams else None,
        given=given,
        params=params,
        depth_range_mm=depth_range_mm,
        min_images=min_images,
        mode=mode,
    )
    timings["seeds"] = time.perf_counter() - t0
    if not sm.accepted.any():
        raise InputError(
            f"none of the {len(sm)} {mode} seed points could be matched "
            f"(statuses {np.unique(sm.status).tolist()}): untextured images or non-overlapping cameras?"
        )
    # automatic ROI from the seeds' depth range
    if roi_mask is None:
        if has_cams:
            d = sm.depth_mm[sm.accepted]
            d = d[np.isfinite(d)]
            lo, hi = np.percentile(d, [5, 95]) if len(d) >= 5 else (d.min(), d.max())
            rng = (0.9 * lo, 1.1 * hi)
            if (
                min_images < k
            ):  # a point seen by fewer cameras is still wanted: union over subsets is costly, use the broad mask
                roi_mask = np.ones((h, w), bool)
            else:
                roi_mask = overlap_mask(template_camera, search_cameras, rng, margin_px=params.patch_size / 2 + 1)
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
    g = grow(
        tmpl,
        stack,
        sizes,
        cams,
        sm_ok.template,
        sm_ok.out,
        sm_ok.depth_mm,
        roi_mask,
        params,
        has_cameras=has_cams,
        min_images=min_images,
        callback=callback,
        chunk_nodes=chunk_nodes,
        prematched=prematched,
    )
    timings["growing"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    if filters:
        st = grid_regularization(g.status, g.out, params.pixel_shift)
        st = neighbourhood_filter(st, g.out, params.pixel_shift, params.grid_size, tol_px=params.lsm.max_shift_xy)
        g = g.replace_status(st)
    timings["filters"] = time.perf_counter() - t2
    tp_m, multi = _grid_to_multi(g)
    n_roi = int((g.status != S.OUTSIDE_ROI).sum())
    if n_roi and len(tp_m) < 0.05 * n_roi:
        _warn(
            messages,
            f"only {len(tp_m)} of {n_roi} grid nodes in the ROI matched: untextured images or a poor ROI/seeds? "
            "(see the node status in the result)",
        )
    timings["total"] = time.perf_counter() - t0
    return DenseResult(
        grid=g,
        template_points=tp_m,
        multi=multi,
        seeds=sm,
        roi_mask=roi_mask,
        template_name=template_camera.name if has_cams else (names[0] if names else "template"),
        search_names=tuple(c.name for c in search_cameras)
        if has_cams
        else (tuple(names[1]) if names else tuple(f"search{j}" for j in range(k))),
        constrained=bool(has_cams and params.use_epipolar),
        messages=tuple(messages),
        timings_s=timings,
    )


def status_summary(result: DenseResult) -> dict:
    """{status name: number of ROI grid nodes} (ok = matched, each failure, filters, not reached)."""
    st = result.grid.status
    return S.status_counts(st[st != S.OUTSIDE_ROI])


__all__ = ["DenseResult", "MatchingWarning", "match_dense", "status_summary"]
