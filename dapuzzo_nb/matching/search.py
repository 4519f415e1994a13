"""Approximations for LSM by normalized cross-correlation (thesis 7.1.1 step 2, 7.5.3, 4.2.3).

- :func:`ncc_search_box`: ZNCC in a search box around a centre, evaluated every ``step`` pixels
  ("search size x,y", "search step x,y" of section 7.5.3), refined at unit step around the best
  candidate and to sub-pixel by a parabola through the peak (or the grid's best alone, or with a parabola through
  its grid neighbours). Where the whole box lies inside the search image, each grid position's Σg and Σg² come
  from integral images of the box region (the same ZNCC to rounding).
- :func:`ncc_search_epipolar`: ZNCC along the epipolar curve of each template point for a depth range
  (camera model with distortion), restricted to the part of the curve inside the search image and sampled
  about every pixel there, sub-pixel by a parabola along the path. It also returns the second peak: the best
  other local maximum of the ZNCC along the curve, more than half a patch from the peak; a peak that does not
  stand out is ambiguous (repetitive texture, a long search range).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from dapuzzo_nb import status as S
from dapuzzo_nb import validation as V
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching.lsm_core import _FAST, sample
from dapuzzo_nb.threads import run_chunks

ST_ACCEPTED = S.OK
ST_INVALID = S.INVALID_INPUT
ST_TEMPLATE_BORDER = S.TEMPLATE_BORDER
ST_SEARCH_FAILED = S.SEARCH_FAILED


@dataclass(frozen=True)
class SearchResult:
    """Best correlation per point: points (n, 2) [px], zncc (n,), status (n,) (0 = found); zncc_second (n,) the
    second peak: the best other local maximum of the ZNCC more than half a patch from the peak along the search
    path (epipolar search only; NaN where there is none)."""

    points: np.ndarray
    zncc: np.ndarray
    status: np.ndarray
    zncc_second: np.ndarray | None = None

    @property
    def found(self) -> np.ndarray:
        return self.status == ST_ACCEPTED


@njit(cache=True, nogil=True, fastmath=False)
def _template_patch(tmpl, tu, tv, hx, hy, patch):
    """Zero-mean template patch into ``patch`` (bilinear if sub-pixel); returns its norm (-1: outside).

    ``sample(..., 0)`` with the literal 0 on purpose: its own compilation. The run-time-mode one is shared with the
    fastmath LSM kernels, and numba compiles a shared callee with the fastmath flags of its first caller (FMA).
    """
    h, w = tmpl.shape
    if not (tu - hx >= 0 and tv - hy >= 0 and tu + hx <= w - 1 - 1e-9 and tv + hy <= h - 1 - 1e-9):
        return -1.0
    s = 0.0
    for i in range(2 * hy + 1):
        for j in range(2 * hx + 1):
            val = sample(tmpl, tu + j - hx, tv + i - hy, 0)
            patch[i, j] = val
            s += val
    m = s / patch.size
    ss = 0.0
    for i in range(2 * hy + 1):
        for j in range(2 * hx + 1):
            patch[i, j] -= m
            ss += patch[i, j] * patch[i, j]
    return np.sqrt(ss)


@njit(cache=True, nogil=True, fastmath=False)
def _zncc_at(srch, u, v, patch, pnorm, hx, hy):
    """ZNCC of the zero-mean template patch with the search patch centred at (u, v); -2 if outside."""
    h, w = srch.shape
    if not (u - hx >= 0 and v - hy >= 0 and u + hx <= w - 1 - 1e-9 and v + hy <= h - 1 - 1e-9):
        return -2.0
    sg = 0.0
    sgg = 0.0
    sfg = 0.0
    integer = u == np.floor(u) and v == np.floor(v)
    iu = int(u) - hx
    iv = int(v) - hy
    for i in range(2 * hy + 1):
        for j in range(2 * hx + 1):
            if integer:
                g = srch[iv + i, iu + j]
            else:
                g = sample(srch, u + j - hx, v + i - hy, 0)
            sg += g
            sgg += g * g
            sfg += patch[i, j] * g
    n = patch.size
    var = sgg - sg * sg / n
    if var <= 1e-12 or pnorm <= 1e-12:
        return 0.0
    return sfg / (pnorm * np.sqrt(var))


@njit(cache=True, nogil=True, fastmath=_FAST, inline="always")
def _dot3(patch, srch, r0, c0, d, ph, pw):
    """Σ patch · srch over the (ph, pw) windows of ``srch`` (inside it) from (r0, c0), (r0, c0 + d) and
    (r0, c0 + 2d): each template value loaded once, six independent sums. Unsigned flat indices: numba's
    negative-index check on every signed index more than doubled the time (a plain vectorised dot product of a
    13-pixel row is mostly its scalar remainder)."""
    w = srch.shape[1]
    img = srch.ravel()  # views of C-contiguous arrays
    pf = patch.ravel()
    one = np.uint64(1)
    two = np.uint64(2)
    pwu = np.uint64(pw)
    du = np.uint64(d)
    du2 = du + du
    a0 = 0.0
    a1 = 0.0
    b0 = 0.0
    b1 = 0.0
    e0 = 0.0
    e1 = 0.0
    for i in range(ph):
        q0 = np.uint64((r0 + i) * w + c0)
        p0_ = np.uint64(i * pw)
        j = np.uint64(0)
        while j + two <= pwu:
            p0 = pf[p0_ + j]
            p1 = pf[p0_ + j + one]
            q = q0 + j
            a0 += p0 * img[q]
            a1 += p1 * img[q + one]
            b0 += p0 * img[q + du]
            b1 += p1 * img[q + du + one]
            e0 += p0 * img[q + du2]
            e1 += p1 * img[q + du2 + one]
            j += two
        if j < pwu:
            p0 = pf[p0_ + j]
            q = q0 + j
            a0 += p0 * img[q]
            b0 += p0 * img[q + du]
            e0 += p0 * img[q + du2]
    return a0 + a1, b0 + b1, e0 + e1


@njit(cache=True, nogil=True, fastmath=_FAST)
def _box_grid(srch, iu0, iv0, patch, pnorm, hx, hy, sx, sy, stx, sty, ii, ii2, zg):
    """(best ZNCC, du, dv) over the grid du = -sx, -sx + stx, ... ≤ sx (dv alike) of the integer positions around
    the box centre, whose region (2(sy+hy)+1) × (2(sx+hx)+1) starts at (iu0, iv0) inside ``srch``: each position's
    Σg and Σg² from integral images of the region (``ii``, ``ii2``, one larger), its Σfg directly; the same
    ZNCC as :func:`_zncc_at` (to rounding), the first of equal maxima in the same order. Every grid position's ZNCC
    into ``zg`` (grid rows, grid columns)."""
    rh = 2 * (sy + hy) + 1
    rw = 2 * (sx + hx) + 1
    for i in range(rh):
        r = 0.0
        r2 = 0.0
        row = np.uint64(iv0 + i)  # unsigned: no wrap-around checks (see _dot3)
        for j in range(rw):
            g = srch[row, np.uint64(iu0 + j)]
            r += g
            r2 += g * g
            ii[i + 1, j + 1] = ii[i, j + 1] + r
            ii2[i + 1, j + 1] = ii2[i, j + 1] + r2
    ph = 2 * hy + 1
    pw = 2 * hx + 1
    n = ph * pw
    best = -3.0
    bu = 0
    bv = 0
    for dv in range(-sy, sy + 1, sty):
        i0 = dv + sy  # the position's window rows i0 .. i0 + ph - 1 of the region
        du = -sx
        while du <= sx:
            # Σfg of three neighbouring grid positions at once where there are three
            j0 = du + sx
            nb = 3 if du + 2 * stx <= sx else 1
            if nb == 3:
                f0, f1, f2 = _dot3(patch, srch, iv0 + i0, iu0 + j0, stx, ph, pw)
            else:
                f0 = _dot3(patch, srch, iv0 + i0, iu0 + j0, 0, ph, pw)[0]
                f1 = f2 = 0.0
            for t in range(nb):
                jt = j0 + t * stx
                sfg = f0 if t == 0 else (f1 if t == 1 else f2)
                sg = ii[i0 + ph, jt + pw] - ii[i0, jt + pw] - ii[i0 + ph, jt] + ii[i0, jt]
                sgg = ii2[i0 + ph, jt + pw] - ii2[i0, jt + pw] - ii2[i0 + ph, jt] + ii2[i0, jt]
                var = sgg - sg * sg / n
                if var <= 1e-12 or pnorm <= 1e-12:
                    z = 0.0
                else:
                    z = sfg / (pnorm * np.sqrt(var))
                zg[i0 // sty, jt // stx] = z
                if z > best:
                    best = z
                    bu = du + t * stx
                    bv = dv
            du += nb * stx
    return best, bu, bv


@njit(cache=True, nogil=True, fastmath=False)
def _parabola(cm, c0, cp):
    """Vertex offset in (-0.5, 0.5) of the parabola through (-1, cm), (0, c0), (1, cp)."""
    den = cm - 2.0 * c0 + cp
    if den >= 0.0 or cm < -1.5 or cp < -1.5:
        return 0.0
    d = 0.5 * (cm - cp) / den
    return min(0.5, max(-0.5, d))


# Points are independent: one serial kernel per search over the points lo..hi, run in chunks in a thread pool
# (dapuzzo_nb.threads.run_chunks; no parallel numba code to compile).


@njit(cache=True, nogil=True, fastmath=False)
def _box_range(
    tmpl, srch, tpts, centres, hx, hy, sx, sy, stx, sty, min_zncc, refine, grid_parabola, out_pts, out_z, out_st, lo, hi
):
    """Box search of points lo..hi (see :func:`ncc_search_box`); fills out_pts [px], out_z, out_st."""
    patch = np.empty((2 * hy + 1, 2 * hx + 1))
    h, w = srch.shape
    rh = 2 * (sy + hy) + 1  # the box region: every grid position's patch
    rw = 2 * (sx + hx) + 1
    ii = np.zeros((rh + 1, rw + 1))  # its integral images of g and g²
    ii2 = np.zeros((rh + 1, rw + 1))
    zg = np.empty(((2 * sy) // sty + 1, (2 * sx) // stx + 1))  # the grid's correlations
    for k in range(lo, hi):
        out_pts[k, 0] = np.nan
        out_pts[k, 1] = np.nan
        out_z[k] = np.nan
        tu = tpts[k, 0]
        tv = tpts[k, 1]
        cu = np.round(centres[k, 0])
        cv = np.round(centres[k, 1])
        if not (np.isfinite(tu) and np.isfinite(tv) and np.isfinite(cu) and np.isfinite(cv)):
            out_st[k] = ST_INVALID
            continue
        pnorm = _template_patch(tmpl, tu, tv, hx, hy, patch)
        if pnorm < 0.0:
            out_st[k] = ST_TEMPLATE_BORDER
            continue
        best = -3.0
        bu = 0
        bv = 0
        iu0 = int(cu) - sx - hx
        iv0 = int(cv) - sy - hy
        if iu0 >= 0 and iv0 >= 0 and iu0 + rw <= w and iv0 + rh <= h:
            # the whole box inside: the grid from window sums of the box region (each position's own sums
            # otherwise: 2 of its 3 sums per pixel are shared with the neighbouring positions)
            best, bu, bv = _box_grid(srch, iu0, iv0, patch, pnorm, hx, hy, sx, sy, stx, sty, ii, ii2, zg)
        else:
            for dv in range(-sy, sy + 1, sty):
                for du in range(-sx, sx + 1, stx):
                    z = _zncc_at(srch, cu + du, cv + dv, patch, pnorm, hx, hy)
                    zg[(dv + sy) // sty, (du + sx) // stx] = z
                    if z > best:
                        best = z
                        bu = du
                        bv = dv
        # refine at unit step around the coarse best
        unit = refine or best < min_zncc
        if unit and (stx > 1 or sty > 1):
            cbu = bu
            cbv = bv
            for dv in range(cbv - sty + 1, cbv + sty):
                for du in range(cbu - stx + 1, cbu + stx):
                    if abs(du) <= sx and abs(dv) <= sy and not (du == cbu and dv == cbv):
                        z = _zncc_at(srch, cu + du, cv + dv, patch, pnorm, hx, hy)
                        if z > best:
                            best = z
                            bu = du
                            bv = dv
        if best < min_zncc or best <= -2.0:
            out_st[k] = ST_SEARCH_FAILED
            out_z[k] = best if best > -2.0 else np.nan
            continue
        u = cu + bu
        v = cv + bv
        if not refine and not grid_parabola:
            out_pts[k, 0] = u
            out_pts[k, 1] = v
            out_z[k] = best
            out_st[k] = ST_ACCEPTED
            continue
        if not unit:
            # the grid's peak to sub-pixel: a parabola through it and its grid neighbours per axis (-2: none)
            gi = (bv + sy) // sty
            gj = (bu + sx) // stx
            zl = zg[gi, gj - 1] if gj > 0 else -2.0
            zr = zg[gi, gj + 1] if gj + 1 < zg.shape[1] else -2.0
            zu = zg[gi - 1, gj] if gi > 0 else -2.0
            zd = zg[gi + 1, gj] if gi + 1 < zg.shape[0] else -2.0
            out_pts[k, 0] = u + stx * _parabola(zl, best, zr)
            out_pts[k, 1] = v + sty * _parabola(zu, best, zd)
            out_z[k] = best
            out_st[k] = ST_ACCEPTED
            continue
        zl = _zncc_at(srch, u - 1, v, patch, pnorm, hx, hy)
        zr = _zncc_at(srch, u + 1, v, patch, pnorm, hx, hy)
        zu = _zncc_at(srch, u, v - 1, patch, pnorm, hx, hy)
        zd = _zncc_at(srch, u, v + 1, patch, pnorm, hx, hy)
        out_pts[k, 0] = u + _parabola(zl, best, zr)
        out_pts[k, 1] = v + _parabola(zu, best, zd)
        out_z[k] = best
        out_st[k] = ST_ACCEPTED


@njit(cache=True, nogil=True, fastmath=False)
def _path_range(tmpl, srch, tpts, paths, hx, hy, min_zncc, out_pts, out_z, out_z2, out_st, lo, hi):
    """Epipolar-path search of points lo..hi (see :func:`ncc_search_epipolar`); fills out_pts [px], out_z, out_z2
    (the best other local maximum of the ZNCC along the path, farther than ``hx`` px from the peak), out_st."""
    m = paths.shape[1]
    patch = np.empty((2 * hy + 1, 2 * hx + 1))
    zs = np.empty(m)
    for k in range(lo, hi):
        out_pts[k, 0] = np.nan
        out_pts[k, 1] = np.nan
        out_z[k] = np.nan
        out_z2[k] = np.nan
        pnorm = _template_patch(tmpl, tpts[k, 0], tpts[k, 1], hx, hy, patch)
        if pnorm < 0.0:
            out_st[k] = ST_TEMPLATE_BORDER
            continue
        best = -3.0
        bi = -1
        for i in range(m):
            zs[i] = -2.0
            u = paths[k, i, 0]
            v = paths[k, i, 1]
            if np.isfinite(u) and np.isfinite(v):
                zs[i] = _zncc_at(srch, u, v, patch, pnorm, hx, hy)
                if zs[i] > best:
                    best = zs[i]
                    bi = i
        if bi < 0 or best < min_zncc or best <= -2.0:
            out_st[k] = ST_SEARCH_FAILED
            if best > -2.0:
                out_z[k] = best
            continue
        u = paths[k, bi, 0]
        v = paths[k, bi, 1]
        # the second peak: the best local maximum of the curve more than hx px from the peak (the main peak's
        # shoulders are not peaks)
        second = -3.0
        for i in range(m):
            if zs[i] > second and zs[i] > -2.0:
                if (i > 0 and zs[i - 1] > zs[i]) or (i < m - 1 and zs[i + 1] > zs[i]):
                    continue
                du = paths[k, i, 0] - u
                dv = paths[k, i, 1] - v
                if du * du + dv * dv > hx * hx:
                    second = zs[i]
        if second > -2.0:
            out_z2[k] = second
        if 0 < bi < m - 1:
            d = _parabola(zs[bi - 1], best, zs[bi + 1])
            j = bi + 1 if d > 0 else bi - 1
            if np.isfinite(paths[k, j, 0]) and np.isfinite(paths[k, j, 1]):
                u += abs(d) * (paths[k, j, 0] - u)
                v += abs(d) * (paths[k, j, 1] - v)
        out_pts[k, 0] = u
        out_pts[k, 1] = v
        out_z[k] = best
        out_st[k] = ST_ACCEPTED


def _xy(v, name) -> tuple[int, int]:
    x, y = (v, v) if np.isscalar(v) else tuple(v)
    return int(x), int(y)


def ncc_search_box(
    template_image,
    search_image,
    template_points,
    centres,
    *,
    patch=13,
    search_size=21,
    step=1,
    min_zncc=0.5,
    refine=True,
    grid_parabola=False,
) -> SearchResult:
    """ZNCC search in a box around ``centres`` (n, 2) [px] (thesis 7.5.3).

    patch: correlation patch size (odd, or (x, y)); search_size: box size x, y [px] (odd);
    step: search step x, y [px] (coarse grid, then with ``refine`` a unit-step refinement around the best and a
    sub-pixel parabola; without, the best grid position, as the thesis: its LSM follows; refined all the same
    where the grid's best is below ``min_zncc``, since a fine texture's peak falls off within one step);
    grid_parabola: without ``refine``, the grid's best to sub-pixel by a parabola through it and its two grid
    neighbours along each axis (``step`` px away; the vertex clipped to half a step), from the correlations the grid
    search computed (none more): the ZNCC peak position the grid resolves, a closer start for an LSM (the unit-step
    parabola where the grid's best was refined); min_zncc: minimum peak ZNCC, else status SEARCH_FAILED.
    """
    tmpl = V.image(template_image, "template_image", min_size=3)
    srch = V.image(search_image, "search_image", min_size=3)
    tp = V.points(template_points, "template_points")
    c = V.points(centres, "centres", n=len(tp))
    px, py = _xy(patch, "patch")
    sx, sy = _xy(search_size, "search_size")
    stx, sty = _xy(step, "step")
    for name, v in (("patch", px), ("patch", py), ("search_size", sx), ("search_size", sy)):
        if v < 1 or v % 2 == 0:
            raise InputError(f"ncc_search_box: {name} = {v} must be odd and >= 1")
    if px < 3 or py < 3:
        raise InputError(f"ncc_search_box: patch = {patch} must be >= 3")
    if stx < 1 or sty < 1:
        raise InputError(f"ncc_search_box: step = {step} must be >= 1")
    n = len(tp)
    pts = np.empty((n, 2))
    z = np.empty(n)
    st = np.empty(n, dtype=np.int32)
    args = (
        tmpl,
        srch,
        tp,
        c,
        px // 2,
        py // 2,
        sx // 2,
        sy // 2,
        stx,
        sty,
        float(min_zncc),
        bool(refine),
        bool(grid_parabola),
        pts,
        z,
        st,
    )
    run_chunks(lambda lo, hi: _box_range(*args, lo, hi), n, min_chunk=64)
    return SearchResult(pts, z, st)


def epipolar_paths(
    template_camera,
    search_camera,
    template_points,
    depth_range_mm,
    spacing_px=1.0,
    max_samples=2000,
    *,
    clip_margin_px: float | None = None,
):
    """Epipolar curves (n, m, 2) of the template points for the depth range, ~``spacing_px`` apart.

    Depths along the template viewing direction [mm]; NaN where behind the search camera. m is chosen
    from the longest curve so that neighbouring samples are at most about ``spacing_px`` apart.
    clip_margin_px: keep of each curve only the depths at which it lies inside the search image (this far from
    its border, one coarse step more at each end): a wide depth range (a scene of unknown depth) then costs
    only the part of the curve that can match, sampled as densely as a short one.
    """
    tp = V.points(template_points, "template_points")
    near, far = map(float, depth_range_mm)
    if not (0 < near < far) or not np.isfinite(far):
        raise InputError(f"depth_range_mm = {depth_range_mm}: must satisfy 0 < near < far < inf")
    rays = template_camera.rays(tp)
    cos_axis = rays @ template_camera.viewing_direction
    n = len(tp)

    def curves(inv):
        # uniform in inverse depth: image spacing along the curve is then nearly uniform; inv (n, m) [1/mm]
        pts = (
            template_camera.projection_centre_mm[None, None, :]
            + ((1.0 / inv)[:, :, None] / cos_axis[:, None, None]) * rays[:, None, :]
        )
        return search_camera.project(pts.reshape(-1, 3)).reshape(n, inv.shape[1], 2)

    a = np.full(n, 1.0 / near)
    b = np.full(n, 1.0 / far)
    m0 = 16 if clip_margin_px is None else 257
    inv0 = np.linspace(a, b, m0, axis=1)
    c = curves(inv0)
    if clip_margin_px is not None and n:
        w, h = search_camera.size
        e = float(clip_margin_px)
        with np.errstate(invalid="ignore"):
            inside = (c[..., 0] >= e) & (c[..., 0] <= w - 1 - e) & (c[..., 1] >= e) & (c[..., 1] <= h - 1 - e)
        seen = inside.any(axis=1)
        lo = np.where(seen, np.maximum(np.argmax(inside, axis=1) - 1, 0), 0)
        hi = np.where(seen, np.minimum(m0 - np.argmax(inside[:, ::-1], axis=1), m0 - 1), 1)
        rows = np.arange(n)
        a, b = inv0[rows, lo], inv0[rows, hi]
        inv0 = np.linspace(a, b, 64, axis=1)
        c = curves(inv0)
    seg = np.linalg.norm(np.diff(c, axis=1), axis=2)
    longest = np.nanmax(np.nansum(seg, axis=1)) if n and np.isfinite(seg).any() else 0.0
    m = int(min(max_samples, max(2, np.ceil(1.3 * longest / spacing_px) + 1)))
    return curves(np.linspace(a, b, m, axis=1))


def ncc_search_epipolar(
    template_image,
    search_image,
    template_points,
    template_camera,
    search_camera,
    depth_range_mm,
    *,
    patch=13,
    min_zncc=0.5,
    spacing_px=1.0,
) -> SearchResult:
    """ZNCC along each template point's epipolar curve for ``depth_range_mm`` (thesis 4.2.3)."""
    tmpl = V.image(template_image, "template_image", min_size=3)
    srch = V.image(search_image, "search_image", min_size=3)
    tp = V.points(template_points, "template_points")
    px, py = _xy(patch, "patch")
    if px < 3 or py < 3 or px % 2 == 0 or py % 2 == 0:
        raise InputError(f"ncc_search_epipolar: patch = {patch} must be odd and >= 3")
    paths = epipolar_paths(
        template_camera, search_camera, tp, depth_range_mm, spacing_px, clip_margin_px=max(px, py) // 2
    )
    paths = np.ascontiguousarray(paths)
    n = len(tp)
    pts = np.empty((n, 2))
    z = np.empty(n)
    z2 = np.empty(n)
    st = np.empty(n, dtype=np.int32)
    args = (tmpl, srch, tp, paths, px // 2, py // 2, float(min_zncc), pts, z, z2, st)
    run_chunks(lambda lo, hi: _path_range(*args, lo, hi), n, min_chunk=64)
    return SearchResult(pts, z, st, z2)
