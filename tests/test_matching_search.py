"""NCC approximation searches (box with step, epipolar segment) on exact analytic images."""

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching import LSMParams, epipolar_lines, match_points
from dapuzzo_nb.matching.search import ncc_search_box, ncc_search_epipolar
from dapuzzo_nb.matching.testing import render_plane_view, speckle_pattern, warp_from_search
from dapuzzo_nb.status import Status

SIZE = 160


@pytest.fixture(scope="module")
def pair():
    pat = speckle_pattern(SIZE, seed=21)
    t = np.array([7.3, -4.6])
    T = pat.render((SIZE, SIZE))
    S = pat.render((SIZE, SIZE), warp_from_search(np.eye(2), t))
    return T, S, t


def _grid(step=16, margin=30):
    g = np.arange(margin, SIZE - margin + 1, step, dtype=float)
    uu, vv = np.meshgrid(g, g)
    return np.column_stack([uu.ravel(), vv.ravel()])


@pytest.mark.parametrize("step", [1, 2, 3])
def test_box_search_finds_the_shift(pair, step):
    T, S, t = pair
    tp = _grid()
    r = ncc_search_box(T, S, tp, tp, patch=13, search_size=21, step=step, min_zncc=0.7)
    assert r.found.all()
    err = r.points - (tp + t)
    assert np.abs(err).max() < 0.3, np.abs(err).max()
    assert (r.zncc > 0.9).all()
    # the approximation is within LSM's pull-in range
    m = match_points(T, S, tp, r.points)
    assert m.accepted.all() and np.abs(m.points - (tp + t)).max() < 0.15


def test_box_search_failures(pair):
    T, S, t = pair
    tp = _grid()
    # truth outside the box (half size 3 < shift 7.3): the peak is low, status SEARCH_FAILED
    r = ncc_search_box(T, S, tp, tp, search_size=7, min_zncc=0.7)
    assert (r.status == Status.SEARCH_FAILED).mean() > 0.9  # speckle can hold a chance peak
    assert np.isnan(r.points[~r.found]).all() and np.isfinite(r.zncc).all()
    r = ncc_search_box(T, S, [[3.0, 50.0]], [[50.0, 50.0]])
    assert r.status[0] == Status.TEMPLATE_BORDER and np.isnan(r.points).all()
    with pytest.raises(InputError, match="search_size"):
        ncc_search_box(T, S, tp, tp, search_size=20)
    with pytest.raises(InputError, match="centres"):
        ncc_search_box(T, S, tp, tp[:2])


def _zncc_brute(T, S, tu, tv, u, v, h=6):
    """ZNCC of the bilinear template patch at (tu, tv) with the integer search patch at (u, v), in numpy."""
    from scipy.ndimage import map_coordinates

    jj, ii = np.meshgrid(np.arange(-h, h + 1), np.arange(-h, h + 1))
    f = map_coordinates(T, [tv + ii, tu + jj], order=1)
    g = S[int(v) - h : int(v) + h + 1, int(u) - h : int(u) + h + 1]
    f = f - f.mean()
    g = g - g.mean()
    return (f * g).sum() / np.sqrt((f * f).sum() * (g * g).sum())


def test_box_grid_is_the_zncc_of_every_position_inside_and_at_the_border(pair):
    """The grid from the box region's window sums (box inside) and position by position (box crossing the border)
    both find the brute-force best grid position and its ZNCC; the grid parabola moves the peak towards the
    true shift by less than half a step."""
    T, S, t = pair
    tp = np.array([[60.4, 70.7], [90.2, 50.9], [8.5, 80.3]])
    c = tp + t + np.array([1.2, -0.7])
    c[2, 0] = 10.0  # this box's left column of positions (u = 5) reaches past the border: position by position
    r = ncc_search_box(T, S, tp, c, patch=13, search_size=11, step=2, min_zncc=0.3, refine=False)
    assert r.found.all()
    for k in range(len(tp)):
        cu, cv = np.round(c[k])
        best = max(
            (_zncc_brute(T, S, *tp[k], cu + du, cv + dv), cu + du, cv + dv)
            for dv in range(-5, 6, 2)
            for du in range(-5, 6, 2)
            if cu + du - 6 >= 0
        )
        assert r.points[k] == pytest.approx(best[1:], abs=0)
        assert r.zncc[k] == pytest.approx(best[0], abs=1e-12)
    p = ncc_search_box(T, S, tp, c, patch=13, search_size=11, step=2, min_zncc=0.3, refine=False, grid_parabola=True)
    assert p.zncc == pytest.approx(r.zncc, abs=0)
    assert np.abs(p.points - r.points).max() <= 1.0
    truth = tp + t
    assert np.abs(p.points - truth).sum() < np.abs(r.points - truth).sum()


@pytest.fixture(scope="module")
def stereo():
    from dapuzzo_nb.synth.rigs import rig

    left, centre, _ = rig("validation-triplet")
    pat = speckle_pattern(600, seed=0, density=0.1)
    plane = ((-150.0, 0.0, -140.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0), 2.0)
    return left, centre, render_plane_view(pat, left, *plane), render_plane_view(pat, centre, *plane)


def _truth(left, centre, tp):
    rays = left.rays(tp)
    C = left.projection_centre_mm
    lam = -C[1] / rays[:, 1]  # plane Y = 0
    return centre.project(C + lam[:, None] * rays)


def test_epipolar_search_and_constrained_lsm_on_a_distorted_stereo_pair(stereo):
    left, centre, TL, SC = stereo
    g = np.arange(200.0, 441.0, 40.0)
    uu, vv = np.meshgrid(g, np.arange(160.0, 321.0, 40.0))
    tp = np.column_stack([uu.ravel(), vv.ravel()])
    truth = _truth(left, centre, tp)
    r = ncc_search_epipolar(TL, SC, tp, left, centre, (900.0, 1300.0), min_zncc=0.6)
    assert r.found.all(), r.status
    assert np.abs(r.points - truth).max() < 1.0, np.abs(r.points - truth).max()
    epi = epipolar_lines(left, centre, tp, (900.0, 1300.0), near_points=r.points)
    m = match_points(
        TL, SC, tp, r.points, epipolar=epi, params=LSMParams(max_epipolar_px=0.2, interpolation="bspline3")
    )
    assert m.accepted.all(), m.status_names
    # perspective of a tilted view: the affine model absorbs it; distortion included in the lines
    assert np.abs(m.points - truth).max() < 0.02, np.abs(m.points - truth).max()
    assert np.abs(m.epipolar_distance).max() < 0.02
    # a depth range that excludes the surface: no correlation peak
    r = ncc_search_epipolar(TL, SC, tp, left, centre, (400.0, 600.0), min_zncc=0.8)
    assert (r.status == Status.SEARCH_FAILED).all()


def test_one_thread_and_the_thread_pool_agree(pair, stereo, monkeypatch):
    """The searches run the same serial kernel in one thread or on chunks of points in a thread pool: the same
    results."""
    import numba

    def both(f, *args, **kw):
        old = numba.get_num_threads()
        numba.set_num_threads(1)
        try:
            a = f(*args, **kw)
        finally:
            numba.set_num_threads(old)
        b = f(*args, **kw)
        for x, y in ((a.points, b.points), (a.zncc, b.zncc), (a.status, b.status)):
            assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True)
        return a

    T, S, t = pair
    tp = np.vstack([_grid(step=8), [[3.0, 50.0], [50.0, 50.0]]])  # 170 points over 11 chunks, one at the border
    c = tp.copy()
    c[-1] = np.nan
    r = both(ncc_search_box, T, S, tp, c, search_size=(15, 21), step=(2, 3), min_zncc=0.7)
    assert {Status.OK, Status.TEMPLATE_BORDER, Status.INVALID_INPUT} <= set(r.status.tolist())
    left, centre, TL, SC = stereo
    g = np.arange(60.0, 600.0, 30.0)
    uu, vv = np.meshgrid(g, np.arange(40.0, 460.0, 60.0))
    tp = np.vstack([np.column_stack([uu.ravel(), vv.ravel()]), [[3.0, 100.0]]])
    r = both(ncc_search_epipolar, TL, SC, tp, left, centre, (900.0, 1300.0), min_zncc=0.6)
    assert r.found.sum() > 100 and r.status[-1] == Status.TEMPLATE_BORDER
