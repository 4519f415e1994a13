"""Grid filters (thesis 4.3.1, 4.3.2) against straightforward NumPy references on random grids."""

import numpy as np
import pytest

from dapuzzo_nb.matching import lsm_core as K
from dapuzzo_nb.matching.filters import grid_regularization, neighbourhood_filter
from dapuzzo_nb.status import FILTER_NEIGHBOURHOOD as ST_FILTER_NEIGHBOURHOOD

AFF = (K.OUT_A0 + 1, K.OUT_A0 + 2, K.OUT_A0 + 4, K.OUT_A0 + 5)  # a1 a2 b1 b2


def _median(values):
    s = np.sort(np.asarray(values, dtype=np.float64))  # NaN last
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


def _nb_reference(status, out, ps, grid_size, tol_px, tol_aff):
    """The neighbourhood filter as written in the module docstring, with np.sort medians."""
    ny, nx, k, _ = out.shape
    radius = max(1, int(round(0.5 * grid_size / ps)))
    stride = max(1, radius // 2)
    h = radius // stride
    new = status.copy()
    ps = float(ps)
    for iy in range(ny):
        for ix in range(nx):
            if status[iy, ix] != 0:
                continue
            bad = False
            for j in range(k):
                o = out[iy, ix, j]
                if o[K.OUT_STATUS] != 0:
                    continue
                pu, pv, aff = [], [], []
                for jy in range(iy - h * stride, iy + h * stride + 1, stride):
                    for jx in range(ix - h * stride, ix + h * stride + 1, stride):
                        if not (0 <= jy < ny and 0 <= jx < nx) or (jy, jx) == (iy, ix):
                            continue
                        on = out[jy, jx, j]
                        if status[jy, jx] != 0 or on[K.OUT_STATUS] != 0:
                            continue
                        dx = (ix - jx) * ps
                        dy = (iy - jy) * ps
                        with np.errstate(invalid="ignore"):  # inf · 0
                            pu.append(on[K.OUT_U] + on[K.OUT_A0 + 1] * dx + on[K.OUT_A0 + 2] * dy)
                            pv.append(on[K.OUT_V] + on[K.OUT_A0 + 4] * dx + on[K.OUT_A0 + 5] * dy)
                        aff.append(on[list(AFF)])
                if len(pu) < 3:
                    continue
                du = o[K.OUT_U] - _median(pu)
                dv = o[K.OUT_V] - _median(pv)
                aff = np.array(aff)
                if np.sqrt(du * du + dv * dv) > tol_px or any(
                    abs(o[c] - _median(aff[:, q])) > tol_aff for q, c in enumerate(AFF)
                ):
                    bad = True
            if bad:
                new[iy, ix] = ST_FILTER_NEIGHBOURHOOD
    return new


def _random_grid(rng, ny, nx, k, ps, *, quantum=None, nan=0.0, inf=0.0):
    vv, uu = np.mgrid[0:ny, 0:nx].astype(float)
    out = np.zeros((ny, nx, k, K.N_OUT))
    for j in range(k):
        a = rng.normal([1.0, 0.0, 0.0, 1.0], 0.05, (ny, nx, 4))
        out[:, :, j, AFF[0]], out[:, :, j, AFF[1]], out[:, :, j, AFF[2]], out[:, :, j, AFF[3]] = np.moveaxis(a, 2, 0)
        out[:, :, j, K.OUT_U] = ps * uu * 1.05 + 3.0 + rng.normal(0, 0.3, (ny, nx))
        out[:, :, j, K.OUT_V] = ps * vv + 2.0 + rng.normal(0, 0.3, (ny, nx))
    blunders = rng.random(out.shape[:3]) < 0.05
    out[..., K.OUT_U][blunders] += rng.normal(0, 3.0, blunders.sum())
    if quantum:  # many exact ties and |o − median| exactly at the tolerances
        out = np.round(out / quantum) * quantum
    out[..., K.OUT_STATUS] = np.where(rng.random(out.shape[:3]) < 0.15, 3.0, 0.0)
    if nan:
        out[..., : K.OUT_STATUS][rng.random(out[..., : K.OUT_STATUS].shape) < nan] = np.nan
    if inf:
        out[..., : K.OUT_STATUS][rng.random(out[..., : K.OUT_STATUS].shape) < inf] = np.inf
    status = np.where(rng.random((ny, nx)) < 0.15, 5, 0).astype(np.int64)
    return status, out


@pytest.mark.parametrize("seed", range(6))
def test_neighbourhood_filter_matches_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    ps = int(rng.integers(1, 4))
    ny, nx, k = int(rng.integers(8, 24)), int(rng.integers(8, 24)), int(rng.integers(1, 4))
    quantum = (None, 0.05, 0.25)[seed % 3]
    status, out = _random_grid(
        rng, ny, nx, k, ps, quantum=quantum, nan=0.01 if seed % 2 else 0.0, inf=0.005 if seed == 5 else 0.0
    )
    counts = set()
    for grid_size in (2, 5, 9, 15, 21):  # 3 x 3 .. 5 x 5 neighbourhoods, every neighbour count incl. even ones
        for tol_px, tol_aff in ((1.0, 0.2), (0.5, 0.05), (0.25, 0.25), (3.0, 1.0)):
            ref = _nb_reference(status, out, ps, grid_size, tol_px, tol_aff)
            got = neighbourhood_filter(status, out, ps, grid_size, tol_px=tol_px, tol_affine=tol_aff)
            assert got.dtype == np.int64 and np.array_equal(got, ref), (grid_size, tol_px, tol_aff)
            counts.add(int((ref == ST_FILTER_NEIGHBOURHOOD).sum()))
    assert len(counts) > 1  # the tolerances matter: nodes are removed and kept


def test_neighbourhood_filter_even_and_odd_neighbour_counts():
    """A 3 x 3 neighbourhood (grid size 2 px, pixel shift 1): interior nodes have 8 neighbours, edges 5, corners 3."""
    ny, nx = 4, 5
    out = np.zeros((ny, nx, 1, K.N_OUT))
    vv, uu = np.mgrid[0:ny, 0:nx].astype(float)
    out[..., 0, K.OUT_U] = uu
    out[..., 0, K.OUT_V] = vv
    out[..., 0, AFF[0]] = 1.0
    out[..., 0, AFF[3]] = 1.0
    status = np.zeros((ny, nx), np.int64)
    assert (neighbourhood_filter(status, out, 1, 2) == 0).all()
    # node (1, 1): 8 neighbours; four of them predict u + 0.8, four u: median of the even count = u + 0.4
    for jy, jx in ((0, 0), (0, 1), (0, 2), (1, 0)):
        out[jy, jx, 0, K.OUT_U] += 0.8
    for tol, removed in ((0.45, False), (0.35, True)):
        r = neighbourhood_filter(status, out, 1, 2, tol_px=tol)
        assert (r[1, 1] == ST_FILTER_NEIGHBOURHOOD) == removed, tol
        assert np.array_equal(r, _nb_reference(status, out, 1, 2, tol, 0.2))


def test_grid_regularization_leaves_its_input_alone():
    rng = np.random.default_rng(7)
    status, out = _random_grid(rng, 16, 16, 2, 2)
    out[5, 6, 0, K.OUT_U] += 9.0  # folds
    before = status.copy()
    first = grid_regularization(status, out, 2)
    assert np.array_equal(status, before)
    assert np.array_equal(grid_regularization(status, out, 2), first)
    assert (first[status != 0] == status[status != 0]).all() and (first != status).any()
