"""Least squares matching on exact analytic speckle pairs (anchors.md §3; thesis 4.2.3)."""

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching import LSMParams, LSMStatus, match_points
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
