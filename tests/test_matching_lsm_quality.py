"""LSM precision, bias, affine/radiometric recovery and failure codes on exact analytic pairs.

Ground truth is analytic (Gaussian-blob speckle evaluated at warped coordinates, dapuzzo_nb.matching.
testing), never from interpolation. Precision is compared with the Cramér-Rao bound of anchors.md §3.
"""

import numpy as np
import pytest

from dapuzzo_nb.matching import LSMParams, match_points
from dapuzzo_nb.matching.testing import affine_bound_px, shift_bound_px, speckle_pattern, warp_from_search
from dapuzzo_nb.status import Status

SIZE = 240
NOISE = 2.0


@pytest.fixture(scope="module")
def pattern():
    return speckle_pattern(SIZE, seed=11)


@pytest.fixture(scope="module")
def template_exact(pattern):
    return pattern.render((SIZE, SIZE), gradients=True)


def _grid(step=14, margin=24):
    g = np.arange(margin, SIZE - margin + 1, step, dtype=float)
    uu, vv = np.meshgrid(g, g)
    return np.column_stack([uu.ravel(), vv.ravel()])


def _search(pattern, A, t, gain=1.0, offset=0.0):
    return gain * pattern.render((SIZE, SIZE), warp_from_search(A, t)) + offset


PARAM_SETS = {
    "shift": LSMParams(use_affine=False, use_radiometric_shift=False, use_radiometric_scale=False),
    "shift+radiometric": LSMParams(use_affine=False),
    "shift+affine": LSMParams(use_radiometric_shift=False, use_radiometric_scale=False),
    "all": LSMParams(),
    "all-forward": LSMParams(formulation="forward"),
}


def _noisy_runs(pattern, template_exact, params, n_real=4, t=(3.0, -2.0), interpolation="bilinear"):
    """Errors (m, 2) and reported sigmas (m, 2) over n_real noise realisations at an integer shift."""
    T0 = template_exact[0]
    S0 = _search(pattern, np.eye(2), t)
    tp = _grid()
    errs, sig, bounds = [], [], []
    crb = shift_bound_px(template_exact[1], tp, 6, NOISE)
    for r in range(n_real):
        rng = np.random.default_rng(100 + r)
        T = T0 + rng.normal(0, NOISE, T0.shape)
        S = S0 + rng.normal(0, NOISE, S0.shape)
        approx = tp + t + rng.uniform(-1, 1, tp.shape)
        res = match_points(T, S, tp, approx, params=params.replace(max_sigma_xy=1.0, interpolation=interpolation))
        assert (res.status == Status.OK).all(), res.status_names
        errs.append(res.points - (tp + t))
        sig.append(res.sigma_xy)
        bounds.append(crb)
    return np.concatenate(errs), np.concatenate(sig), np.concatenate(bounds)


@pytest.mark.parametrize("interpolation", ["bspline3", "bilinear"])
def test_shift_precision_reaches_cramer_rao_bound(pattern, template_exact, interpolation):
    # bilinear's effective gradient is a finite difference (less energy than the analytic gradient of
    # the bound): measured 1.12-1.13 here; the B-spline reaches 1.03
    err, sig, crb = _noisy_runs(pattern, template_exact, PARAM_SETS["shift"], interpolation=interpolation)
    ratio = np.std(err[:, 0] / crb)  # per-point bound normalised errors: std 1 at the bound
    assert 0.85 <= ratio <= 1.15, ratio
    assert abs(err.mean()) < 0.005


@pytest.mark.parametrize("name", list(PARAM_SETS))
def test_reported_sigma_matches_empirical_std(pattern, template_exact, name):
    err, sig, crb = _noisy_runs(pattern, template_exact, PARAM_SETS[name], n_real=3)
    for k in range(2):
        ratio = np.std(err[:, k]) / np.sqrt(np.mean(sig[:, k] ** 2))
        assert 0.8 <= ratio <= 1.25, (name, k, ratio)
    # the full model can only be less precise than the bound
    assert np.std(err[:, 0]) > 0.85 * np.sqrt(np.mean(crb**2))


def test_full_model_reaches_its_own_bound(pattern, template_exact):
    # the 8-parameter bound (Fisher information of all parameters, exact gradients) is what the full
    # model can reach; the B-spline matcher measured 1.04 x it, bilinear 1.16 x (integer shift)
    T0, gu, gv = template_exact
    err, sig, _ = _noisy_runs(pattern, template_exact, PARAM_SETS["all"], interpolation="bspline3")
    crb8 = affine_bound_px(T0, gu, gv, _grid(), 6, NOISE)
    ratio = np.std(err[:, 0]) / np.sqrt(np.mean(crb8**2))
    assert 0.9 <= ratio <= 1.15, ratio


def test_subpixel_bias_bspline_below_3_millipixel(pattern, template_exact):
    T = template_exact[0]
    tp = _grid(step=20)
    fracs = np.linspace(0.0, 0.9, 10)
    bias = {}
    for interp in ("bspline3", "bilinear"):
        curve = []
        for fr in fracs:
            t = np.array([2.0 + fr, -1.0 + fr / 2])
            S = _search(pattern, np.eye(2), t)
            res = match_points(T, S, tp, tp + np.round(t), params=LSMParams(interpolation=interp))
            assert res.accepted.all(), (interp, fr, res.status_names)
            curve.append((res.points - (tp + t)).mean(axis=0))
        bias[interp] = np.array(curve)
    assert np.abs(bias["bspline3"]).max() <= 0.003, bias["bspline3"]
    # bilinear leaves the known S-shaped bias: zero at whole pixels, clearly visible in between
    assert np.abs(bias["bilinear"][0]).max() < 0.002
    assert np.abs(bias["bilinear"]).max() > 2 * np.abs(bias["bspline3"]).max()


def test_affine_model_absorbs_strain_rotation_and_radiometry(pattern, template_exact):
    T0 = template_exact[0]
    tp = _grid()
    ang = np.deg2rad(3.0)
    R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    A = R @ np.diag([1.02, 1.0])
    t = np.array([1.3, -0.7]) + (np.eye(2) - A) @ np.array([SIZE / 2, SIZE / 2])
    truth = tp @ A.T + t
    S_shift = _search(pattern, np.eye(2), (1.3, -0.7))
    S_aff = _search(pattern, A, t, gain=0.7, offset=30.0)
    p_all = LSMParams(max_sigma_xy=1.0)
    p_shift = p_all.replace(use_affine=False)
    rng = np.random.default_rng(5)
    # reference: the same model, points and noise without deformation
    e_ref, e_aff, e_tr = [], [], []
    for _ in range(3):
        nT = rng.normal(0, NOISE, T0.shape)
        nS = rng.normal(0, NOISE, T0.shape)
        approx = rng.uniform(-1, 1, tp.shape)
        ref = match_points(T0 + nT, S_shift + nS, tp, tp + (1.3, -0.7) + approx, params=p_all)
        aff = match_points(T0 + nT, S_aff + nS, tp, truth + approx, params=p_all)
        tr = match_points(T0 + nT, S_aff + nS, tp, truth + approx, params=p_shift)
        assert ref.accepted.all() and aff.accepted.all()
        e_ref.append(ref.points - (tp + (1.3, -0.7)))
        e_aff.append(aff.points - truth)
        e_tr.append(np.where(tr.accepted[:, None], tr.points - truth, np.inf))
        lin = aff.affine[:, [1, 2, 4, 5]]
        assert np.abs(lin.mean(axis=0) - A.ravel()).max() < 0.003, lin.mean(axis=0)
        assert np.abs(lin - A.ravel()).max() < 0.05
        # bilinear resampling low-passes the search patch, so rt absorbs a few % of contrast loss
        assert np.allclose(aff.radiometric[:, 1], 1 / 0.7, rtol=0.12)
    rms = lambda e: np.sqrt(np.mean(np.concatenate(e) ** 2))  # noqa: E731
    assert rms(e_aff) <= 1.5 * rms(e_ref), (rms(e_aff), rms(e_ref))
    assert rms(e_tr) > 3 * rms(e_ref), rms(e_tr)


def test_radiometric_parameters_exact_with_bspline(pattern, template_exact):
    T = template_exact[0]
    tp = _grid()
    S = _search(pattern, np.eye(2), (1.3, -0.7), gain=0.7, offset=30.0)
    r = match_points(T, S, tp, tp + (1.3, -0.7) + 0.6, params=LSMParams(interpolation="bspline3"))
    assert r.accepted.all()
    assert np.abs(r.radiometric[:, 1] - 1 / 0.7).max() < 0.01
    assert abs(np.median(r.radiometric[:, 0]) + 30 / 0.7) < 0.5
    assert np.abs(r.points - (tp + (1.3, -0.7))).max() < 0.01


def test_failures_get_their_status(pattern, template_exact):
    T = template_exact[0]
    S = _search(pattern, np.eye(2), (0.5, 0.5))
    # untextured: a flat template region (noise-free) is singular
    flat = T.copy()
    flat[60:100, 60:100] = 128.0
    r = match_points(flat, S, [[80.0, 80.0]], [[80.5, 80.5]])
    assert r.status[0] == Status.SINGULAR
    # borders
    r = match_points(T, S, [[5.0, 100.0], [100.0, 100.0]], [[100.5, 100.5], [SIZE - 4.0, 100.5]])
    assert r.status[0] == Status.TEMPLATE_BORDER and r.status[1] == Status.LEFT_IMAGE
    # approximations far beyond the pull-in range: never a silent wrong match
    tp = _grid()
    rng = np.random.default_rng(2)
    off = rng.choice([-1, 1], size=tp.shape) * rng.uniform(4, 7, tp.shape)
    r = match_points(T, S, tp, tp + 0.5 + off)
    err = np.abs(r.points - (tp + 0.5)).max(axis=1)
    assert not (r.accepted & (err > 0.05)).any()
    assert (~r.accepted).mean() > 0.9
    for st in np.unique(r.status[~r.accepted]):
        assert st in (
            Status.SHIFT_EXCEEDED,
            Status.NOT_CONVERGED,
            Status.LEFT_IMAGE,
            Status.SIGMA0_EXCEEDED,
            Status.SIGMA_XY_EXCEEDED,
            Status.DIVERGED,
        )
    # every NaN carries a failure status
    assert not (np.isnan(r.points).any(axis=1) & r.accepted).any()


@pytest.mark.parametrize("seed", [0, 5])
def test_matched_smoothing_removes_the_bilinear_scatter(seed):
    """With bilinear resampling the 8-parameter LSM is worse than OpenCV's LK (translation only) on a pure
    sub-pixel translation unless the template is smoothed like the resampled search patch (docs/lsm.md)."""
    import cv2

    size = 384
    pat = speckle_pattern(size, seed=seed)
    shift = np.array([3.37, -2.61])
    T0 = pat.render((size, size))
    S0 = pat.render((size, size), warp_from_search(np.eye(2), shift))
    rng = np.random.default_rng(seed + 1)
    T8 = np.clip(np.rint(T0 + rng.normal(0, NOISE, T0.shape)), 0, 255).astype(np.uint8)
    S8 = np.clip(np.rint(S0 + rng.normal(0, NOISE, S0.shape)), 0, 255).astype(np.uint8)
    tp = rng.integers(24, size - 24, size=(6000, 2)).astype(float)
    truth = tp + shift
    approx = truth + rng.uniform(-0.7, 0.7, tp.shape)

    def rms(e):
        return float(np.sqrt(np.mean(e**2)))

    res = {}
    for ms in (False, True):
        r = match_points(T8.astype(float), S8.astype(float), tp, approx, params=LSMParams(matched_smoothing=ms))
        assert r.accepted.mean() > 0.999
        res[ms] = rms((r.points - truth)[r.accepted])
        # noise-free: the per-point scatter around the mean bias is what the smoothing removes
        r0 = match_points(T0, S0, tp, approx, params=LSMParams(matched_smoothing=ms))
        e0 = (r0.points - truth)[r0.accepted]
        res[ms, "scatter"] = float(np.sqrt(np.mean((e0 - e0.mean(axis=0)) ** 2)))
    nxt, st, _ = cv2.calcOpticalFlowPyrLK(
        T8,
        S8,
        tp.astype(np.float32).reshape(-1, 1, 2),
        approx.astype(np.float32).reshape(-1, 1, 2),
        winSize=(13, 13),
        maxLevel=0,
        criteria=(3, 30, 0.01),
        flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
    )
    ok = st.ravel() == 1
    lk = rms(nxt.reshape(-1, 2)[ok].astype(float) - truth[ok])
    assert res[True] < 0.95 * lk < res[False]  # measured 0.0172 < 0.0188 < 0.0250 px (bench pair, seed 0)
    assert res[True, "scatter"] < 0.006 < 0.012 < res[False, "scatter"]
