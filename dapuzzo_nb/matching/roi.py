"""Region of interest and Voronoi regions of the dense matching (thesis 4.2.2, summarised in 8.1.2).

The ROI is a polygon in the template image (``roi.json``, docs/formats.md) or, automatically, the part
of the template that every other camera sees for the object's depth range. The seeds split the ROI
into Voronoi regions (each template pixel belongs to the nearest seed), computed on a raster of
``voronoi`` pixels (table C.1 "voronoi x,y").
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from dapuzzo_nb.errors import InputError


def polygon_mask(polygon_px, size_wh) -> np.ndarray:
    """(h, w) bool: pixel centres inside the polygon (n, 2) [px] (even-odd rule, docs/formats.md)."""
    poly = np.asarray(polygon_px, dtype=np.float64)
    if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
        raise InputError(f"ROI polygon: expected at least 3 vertices (n, 2) [px], got shape {poly.shape}")
    if not np.isfinite(poly).all():
        raise InputError("ROI polygon: contains NaN or inf vertices")
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    if area <= 0:
        raise InputError("ROI polygon: zero area")
    w, h = int(size_wh[0]), int(size_wh[1])
    vv, uu = np.mgrid[0:h, 0:w]
    from matplotlib.path import Path as MplPath  # only for a polygon ROI (its import costs 0.1 s)

    inside = MplPath(poly).contains_points(np.c_[uu.ravel(), vv.ravel()])
    return inside.reshape(h, w)


def overlap_mask(
    template_camera,
    search_cameras,
    depth_range_mm,
    margin_px: float = 8.0,
    n_depths: int = 3,
    step_px: int = 4,
    require: str = "all",
) -> np.ndarray:
    """(h, w) bool: template pixels whose ray, at every sampled depth of ``depth_range_mm`` along the
    template viewing direction, projects inside every search image (``margin_px`` from its border).

    ``require="any"``: at some sampled depth instead of at every one. Evaluated on a ``step_px`` raster and expanded
    to full resolution (nearest raster node).
    """
    near, far = map(float, depth_range_mm)
    if not (0 < near < far) or not np.isfinite(far):
        raise InputError(f"depth_range_mm = {depth_range_mm}: must satisfy 0 < near < far")
    w, h = template_camera.size
    us = np.arange(0, w, step_px, dtype=float)
    vs = np.arange(0, h, step_px, dtype=float)
    uu, vv = np.meshgrid(us, vs)
    uv = np.c_[uu.ravel(), vv.ravel()]
    rays = template_camera.rays(uv)
    cos_axis = rays @ template_camera.viewing_direction
    if require not in ("all", "any"):
        raise InputError(f"overlap_mask: require = {require!r}: use 'all' or 'any'")
    front = cos_axis > 1e-6
    ok = front.copy() if require == "all" else np.zeros_like(front)
    for d in np.linspace(near, far, max(2, int(n_depths))):
        pts = template_camera.projection_centre_mm + (d / np.where(front, cos_axis, 1.0))[:, None] * rays
        seen = front.copy()
        for cam in search_cameras:
            seen &= cam.in_image(cam.project(pts), margin_px)
        ok = (ok & seen) if require == "all" else (ok | seen)
    coarse = ok.reshape(len(vs), len(us))
    iv = np.minimum(np.rint(np.arange(h) / step_px).astype(int), len(vs) - 1)
    iu = np.minimum(np.rint(np.arange(w) / step_px).astype(int), len(us) - 1)
    return coarse[iv][:, iu]


def unmatched_regions(status, pixel_shift_px: float, min_area_px: float) -> np.ndarray:
    """(ny, nx) bool: the grid nodes of the connected parts (4-neighbours) of the ROI without a match (status neither
    0 nor OUTSIDE_ROI: never reached or failed) that cover at least ``min_area_px`` template pixels — where new seeds
    may restart the growing (a depth discontinuity or an occlusion ended the regions around them)."""
    from scipy import ndimage

    from dapuzzo_nb import status as S

    st = np.asarray(status)
    free = (st != 0) & (st != S.OUTSIDE_ROI)
    if not free.any():
        return np.zeros(st.shape, bool)
    lab, n = ndimage.label(free)
    area = np.bincount(lab.ravel(), minlength=n + 1) * float(pixel_shift_px) ** 2
    keep = area >= float(min_area_px)
    keep[0] = False
    return keep[lab]


def voronoi_labels(seeds_px, size_wh, raster_px: int = 5) -> np.ndarray:
    """(h, w) int32: index of the nearest seed (template pixels), evaluated on a ``raster_px`` raster
    (table C.1 "voronoi x,y"; each pixel takes the label of its raster cell's centre)."""
    s = np.asarray(seeds_px, dtype=np.float64).reshape(-1, 2)
    if len(s) == 0:
        raise InputError("voronoi_labels: no seed points")
    r = max(1, int(raster_px))
    w, h = int(size_wh[0]), int(size_wh[1])
    cu = (np.arange(w) // r) * r + (r - 1) / 2.0
    cv = (np.arange(h) // r) * r + (r - 1) / 2.0
    ucells = np.unique(cu)
    vcells = np.unique(cv)
    gu, gv = np.meshgrid(ucells, vcells)
    _, lab = cKDTree(s).query(np.c_[gu.ravel(), gv.ravel()])
    lab = lab.reshape(len(vcells), len(ucells)).astype(np.int32)
    return lab[(np.arange(h) // r)][:, (np.arange(w) // r)]


__all__ = ["polygon_mask", "overlap_mask", "voronoi_labels", "unmatched_regions"]
