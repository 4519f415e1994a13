"""Post-processing of the dense grid: grid regularization (thesis 4.3.1, fig. 6.7) and the
neighbourhood filter (4.3.2). Rebuilt as written down in docs/matching.md.

Both work on the template grid of :class:`~dapuzzo_nb.matching.growing.GrowResult` and return a new
node status array: removed nodes get ``status.FILTER_GRID`` or ``status.FILTER_NEIGHBOURHOOD``.

- grid regularization: in every search image the matched points must form a regular, unfolded grid
  like the template's: a node is removed when the search-image grid folds at it (the quadrilateral to
  its right and lower neighbours has the opposite orientation of the template's, or a side is shorter
  than 1/4 or longer than 4× the template side), or when fewer than ``min_neighbours`` of its eight
  neighbours are matched (isolated points and one-node spurs). Repeated until nothing changes.
- neighbourhood filter: every matched neighbour n within half a ``grid size`` (sampled on at most
  a 5 × 5 sub-grid) predicts the node's
  search position by its affine, p_n + A_n (x − x_n); a node whose position is farther than ``tol_px``
  from the median prediction, or whose a1 a2 b1 b2 differ from the neighbours' medians by more than
  ``tol_affine``, is removed (needs ≥ 3 neighbours, else kept).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dapuzzo_nb import status as S
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching import lsm_core as K


@njit(cache=True, nogil=True, fastmath=False)
def _grid_pass(status, out, ps, min_nb, new):
    ny, nx = status.shape
    k = out.shape[2]
    changed = 0
    for iy in range(ny):
        for ix in range(nx):
            new[iy, ix] = status[iy, ix]
            if status[iy, ix] != 0:
                continue
            cnt = 0
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    if dx == 0 and dy == 0:
                        continue
                    jy = iy + dy
                    jx = ix + dx
                    if 0 <= jy < ny and 0 <= jx < nx and status[jy, jx] == 0:
                        cnt += 1
            bad = cnt < min_nb
            if not bad and ix + 1 < nx and iy + 1 < ny and status[iy, ix + 1] == 0 and status[iy + 1, ix] == 0:
                for j in range(k):
                    if (
                        out[iy, ix, j, K.OUT_STATUS] != 0
                        or out[iy, ix + 1, j, K.OUT_STATUS] != 0
                        or out[iy + 1, ix, j, K.OUT_STATUS] != 0
                    ):
                        continue
                    ux = out[iy, ix + 1, j, K.OUT_U] - out[iy, ix, j, K.OUT_U]
                    vx = out[iy, ix + 1, j, K.OUT_V] - out[iy, ix, j, K.OUT_V]
                    uy = out[iy + 1, ix, j, K.OUT_U] - out[iy, ix, j, K.OUT_U]
                    vy = out[iy + 1, ix, j, K.OUT_V] - out[iy, ix, j, K.OUT_V]
                    cross = ux * vy - vx * uy  # template: (ps, 0) x (0, ps) = ps² > 0 (v down, same handedness)
                    lx = np.sqrt(ux * ux + vx * vx)
                    ly = np.sqrt(uy * uy + vy * vy)
                    if cross <= 0.0 or lx < 0.25 * ps or ly < 0.25 * ps or lx > 4.0 * ps or ly > 4.0 * ps:
                        bad = True
                        break
            if bad:
                new[iy, ix] = S.FILTER_GRID
                changed += 1
    return changed


def grid_regularization(status, out, pixel_shift: int, *, min_neighbours: int = 2, max_passes: int = 5) -> np.ndarray:
    """New (ny, nx) status with folded / isolated grid nodes set to ``status.FILTER_GRID`` (thesis 4.3.1)."""
    st = np.array(status, dtype=np.int64, order="C")  # a copy: the passes swap buffers, ``status`` stays untouched
    o = np.ascontiguousarray(out, dtype=np.float64)
    if o.ndim != 4 or o.shape[:2] != st.shape or o.shape[3] != K.N_OUT:
        raise InputError(f"grid_regularization: out {o.shape} does not fit status {st.shape}")
    if not (1 <= int(min_neighbours) <= 8):
        raise InputError(f"grid_regularization: min_neighbours = {min_neighbours} must be in 1..8")
    new = np.empty_like(st)
    for _ in range(int(max_passes)):
        changed = _grid_pass(st, o, float(pixel_shift), int(min_neighbours), new)
        st, new = new, st
        if changed == 0:
            break
    return st


@njit(cache=True, nogil=True, fastmath=False)
def _median(buf, n):
    """Median of buf[:n] with NaN sorted last (as np.sort), the mean of the two middle values for even n.

    Sorts buf[:n] in place: NaN to the back, an insertion sort of the rest (n <= 25: no allocation, no quicksort).
    """
    p = 0
    for i in range(n):
        x = buf[i]
        if x == x:
            buf[p] = x
            p += 1
    for i in range(p, n):
        buf[i] = np.nan
    for i in range(1, p):
        x = buf[i]
        j = i - 1
        while j >= 0 and buf[j] > x:
            buf[j + 1] = buf[j]
            j -= 1
        buf[j + 1] = x
    if n % 2 == 1:
        return buf[n // 2]
    return 0.5 * (buf[n // 2 - 1] + buf[n // 2])


@njit(cache=True, nogil=True, fastmath=False)
def _dev_bound(o, buf, n):
    """Upper bound of |o − median(buf[:n])| as computed in float64 by :func:`_median`; NaN when none is known.

    The median (or NaN) lies in [min, max] of buf and x ↦ fl(o − x) is monotone, so |fl(o − median)| is at most
    max(|fl(o − max)|, |fl(o − min)|): where that passes the tolerance, the sort is not needed (same decision).
    """
    lo = buf[0]
    hi = buf[0]
    for i in range(1, n):
        x = buf[i]
        if x < lo:
            lo = x
        if x > hi:
            hi = x
    a = o - hi
    b = o - lo
    if a != a or b != b:
        return np.nan
    a = abs(a)
    b = abs(b)
    return a if a > b else b


@njit(cache=True, nogil=True, fastmath=False)
def _nb_filter(status, out, ps, h, stride, tol_px, tol_aff, new, buf):
    """Neighbourhood filter of the grid (ny, nx): neighbours at ±h·stride nodes; fills ``new``, returns the number
    removed.

    buf (6, (2h + 1)²): rows predicted u, v [px], a1, a2, b1, b2 of the neighbours (scratch).
    """
    ny, nx = status.shape
    k = out.shape[2]
    removed = 0
    for iy in range(ny):
        for ix in range(nx):
            new[iy, ix] = status[iy, ix]
            if status[iy, ix] != 0:
                continue
            bad = False
            for j in range(k):
                if out[iy, ix, j, K.OUT_STATUS] != 0:
                    continue
                c = np.int64(0)  # not the literal 0: the callees would be compiled twice
                for ty in range(-h, h + 1):
                    jy = iy + ty * stride
                    if jy < 0 or jy >= ny:
                        continue
                    for tx in range(-h, h + 1):
                        jx = ix + tx * stride
                        if jx < 0 or jx >= nx:
                            continue
                        if (jx == ix and jy == iy) or status[jy, jx] != 0 or out[jy, jx, j, K.OUT_STATUS] != 0:
                            continue
                        dx = (ix - jx) * ps
                        dy = (iy - jy) * ps
                        on = out[jy, jx, j]
                        a1 = on[K.OUT_A0 + 1]
                        a2 = on[K.OUT_A0 + 2]
                        b1 = on[K.OUT_A0 + 4]
                        b2 = on[K.OUT_A0 + 5]
                        buf[0, c] = on[K.OUT_U] + a1 * dx + a2 * dy
                        buf[1, c] = on[K.OUT_V] + b1 * dx + b2 * dy
                        buf[2, c] = a1
                        buf[3, c] = a2
                        buf[4, c] = b1
                        buf[5, c] = b2
                        c += 1
                if c < 3:
                    continue
                # position: |p − median prediction| [px]; the bound first, the medians only where it does not decide
                o = out[iy, ix, j]
                eu = _dev_bound(o[K.OUT_U], buf[0], c)
                ev = _dev_bound(o[K.OUT_V], buf[1], c)
                if not (np.sqrt(eu * eu + ev * ev) <= tol_px):
                    du = o[K.OUT_U] - _median(buf[0], c)
                    dv = o[K.OUT_V] - _median(buf[1], c)
                    if np.sqrt(du * du + dv * dv) > tol_px:
                        bad = True
                        break
                # a1 a2 b1 b2 (out columns A0 + 1, 2, 4, 5 in buf rows 2..5)
                for q in range(2, 6):
                    oq = o[K.OUT_A0 + q - 1 + q // 4]
                    if not (_dev_bound(oq, buf[q], c) <= tol_aff) and abs(oq - _median(buf[q], c)) > tol_aff:
                        bad = True
                        break
                if bad:
                    break
            if bad:
                new[iy, ix] = S.FILTER_NEIGHBOURHOOD
                removed += 1
    return removed


def neighbourhood_filter(
    status, out, pixel_shift: int, grid_size_px: int, *, tol_px: float = 0.5, tol_affine: float = 0.2
) -> np.ndarray:
    """New (ny, nx) status with nodes that disagree with their neighbours set to ``FILTER_NEIGHBOURHOOD`` (4.3.2).

    Neighbours: matched nodes within ±grid_size_px/2 [px]; tol_px [px] on the position, tol_affine on a1 a2 b1 b2.
    """
    st = np.ascontiguousarray(status, dtype=np.int64)
    o = np.ascontiguousarray(out, dtype=np.float64)
    if o.ndim != 4 or o.shape[:2] != st.shape or o.shape[3] != K.N_OUT:
        raise InputError(f"neighbourhood_filter: out {o.shape} does not fit status {st.shape}")
    for name, v in (
        ("tol_px", tol_px),
        ("tol_affine", tol_affine),
        ("grid_size_px", grid_size_px),
        ("pixel_shift", pixel_shift),
    ):
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"neighbourhood_filter: {name} = {v} must be > 0")
    radius = max(1, int(round(0.5 * float(grid_size_px) / float(pixel_shift))))
    stride = max(1, radius // 2)  # at most 5 x 5 neighbours: the median needs no more
    h = radius // stride
    new = np.empty_like(st)
    _nb_filter(
        st, o, float(pixel_shift), h, stride, float(tol_px), float(tol_affine), new, np.empty((6, (2 * h + 1) ** 2))
    )
    return new


__all__ = [
    "grid_regularization",
    "neighbourhood_filter",
]
