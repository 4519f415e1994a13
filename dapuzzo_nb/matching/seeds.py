"""Seed points of the dense matching in three modes (thesis 4.2.1, summarised in 8.1.2).

- manual: the seed is given in every image; LSM refines the given search positions.
- semi-automatic: given in the template only; found in each search image by ZNCC along the epipolar
  curve of the object's depth range (without cameras: in a box around the same pixel), then LSM
  with the epipolar constraint.
- automatic: Förstner points of the template (:func:`dapuzzo_nb.imaging.interest.forstner_points`),
  spread over the image, matched as semi-automatic seeds and verified in every search image: the
  forward intersection of all accepted rays must reproject within ``max_residual_px``.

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
    """(near, far) [mm]: the convergence depth ± ``factor`` of it (no knowledge of the object)."""
    d0 = convergence_depth_mm(template_camera, search_cameras)
    return (d0 * (1.0 - factor), d0 * (1.0 + factor))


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
    box_search_px: int | None = None,
    mode: str = "semi-automatic",
) -> SeedMatches:
    """Match seed points of the template in every search image (thesis 4.2.1).

    given: optional (k, n, 2) search positions [px] (NaN rows = not given → searched): manual seeds.
    With cameras the search follows the epipolar curve of ``depth_range_mm`` (default
    :func:`default_depth_range_mm`) and LSM uses the epipolar constraint; without cameras ZNCC in a
    box of ``box_search_px`` (default half the smaller image side) around the same pixel.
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
        depth_range_mm = default_depth_range_mm(template_camera, search_cameras)
    g = None if given is None else np.asarray(given, float).reshape(k, n, 2)
    lsm = params.lsm_params()
    lsm_big = params.lsm_params(bigger=True)
    out = failed_rows(n * k, S.SEARCH_FAILED).reshape(n, k, K.N_OUT)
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
            a = np.full((int(todo.sum()), 2), np.nan)
            a[s.found] = s.points[s.found]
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
]
