"""Seed points of the dense matching in three modes (thesis 4.2.1, summarised in 8.1.2).

- manual: the seed is given in every image; LSM refines the given search positions.
- semi-automatic: given in the template only; found in each search image by ZNCC along the epipolar
  curve of the object's depth range (without cameras: in a box around the same pixel), then LSM
  with the epipolar constraint.
- automatic: Förstner points of the template (:func:`dapuzzo_nb.imaging.interest.forstner_points`),
  spread over the image, matched as semi-automatic seeds and verified in every search image: the
  forward intersection of all accepted rays must reproject within ``max_residual_px``.

The depth range of the search, without knowledge of the object (:func:`search_depth_range_mm`): every depth at
which a template pixel can be seen by a search camera, from the image overlap — for converging cameras as for a
rectified (parallel) pair, whose axes never meet. Along such a long epipolar curve a correlation peak must stand
out: a seed whose best ZNCC away from its peak comes too close (``max_ambiguity``) is rejected (repetitive
texture). A user who knows the scene gives the depth range, or a disparity range
(:func:`depth_range_from_disparity_px`).

Every seed gets a status per search image (LSM codes, SEARCH_FAILED) and a verdict.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dapuzzo_nb import status as S
from dapuzzo_nb import validation as V
from dapuzzo_nb.camera.intersection import forward_intersection
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching import lsm_core as K
from dapuzzo_nb.matching.lsm import epipolar_lines, failed_rows, lsm_rows
from dapuzzo_nb.matching.presets import DenseParams
from dapuzzo_nb.matching.search import ncc_search_box, ncc_search_epipolar

SEED_MODES = ("manual", "semi-automatic", "automatic")


@dataclass(frozen=True)
class SeedMatches:
    """Matched seeds: template (n, 2) [px]; points (k, n, 2) [px] in the search images; out (n, k, N_OUT)
    LSM output (docs/lsm.md; the second-order terms included); status (k, n) codes; accepted (n,) the seed is
    usable (≥ ``min_images`` search images accepted and, with cameras, verified); depth_mm (n,) distance along
    the template ray (NaN without cameras); residual_px (n,) largest reprojection residual of the
    verification; mode."""

    template: np.ndarray
    points: np.ndarray
    out: np.ndarray
    status: np.ndarray
    accepted: np.ndarray
    depth_mm: np.ndarray
    residual_px: np.ndarray
    mode: str

    def __len__(self) -> int:
        return len(self.template)

    def subset(self, mask) -> SeedMatches:
        m = np.asarray(mask, bool)
        return SeedMatches(
            self.template[m],
            self.points[:, m],
            self.out[m],
            self.status[:, m],
            self.accepted[m],
            self.depth_mm[m],
            self.residual_px[m],
            self.mode,
        )


def convergence_depth_mm(template_camera, search_cameras) -> float:
    """Depth [mm] along the template viewing direction of the point closest (least squares) to all optical axes;
    for (near) parallel axes 10 × the largest baseline."""
    cams = [template_camera, *search_cameras]
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c in cams:
        d = c.viewing_direction / np.linalg.norm(c.viewing_direction)
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c.projection_centre_mm
    base = max(np.linalg.norm(c.projection_centre_mm - template_camera.projection_centre_mm) for c in search_cameras)
    try:
        X = np.linalg.solve(A, b)
        d0 = float((X - template_camera.projection_centre_mm) @ template_camera.viewing_direction)
    except np.linalg.LinAlgError:
        d0 = np.nan
    if not np.isfinite(d0) or d0 <= 0 or np.linalg.cond(A) > 1e8:
        d0 = 10.0 * base
    return d0


def default_depth_range_mm(template_camera, search_cameras, factor: float = 0.5) -> tuple[float, float]:
    """(near, far) [mm]: the convergence depth ± ``factor`` of it. Not the default any more (a parallel pair has no
    convergence): see :func:`search_depth_range_mm`."""
    d0 = convergence_depth_mm(template_camera, search_cameras)
    return (d0 * (1.0 - factor), d0 * (1.0 + factor))


def _depth_samples(template_camera, search_cameras, n: int = 241) -> np.ndarray:
    """Depths [mm] from 1 % of the shortest baseline to where a parallel pair of the longest baseline has a
    disparity of 1/4 px (4 · focal length [px] · baseline), log-spaced."""
    base = [np.linalg.norm(c.projection_centre_mm - template_camera.projection_centre_mm) for c in search_cameras]
    if not base or min(base) <= 0:
        raise InputError(
            f"search cameras {[c.name for c in search_cameras]}: a search camera has the template's projection centre"
        )
    f_px = max(float(template_camera.focal_px[0]), *(float(c.focal_px[0]) for c in search_cameras))
    return np.geomspace(0.01 * min(base), 4.0 * f_px * max(base), n)


def _raster(template_camera, step: int = 24) -> np.ndarray:
    w, h = template_camera.size
    us = np.linspace(0, w - 1, max(2, int(w // step) + 1))
    vs = np.linspace(0, h - 1, max(2, int(h // step) + 1))
    uu, vv = np.meshgrid(us, vs)
    return np.c_[uu.ravel(), vv.ravel()]


def _projections(template_camera, cam, uv, depths):
    """(projections (d, n, 2) [px] into ``cam`` of the template pixels' rays at the depths along the template viewing
    direction, in front of ``cam`` (d, n) bool)."""
    rays = template_camera.rays(uv)
    cos_axis = rays @ template_camera.viewing_direction
    front = cos_axis > 1e-6
    t = depths[:, None] / np.where(front, cos_axis, 1.0)[None, :]
    pts = template_camera.projection_centre_mm + t[..., None] * rays[None]
    flat = pts.reshape(-1, 3)
    p = cam.project(flat).reshape(len(depths), len(uv), 2)
    fr = (cam.depth(flat) > 0).reshape(len(depths), len(uv)) & front[None, :]
    return p, fr


def search_depth_range_mm(template_camera, search_cameras, *, mask=None, margin_px: float = 0.0) -> tuple[float, float]:
    """(near, far) [mm] along the template viewing direction: every depth at which some template pixel (inside
    ``mask`` (h, w) bool, if given) projects into some search image (``margin_px`` from its border), over the
    depths of :func:`_depth_samples`; far is at most 4 · focal length [px] · the longest baseline (beyond it a
    parallel pair's disparity changes by less than 1/4 px). The widest range the image overlap allows: the seed
    search runs along the part of each epipolar curve inside the search image (:func:`ncc_search_epipolar`)."""
    search_cameras = list(search_cameras)
    depths = _depth_samples(template_camera, search_cameras)
    uv = _raster(template_camera)
    if mask is not None:
        m = np.asarray(mask, bool)
        inside = m[np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)]
        if inside.any():
            uv = uv[inside]
    seen = np.zeros(len(depths), bool)
    for cam in search_cameras:
        p, front = _projections(template_camera, cam, uv, depths)
        w, h = cam.size
        with np.errstate(invalid="ignore"):
            ins = front & (p[..., 0] >= margin_px) & (p[..., 0] <= w - 1 - margin_px)
            ins &= (p[..., 1] >= margin_px) & (p[..., 1] <= h - 1 - margin_px)
        seen |= ins.any(axis=1)
    if not seen.any():
        names = ", ".join(c.name for c in search_cameras)
        raise InputError(
            f"cameras do not overlap: no template pixel of {template_camera.name!r} is seen by {names} at any depth "
            f"from {depths[0]:.3g} to {depths[-1]:.3g} (units of the calibration)"
        )
    i = np.nonzero(seen)[0]
    lo = depths[max(i[0] - 1, 0)]
    hi = depths[min(i[-1] + 1, len(depths) - 1)]
    return float(lo), float(hi)


def depth_range_from_disparity_px(
    template_camera, search_camera, disparity_range_px, *, mask=None
) -> tuple[float, float]:
    """(near, far) [mm] along the template viewing direction of the points whose disparity — the distance [px]
    between a template pixel and its match in ``search_camera`` (for a rectified pair |u_template − u_search|) —
    lies in ``disparity_range_px`` (min, max) for some template pixel (inside ``mask``) whose match lies inside the
    search image. Raises InputError when no depth gives such a disparity."""
    dmin, dmax = map(float, disparity_range_px)
    if not (np.isfinite(dmin) and np.isfinite(dmax) and 0 <= dmin < dmax):
        raise InputError(f"disparity range {disparity_range_px}: must satisfy 0 <= min < max [px]")
    depths = _depth_samples(template_camera, [search_camera], n=961)
    uv = _raster(template_camera)
    if mask is not None:
        m = np.asarray(mask, bool)
        inside = m[np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)]
        if inside.any():
            uv = uv[inside]
    p, front = _projections(template_camera, search_camera, uv, depths)
    w, h = search_camera.size
    with np.errstate(invalid="ignore"):
        disp = np.linalg.norm(p - uv[None], axis=2)
        inside = (p[..., 0] >= 0) & (p[..., 0] <= w - 1) & (p[..., 1] >= 0) & (p[..., 1] <= h - 1)
        hit = front & inside & (disp >= dmin) & (disp <= dmax)
    rows = np.nonzero(hit.any(axis=1))[0]
    if len(rows) == 0:
        raise InputError(
            f"disparity range {dmin:g}-{dmax:g} px: no depth of camera {template_camera.name!r} gives such a "
            f"disparity inside the image of {search_camera.name!r}"
        )
    return float(depths[max(rows[0] - 1, 0)]), float(depths[min(rows[-1] + 1, len(depths) - 1)])


def automatic_seed_candidates(
    template_image, *, n_seeds: int = 40, mask=None, border: int = 12, min_distance_px: float | None = None
) -> np.ndarray:
    """Förstner points (m, 2) [px] spread over the template (at most one per cell of a grid of ≈ n_seeds cells)."""
    from dapuzzo_nb.imaging.interest import forstner_points, refine_corners

    img = np.asarray(template_image, float)
    h, w = img.shape
    ip = forstner_points(img, border=border, mask=mask, refine=False)  # only the chosen ones are refined (below)
    pts = ip.points
    if len(pts) == 0:
        return np.zeros((0, 2))
    if mask is not None:
        m = np.asarray(mask, bool)
        iu = np.clip(np.rint(pts[:, 0]).astype(int), 0, w - 1)
        iv = np.clip(np.rint(pts[:, 1]).astype(int), 0, h - 1)
        pts = pts[m[iv, iu]]
        if len(pts) == 0:
            return np.zeros((0, 2))
        vv, uu = np.nonzero(m)
        area = float(len(vv))
    else:
        area = float(w * h)
    cell = float(min_distance_px) if min_distance_px else max(8.0, np.sqrt(area / max(1, n_seeds)))
    keys = {}
    for p in pts:  # strongest first (forstner_points sorts by weight)
        key = (int(p[0] // cell), int(p[1] // cell))
        if key not in keys:
            keys[key] = p
    chosen = np.array(list(keys.values()), dtype=float).reshape(-1, 2)
    return refine_corners(img, chosen) if len(chosen) else chosen


def unreached_seed_candidates(
    template_image,
    grid,
    roi_mask,
    regions,
    *,
    cell_px: float,
    exclude=None,
    border: int = 12,
    erode_px: int = 0,
) -> np.ndarray:
    """Seed candidates (m, 2) [px] inside ``regions`` (ny, nx) bool grid nodes (the parts of the ROI the growing did
    not match, :func:`dapuzzo_nb.matching.roi.unmatched_regions`), shrunk by ``erode_px`` (away from the failures at
    their edges): the Förstner points of :func:`automatic_seed_candidates`, one per cell of ``cell_px``, not inside
    ``exclude`` (h, w) bool (the places already tried)."""
    from scipy import ndimage

    img = np.asarray(template_image, float)
    h, w = img.shape
    nodes = np.asarray(regions, bool)
    if not nodes.any():
        return np.zeros((0, 2))
    gu = np.asarray(grid.grid_u, float)
    gv = np.asarray(grid.grid_v, float)
    ps = float(gu[1] - gu[0]) if len(gu) > 1 else 1.0
    # node mask → template pixels (nearest node), inside the ROI and the grid
    iu = np.clip(np.rint((np.arange(w) - gu[0]) / ps).astype(int), 0, len(gu) - 1)
    iv = np.clip(np.rint((np.arange(h) - gv[0]) / ps).astype(int), 0, len(gv) - 1)
    mask = nodes[iv][:, iu] & np.asarray(roi_mask, bool)
    mask[: int(gv[0]), :] = False
    mask[int(gv[-1]) + 1 :, :] = False
    mask[:, : int(gu[0])] = False
    mask[:, int(gu[-1]) + 1 :] = False
    if erode_px > 0:
        mask = ndimage.binary_erosion(mask, iterations=int(erode_px))
    if exclude is not None:
        mask &= ~np.asarray(exclude, bool)
    if not mask.any():
        return np.zeros((0, 2))
    return automatic_seed_candidates(img, mask=mask, border=border, min_distance_px=cell_px)


def match_seeds(
    template_image,
    search_images,
    template_points,
    *,
    template_camera=None,
    search_cameras=None,
    given=None,
    params: DenseParams | None = None,
    depth_range_mm=None,
    min_images: int = 1,
    max_residual_px: float = 1.0,
    min_zncc: float = 0.6,
    max_ambiguity: float = 0.5,
    box_search_px: int | None = None,
    mode: str = "semi-automatic",
) -> SeedMatches:
    """Match seed points of the template in every search image (thesis 4.2.1).

    given: optional (k, n, 2) search positions [px] (NaN rows = not given → searched): manual seeds.
    With cameras the search follows the epipolar curve of ``depth_range_mm`` (default
    :func:`search_depth_range_mm`, the image overlap) and LSM uses the epipolar constraint; without cameras ZNCC
    in a box of ``box_search_px`` (default half the smaller image side) around the same pixel.
    max_ambiguity *(ours)*: along the epipolar curve, (1 − best ZNCC) / (1 − best ZNCC more than half a patch away)
    must not exceed it (the peak stands out; 0.5: its dissimilarity at most half the runner-up's); 1 = off.
    The seeds' LSM may take twice the iterations of the growing's (``lsm.max_iterations``): it starts from a
    1-px correlation peak at a corner, not from a matched neighbour's warp.
    """
    params = (params or DenseParams()).validated()
    if mode not in SEED_MODES:
        raise InputError(f"seed mode {mode!r}: use one of {', '.join(SEED_MODES)}")
    tmpl = np.asarray(template_image, float)
    k = len(search_images)
    if k < 1:
        raise InputError("match_seeds: at least one search image is needed")
    h, w = tmpl.shape
    tp = V.points_in_image(template_points, (w, h), "seeds")
    n = len(tp)
    has_cams = template_camera is not None and search_cameras is not None
    if has_cams and len(search_cameras) != k:
        raise InputError(f"match_seeds: {k} search images but {len(search_cameras)} search cameras")
    if has_cams and depth_range_mm is None:
        depth_range_mm = search_depth_range_mm(template_camera, search_cameras)
    if not 0 < float(max_ambiguity) <= 1:
        raise InputError(f"match_seeds: max_ambiguity = {max_ambiguity}: must be in (0, 1]")
    g = None if given is None else np.asarray(given, float).reshape(k, n, 2)
    iters = 2 * int(params.lsm.max_iterations)
    lsm = params.lsm_params().replace(max_iterations=iters)
    lsm_big = params.lsm_params(bigger=True).replace(max_iterations=iters)
    out = failed_rows(n * k, S.SEARCH_FAILED).reshape(n, k, K.N_OUT)
    ambiguous = np.zeros((n, k), bool)
    box = int(box_search_px or (min(w, h) // 2)) | 1
    for j in range(k):
        img = np.asarray(search_images[j], float)
        approx = np.full((n, 2), np.nan)
        if g is not None:
            approx[:] = g[j]
        todo = ~np.isfinite(approx).all(axis=1)
        if todo.any():
            if has_cams:
                s = ncc_search_epipolar(
                    tmpl,
                    img,
                    tp[todo],
                    template_camera,
                    search_cameras[j],
                    depth_range_mm,
                    patch=params.patch_size,
                    min_zncc=min_zncc,
                )
            else:
                s = ncc_search_box(
                    tmpl, img, tp[todo], tp[todo], patch=params.patch_size, search_size=box, step=2, min_zncc=min_zncc
                )
            found = s.found.copy()
            if s.zncc_second is not None and max_ambiguity < 1:
                with np.errstate(invalid="ignore", divide="ignore"):
                    amb = (1.0 - s.zncc) / (1.0 - s.zncc_second)
                ambiguous[todo, j] = found & np.isfinite(s.zncc_second) & (amb > max_ambiguity)
                found &= ~ambiguous[todo, j]
            a = np.full((int(todo.sum()), 2), np.nan)
            a[found] = s.points[found]
            approx[todo] = a
        ok = np.isfinite(approx).all(axis=1)
        if not ok.any():
            continue
        idx = np.nonzero(ok)[0]
        epi = None
        if has_cams and params.use_epipolar:
            try:
                epi = epipolar_lines(
                    template_camera, search_cameras[j], tp[idx], depth_range_mm, near_points=approx[idx]
                )
            except InputError:
                epi = None
        # the dense matcher's own kernel, one point after the other: no other LSM kernel is compiled for the seeds
        rows = lsm_rows(tmpl, img, tp[idx], approx[idx], params=lsm, epipolar=epi, serial=True)
        bad = np.nonzero(rows[:, K.OUT_STATUS] != 0)[0]
        if params.bigger_patch and len(bad):
            rows[bad] = lsm_rows(
                tmpl,
                img,
                tp[idx[bad]],
                approx[idx[bad]],
                params=lsm_big,
                epipolar=None if epi is None else epi[bad],
                serial=True,
            )
        out[idx, j] = rows
    out[ambiguous, K.OUT_STATUS] = S.SEARCH_AMBIGUOUS
    status = out[:, :, K.OUT_STATUS].T.astype(np.int32)
    n_ok = (status == 0).sum(axis=0)
    accepted = n_ok >= max(1, min(int(min_images), k))
    depth = np.full(n, np.nan)
    resid = np.full(n, np.nan)
    if has_cams and accepted.any():
        uv = np.full((n, k + 1, 2), np.nan)
        uv[:, 0] = tp
        for j in range(k):
            okj = status[j] == 0
            uv[okj, j + 1] = out[okj, j][:, [K.OUT_U, K.OUT_V]]
        sel = np.nonzero(accepted)[0]
        inter = forward_intersection(
            [template_camera, *search_cameras], uv[sel], 1.0, variance="a-priori", blunder_mm=None
        )
        rmax = np.nanmax(np.abs(inter.residuals_px), axis=(1, 2))
        good = np.isfinite(inter.xyz).all(axis=1) & (inter.status == 0)
        resid[sel] = rmax
        if k >= 2:
            good &= rmax <= max_residual_px
        d = np.einsum("ij,ij->i", inter.xyz - template_camera.projection_centre_mm, template_camera.rays(tp[sel]))
        depth[sel] = np.where(good, d, np.nan)
        accepted[sel] = good & (d > 0)
    pts = np.transpose(out[:, :, [K.OUT_U, K.OUT_V]], (1, 0, 2)).copy()
    return SeedMatches(tp, pts, out, status, accepted, depth, resid, mode)


__all__ = [
    "SeedMatches",
    "SEED_MODES",
    "match_seeds",
    "automatic_seed_candidates",
    "default_depth_range_mm",
    "convergence_depth_mm",
    "search_depth_range_mm",
    "depth_range_from_disparity_px",
    "unreached_seed_candidates",
]
