"""Least squares matching on exact analytic speckle pairs (anchors.md §3; thesis 4.2.3)."""

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching import LSMParams, epipolar_lines, lsm_preset, match_points
from dapuzzo_nb.matching import lsm_core as K
from dapuzzo_nb.matching import lsm_forward as LF
from dapuzzo_nb.matching import lsm_kernels as LK
from dapuzzo_nb.matching.testing import speckle_pattern, warp_from_search
from dapuzzo_nb.status import Status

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
        r = match_points(T, S, tp, approx, params=LSMParams(interpolation=interp))
        assert (r.status == Status.OK).all(), r.status_names
        err = r.points - (tp + t)
        assert np.sqrt((err**2).mean()) < tol_rms, (interp, np.sqrt((err**2).mean()))
        assert np.abs(err).max() < tol_max, (interp, np.abs(err).max())
        assert np.allclose(r.affine[:, [1, 5]], 1.0, atol=tol_aff), interp
        assert (r.iterations >= 2).all() and (r.iterations < 20).all()
        assert np.isfinite(r.sigma_xy).all() and (r.zncc > 0.99).all()


def _init(u, v):
    init = np.zeros(14)
    init[[0, 1, 3, 5, 7]] = (u, 1.0, v, 1.0, 1.0)
    return init


def test_single_point_kernel_interface(pattern):
    t = np.array([1.2, 0.4])
    T, S = _pair(pattern, t=t)
    cfg = LSMParams().kernel_config(epipolar=False)
    ws = np.empty(K.workspace_size(cfg.half_x, cfg.half_y))
    out = np.empty(K.N_OUT)
    init = _init(60.0 + t[0] + 0.5, 60.0 + t[1] - 0.5)
    assert LK.ic_template_affine(T, 60.0, 60.0, cfg, ws) == 0
    st = LK.ic_match_affine(S, init, cfg, np.zeros(4), out, ws)
    assert st == 0 and out[K.OUT_STATUS] == 0
    assert abs(out[K.OUT_U] - 61.2) < 0.05 and abs(out[K.OUT_V] - 60.4) < 0.05
    assert out[K.OUT_A0] == out[K.OUT_U] and out[K.OUT_A0 + 3] == out[K.OUT_V]
    assert abs(out[K.OUT_SHIFT_U] - (out[K.OUT_U] - init[0])) < 1e-12
    assert out[K.OUT_N_PARAMS] == 8
    assert np.all(out[K.OUT_Q0 : K.OUT_Q0 + 6] == 0.0)  # the affine kernel keeps the (zero) second-order start


def test_bad_input_raises(pattern):
    T, S = _pair(pattern)
    with pytest.raises(InputError, match="approx_points"):
        match_points(T, S, np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(InputError, match="patch"):
        match_points(T, S, np.zeros((1, 2)), np.zeros((1, 2)), params=LSMParams(patch=12))
    with pytest.raises(InputError, match="search_image"):
        match_points(T, S[..., None], np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(InputError, match="interpolation"):
        match_points(T, S, np.zeros((1, 2)), np.zeros((1, 2)), params=LSMParams(interpolation="nearest"))
    r = match_points(T, S, [[60.0, 60.0]], [[np.nan, 60.0]])
    assert r.status[0] == Status.INVALID_INPUT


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
    assert (r.status == Status.SINGULAR).all()
    ang = np.deg2rad(35.0)
    epi = np.column_stack(
        [
            truth + 3.0 * np.array([np.cos(ang), np.sin(ang)]),
            np.full(len(tp), np.cos(ang)),
            np.full(len(tp), np.sin(ang)),
        ]
    )
    r = match_points(T, S, tp, approx, epipolar=epi, params=LSMParams(max_sigma_xy=0.5, interpolation="bspline3"))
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
    assert (r.status == Status.EPIPOLAR_EXCEEDED).all(), r.status_names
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


def test_presets_config_and_frame(pattern):
    c = lsm_preset("dummy").replace(interpolation="bspline3").kernel_config()
    assert (c.half_x, c.half_y) == (6, 6)
    assert (c.max_sigma0, c.max_sigma_xy, c.max_shift_xy, c.epi_weight) == (20.0, 0.15, 1.0, 4.0)
    assert c.interp == K.INTERP_BSPLINE3
    assert lsm_preset("walking").epi_weight == 1.0 and lsm_preset("baseball").epi_weight == 2.0
    assert lsm_preset("tracking-baseball").max_sigma_xy == 0.25
    assert LSMParams(patch=(13, 21)).kernel_config().half_y == 10
    assert LSMParams(epi_weight=2.0).kernel_config(epipolar=False).epi_weight == 0.0
    T, S = _pair(pattern, t=(0.5, 0.25))
    r = match_points(T, S, _grid()[:5], _grid()[:5] + 0.5, params=LSMParams(use_affine=False))
    df = r.to_frame()
    assert len(df) == 5 and (df.status_name == "ok").all() and (df.n_params == 4).all()
    assert np.allclose(df[["a1", "a2", "b1", "b2"]].to_numpy(), [1, 0, 0, 1])


def test_forward_kernel_with_epipolar_line_and_workspace_check(pattern):
    t = np.array([0.6, -0.3])
    T, S = _pair(pattern, t=t)
    cfg = LSMParams(formulation="forward", interpolation="bicubic").kernel_config()
    init = _init(60.0 + t[0] - 0.4, 60.0 + t[1] + 0.5)
    ang = np.deg2rad(60.0)
    truth = np.array([60.0, 60.0]) + t
    epi = np.array([truth[0] - np.cos(ang), truth[1] - np.sin(ang), np.cos(ang), np.sin(ang)])
    out = np.empty(K.N_OUT)
    ws = np.empty(K.workspace_size(6, 6))
    assert LK.forward_template(T, 60.0, 60.0, cfg, ws) == 0
    st = LF.forward_match_affine(S, init, cfg, epi, out, ws)
    assert st == 0 and abs(out[K.OUT_U] - truth[0]) < 0.02 and abs(out[K.OUT_V] - truth[1]) < 0.02
    assert abs(out[K.OUT_EPI_DIST]) < 0.01
    # too small a workspace is refused, never overrun
    assert LK.forward_template(T, 60.0, 60.0, cfg, np.empty(10)) == Status.INVALID_INPUT
    st = LF.forward_match_affine(S, init, cfg, epi, out, np.empty(10))
    assert st == Status.INVALID_INPUT and out[K.OUT_STATUS] == Status.INVALID_INPUT
    # a workspace that was never prepared by the template side is refused
    st = LK.ic_match_affine(S, init, cfg, epi, out, np.zeros(K.workspace_size(6, 6)))
    assert st == Status.INVALID_INPUT


@pytest.mark.parametrize("warp", ["affine", "quadratic"])
@pytest.mark.parametrize("formulation", ["inverse_compositional", "forward"])
def test_every_kernel_kind_serial_equals_threaded(pattern, warp, formulation):
    """The four kernels (shape function × formulation) through the one dispatch: one point after the other and in
    the thread pool give the same numbers."""
    t = np.array([0.37, -0.61])
    T, S = _pair(pattern, t=t, noise=1.0)
    tp = _grid(step=7)
    approx = tp + t + 0.4
    p = LSMParams(warp=warp, formulation=formulation)
    a = match_points(T, S, tp, approx, params=p, serial=True)
    b = match_points(T, S, tp, approx, params=p)
    assert a.accepted.mean() > 0.95, a.status_names
    assert np.array_equal(a.status, b.status)
    assert np.allclose(a.points[a.accepted], b.points[a.accepted], atol=1e-12, rtol=0)
    rms = np.sqrt(np.mean((a.points[a.accepted] - (tp + t)[a.accepted]) ** 2))
    assert rms < (0.02 if warp == "affine" else 0.06), rms  # 14 parameters pay their variance on a pure shift


def _adaptive_pair(strain=0.0, rotation_deg=0.0, size=256, n=3000, seed=5):
    """Coarse sparse speckle (σ 3 px, 0.04 blobs / px², 8-bit, noise 2 grey): few blobs per 13 × 13 patch, where
    the shape parameters are poorly determined and strongly correlated with the shift."""
    pat = speckle_pattern(size, seed=seed, sigma_px=3.0, density=0.04)
    a = np.deg2rad(rotation_deg)
    A = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) @ np.diag([1.0 + strain, 1.0])
    t = np.array([1.37, -0.61]) + (np.eye(2) - A) @ np.array([size / 2, size / 2])
    rng = np.random.default_rng(seed + 1)
    T = np.rint(pat.render((size, size)) + rng.normal(0, 2.0, (size, size)))
    S = np.rint(pat.render((size, size), warp_from_search(A, t)) + rng.normal(0, 2.0, (size, size)))
    tp = rng.integers(20, size - 20, size=(n, 2)).astype(float)
    truth = tp @ A.T + t
    return T, S, tp, truth, truth + rng.uniform(-0.7, 0.7, tp.shape)


def _rms(res, truth):
    e = (res.points - truth)[res.accepted]
    return float(np.sqrt(np.mean(e**2)))


def test_adaptive_lsm_drops_the_parameters_a_pure_translation_does_not_need():
    T, S, tp, truth, approx = _adaptive_pair()
    full = match_points(T, S, tp, approx, params=LSMParams())
    shift_only = LSMParams(use_affine=False, use_radiometric_shift=False, use_radiometric_scale=False)
    two = match_points(T, S, tp, approx, params=shift_only)
    ad = match_points(T, S, tp, approx, params=LSMParams(adaptive=True))
    assert ad.accepted.mean() > 0.99
    # 8 parameters pay the variance of six they do not need; the adaptive matcher nearly does not
    assert _rms(full, truth) > 1.4 * _rms(two, truth)
    assert _rms(ad, truth) < 1.15 * _rms(two, truth)
    ok = ad.accepted
    excluded = np.array([(ad.excluded[ok] >> b) & 1 for b in range(2, 8)]).mean(axis=1)  # a1 a2 b1 b2 rt rs
    assert (excluded > 0.85).all(), excluded
    assert ad.n_params[ok].mean() < 2.5


def test_adaptive_lsm_keeps_the_shape_parameters_a_strain_needs():
    T, S, tp, truth, approx = _adaptive_pair(strain=0.02, rotation_deg=3.0)
    full = match_points(T, S, tp, approx, params=LSMParams())
    two = match_points(
        T, S, tp, approx, params=LSMParams(use_affine=False, use_radiometric_shift=False, use_radiometric_scale=False)
    )
    ad = match_points(T, S, tp, approx, params=LSMParams(adaptive=True))
    ok = ad.accepted
    assert ok.mean() > 0.99 and ad.n_params[ok].mean() > 3.5
    assert _rms(ad, truth) < 1.2 * _rms(full, truth)
    assert _rms(ad, truth) < 0.6 * _rms(two, truth)  # a translation-only model (LK's) is biased by the strain


def test_adaptive_options_check_themselves():
    with pytest.raises(InputError, match="max_correlation"):
        LSMParams(adaptive=True, max_correlation=1.5).validated()
    cfg = LSMParams(adaptive=True, max_correlation=0.9).kernel_config()
    assert cfg.det_tol == pytest.approx(1 - 0.81) and cfg.adaptive_t == 2.5
    assert LSMParams().kernel_config().det_tol == 1e-3  # the suppression threshold is unchanged without adaptive


def test_a_clipped_dark_patch_diverges_with_a_status_not_an_exception():
    # a black, clipped region (the night side of a moon): the search patch is all zeros, so the radiometric scale
    # fits exactly 0 in the first iteration; once it divided by that scale (ZeroDivisionError from numba)
    T = np.zeros((64, 64))
    T[:, :25] = 60.0
    T[:, 25] = 20.0
    T[33:38, 26] = (5.0, 13.0, 17.0, 1.0, 1.0)
    S = np.zeros((64, 64))
    r = match_points(T, S, np.array([[32.0, 32.0]]), np.array([[36.05, 29.9]]))
    assert not r.accepted[0] and r.status_names[0] in ("diverged", "singular"), r.status_names


@pytest.mark.parametrize("formulation", ["inverse_compositional", "forward"])
def test_adaptive_lsm_that_keeps_every_parameter_is_the_plain_lsm(formulation):
    # with a significance threshold no estimate fails and the plain suppression threshold, Gruen's selection keeps
    # all eight parameters: the match must then be the plain one, iteration for iteration (once the IC kernel took
    # one more iteration after the selection stage, and the forward kernel stopped at the first stage's 25× looser
    # convergence thresholds)
    T, S, tp, truth, approx = _adaptive_pair(strain=0.02, rotation_deg=3.0, n=1500)
    plain = match_points(T, S, tp, approx, params=LSMParams(formulation=formulation))
    keep_all = LSMParams(formulation=formulation, adaptive=True, significance=1e-9, max_correlation=0.9995)
    assert keep_all.kernel_config().det_tol == LSMParams().kernel_config().det_tol
    ad = match_points(T, S, tp, approx, params=keep_all)
    assert plain.accepted.mean() > 0.95
    assert np.array_equal(ad.status, plain.status)
    assert np.array_equal(ad.excluded, np.zeros_like(ad.excluded))
    assert np.array_equal(ad.iterations, plain.iterations)
    ok = plain.accepted
    assert np.allclose(ad.points[ok], plain.points[ok], atol=1e-12, rtol=0)
    assert np.allclose(ad.sigma_xy[ok], plain.sigma_xy[ok], atol=1e-15, rtol=1e-12)


def test_cofactors_are_those_of_the_inverse_normal_matrix():
    # lsm_core's solves read the Cholesky factor that solve_adaptive leaves (its diagonal stored as reciprocals);
    # the cofactors must be those of N⁻¹ over the parameters left after the suppression
    from dapuzzo_nb.matching import lsm_core as K

    rng = np.random.default_rng(3)
    m = 8
    J = rng.normal(size=(40, m))
    J[:, 5] = J[:, 2] + 1e-6 * rng.normal(size=40)  # not determinable: suppressed
    N = J.T @ J
    b = rng.normal(size=m)
    active = np.ones(m)
    L = np.zeros((m, m))
    x = np.zeros(m)
    assert K.solve_adaptive(N, b, active, 1e-3, L, x, m) == 7
    assert active[5] == 0.0
    keep = active != 0
    Q = np.linalg.inv(N[np.ix_(keep, keep)])
    assert np.allclose(x[keep], Q @ b[keep], rtol=1e-10, atol=1e-12) and x[5] == 0.0
    q = np.zeros(m)
    e, y = np.zeros(m), np.zeros(m)
    q00, q01, q11 = K.cofactor_diagonal(L, active, e, y, q, m)
    assert np.allclose(q[keep], np.diag(Q), rtol=1e-10) and q[5] == 0.0
    assert np.allclose((q00, q01, q11), (Q[0, 0], Q[0, 1], Q[1, 1]), rtol=1e-10)
    assert np.allclose(K.shift_cofactors(L, e, y, m), (Q[0, 0], Q[0, 1], Q[1, 1]), rtol=1e-10)
