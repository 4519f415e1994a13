"""Least squares matching on exact analytic speckle pairs (anchors.md §3; thesis 4.2.3)."""

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching import LSMParams, LSMStatus, epipolar_lines, match_points
from dapuzzo_nb.matching import lsm_kernels as K
from dapuzzo_nb.matching.testing import speckle_pattern, warp_from_search

SIZE = 120


@pytest.fixture(scope="module")
def pattern():
    return speckle_pattern(SIZE, seed=3)


def _pair(pattern, A=None, t=(0.0, 0.0), gain=1.0, offset=0.0, noise=0.0, seed=0):
    A = np.eye(2) if A is None else A
    rng = np.random.default_rng(seed)
    T = pattern.render((SIZE, SIZE))
    S = gain * pattern.render((SIZE, SIZE), warp_from_search(A, t)) + offset
    if noise:
        T = T + rng.normal(0, noise, T.shape)
        S = S + rng.normal(0, noise, S.shape)
    return T, S


def _grid(step=9, margin=20):
    g = np.arange(margin, SIZE - margin + 1, step, dtype=float)
    uu, vv = np.meshgrid(g, g)
    return np.column_stack([uu.ravel(), vv.ravel()])


def test_pure_shift_noise_free_converges_to_truth(pattern):
    t = np.array([0.37, -0.61])
    T, S = _pair(pattern, t=t)
    tp = _grid()
    rng = np.random.default_rng(1)
    approx = tp + t + rng.uniform(-1, 1, tp.shape)
    # bilinear resampling of a sharp speckle (sigma 1.6 px) leaves interpolation error; B-spline not
    cases = (("bilinear", 0.03, 0.15, 0.04), ("bicubic", 0.01, 0.04, 0.01), ("bspline3", 0.003, 0.01, 0.003))
    for interp, tol_rms, tol_max, tol_aff in cases:
        r = match_points(T, S, tp, approx, interpolation=interp)
        assert (r.status == LSMStatus.ACCEPTED).all(), r.status_names
        err = r.points - (tp + t)
        assert np.sqrt((err**2).mean()) < tol_rms, (interp, np.sqrt((err**2).mean()))
        assert np.abs(err).max() < tol_max, (interp, np.abs(err).max())
        assert np.allclose(r.affine[:, [1, 5]], 1.0, atol=tol_aff), interp
        assert (r.iterations >= 2).all() and (r.iterations < 20).all()
        assert np.isfinite(r.sigma_xy).all() and (r.zncc > 0.99).all()


def test_single_point_kernel_interface(pattern):
    t = np.array([1.2, 0.4])
    T, S = _pair(pattern, t=t)
    cfg = LSMParams().config("bilinear")
    cfg[K.CFG_EPI_WEIGHT] = 0.0
    out = np.empty(K.N_OUT)
    init = np.array([60.0 + t[0] + 0.5, 1, 0, 60.0 + t[1] - 0.5, 0, 1, 0, 1])
    st = K.lsm_point(T, S, 60.0, 60.0, init, cfg, np.zeros(4), out)
    assert st == 0 and out[K.OUT_STATUS] == 0
    assert abs(out[K.OUT_U] - 61.2) < 0.05 and abs(out[K.OUT_V] - 60.4) < 0.05
    assert out[K.OUT_A0] == out[K.OUT_U] and out[K.OUT_A0 + 3] == out[K.OUT_V]
    assert abs(out[K.OUT_SHIFT_U] - (out[K.OUT_U] - init[0])) < 1e-12
    assert out[K.OUT_N_PARAMS] == 8


def test_bad_input_raises(pattern):
    T, S = _pair(pattern)
    with pytest.raises(InputError, match="approx_points"):
        match_points(T, S, np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(InputError, match="patch"):
        match_points(T, S, np.zeros((1, 2)), np.zeros((1, 2)), patch=12)
    with pytest.raises(InputError, match="search_image"):
        match_points(T, S[..., None], np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(InputError, match="interpolation"):
        match_points(T, S, np.zeros((1, 2)), np.zeros((1, 2)), interpolation="nearest")
    r = match_points(T, S, [[60.0, 60.0]], [[np.nan, 60.0]])
    assert r.status[0] == LSMStatus.INVALID_INPUT


def _stripes(t_u, seed=4):
    """Texture along u only (exact): f(u, v) = 128 + Σ a_k exp(-(u - t_u - c_k)² / 2σ²)."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(-10, SIZE + 10, 60)
    a = rng.normal(0, 40, 60)
    u = np.arange(SIZE, dtype=float)
    row = 128 + (a[None, :] * np.exp(-((u[:, None] - t_u - c[None, :]) ** 2) / (2 * 1.8**2))).sum(axis=1)
    return np.tile(row, (SIZE, 1))


def test_epipolar_constraint_makes_one_dimensional_texture_determinable():
    T = _stripes(0.0)
    S = _stripes(0.8)
    tp = _grid(step=15)
    truth = tp + (0.8, 0.0)
    approx = truth + (0.4, -0.7)
    r = match_points(T, S, tp, approx)
    assert (r.status == LSMStatus.SINGULAR).all()
    ang = np.deg2rad(35.0)
    epi = np.column_stack(
        [
            truth + 3.0 * np.array([np.cos(ang), np.sin(ang)]),
            np.full(len(tp), np.cos(ang)),
            np.full(len(tp), np.sin(ang)),
        ]
    )
    r = match_points(T, S, tp, approx, epipolar=epi, params=LSMParams(max_sigma_xy=0.5), interpolation="bspline3")
    assert r.accepted.all(), r.status_names
    assert np.abs(r.points - truth).max() < 0.02
    assert np.abs(r.epipolar_distance).max() < 1e-3
    assert (r.n_params == 6).all()  # b1, b2 suppressed (no texture along v)


def test_epipolar_distance_check(pattern):
    t = np.array([0.4, 0.2])
    T, S = _pair(pattern, t=t)
    tp = _grid()
    truth = tp + t
    # a line 3 px off the truth: the texture wins and the point is rejected by max_epipolar_px
    epi = np.column_stack([truth + (0.0, 3.0), np.ones(len(tp)), np.zeros(len(tp))])
    r = match_points(T, S, tp, truth + 0.5, epipolar=epi, params=LSMParams(epi_weight=1.0, max_epipolar_px=1.0))
    assert (r.status == LSMStatus.EPIPOLAR_EXCEEDED).all(), r.status_names
    # (the weight-1 line pulls by up to 0.2 px: a little more with matched smoothing, which lowers the gradient energy)
    assert np.allclose(np.abs(r.epipolar_distance), 3.0, atol=0.25)
    # the weighted pseudo-observation pulls the point towards the line, more with more weight
    pulls = []
    for w in (1.0, 4.0):
        r = match_points(T, S, tp, truth + 0.5, epipolar=epi, params=LSMParams(epi_weight=w, max_epipolar_px=10.0))
        pulls.append(np.mean(r.points[:, 1] - truth[:, 1]))
    assert 0.0 < pulls[0] < pulls[1] < 3.0


def test_epipolar_lines_from_camera_model_with_distortion():
    from dapuzzo_nb.synth.rigs import rig

    left, centre, _ = rig("validation-triplet")
    rng = np.random.default_rng(0)
    X = rng.uniform(-80, 80, (20, 3)) + np.array([0.0, 0.0, 10.0])
    tp = left.project(X)
    sp = centre.project(X)
    e = epipolar_lines(left, centre, tp, (900.0, 1300.0), near_points=sp + 0.5)
    n = np.column_stack([-e[:, 3], e[:, 2]])
    d = ((sp - e[:, :2]) * n).sum(axis=1)
    assert np.abs(d).max() < 0.01, np.abs(d).max()
    with pytest.raises(InputError, match="depth_range_mm"):
        epipolar_lines(left, centre, tp, (1300.0, 900.0))


def test_presets_config_layout_and_frame(pattern):
    from dapuzzo_nb.matching import LSM_PRESETS

    c = LSM_PRESETS["dummy"].config("bspline3")
    assert c.shape == (K.N_CFG,)
    assert (c[K.CFG_HALF_X], c[K.CFG_HALF_Y]) == (6, 6)
    assert (c[K.CFG_MAX_SIGMA0], c[K.CFG_MAX_SIGMA_XY], c[K.CFG_MAX_SHIFT_XY], c[K.CFG_EPI_WEIGHT]) == (
        20.0,
        0.15,
        1.0,
        4.0,
    )
    assert c[K.CFG_INTERP] == K.INTERP_BSPLINE3
    assert LSM_PRESETS["walking"].epi_weight == 1.0 and LSM_PRESETS["baseball"].epi_weight == 2.0
    assert LSM_PRESETS["tracking-baseball"].max_sigma_xy == 0.25
    assert LSMParams(patch=(13, 21)).config()[K.CFG_HALF_Y] == 10
    T, S = _pair(pattern, t=(0.5, 0.25))
    r = match_points(T, S, _grid()[:5], _grid()[:5] + 0.5, params=LSMParams(use_affine=False))
    df = r.to_frame()
    assert len(df) == 5 and (df.status_name == "ACCEPTED").all() and (df.n_params == 4).all()
    assert np.allclose(df[["a1", "a2", "b1", "b2"]].to_numpy(), [1, 0, 0, 1])


def test_workspace_interface_and_forward_epipolar(pattern):
    t = np.array([0.6, -0.3])
    T, S = _pair(pattern, t=t)
    cfg = LSMParams(formulation="forward").config("bicubic")
    init = np.array([60.0 + t[0] - 0.4, 1, 0, 60.0 + t[1] + 0.5, 0, 1, 0, 1])
    ang = np.deg2rad(60.0)
    truth = np.array([60.0, 60.0]) + t
    epi = np.array([truth[0] - np.cos(ang), truth[1] - np.sin(ang), np.cos(ang), np.sin(ang)])
    out = np.empty(K.N_OUT)
    st = K.lsm_point_ws(T, S, 60.0, 60.0, init, cfg, epi, out, np.empty(K.workspace_size(6, 6)))
    assert st == 0 and abs(out[K.OUT_U] - truth[0]) < 0.02 and abs(out[K.OUT_V] - truth[1]) < 0.02
    assert abs(out[K.OUT_EPI_DIST]) < 0.01
    # too small a workspace is refused, never overrun
    st = K.lsm_point_ws(T, S, 60.0, 60.0, init, cfg, epi, out, np.empty(10))
    assert st == K.ST_INVALID and out[K.OUT_STATUS] == LSMStatus.INVALID_INPUT
