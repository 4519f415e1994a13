"""Forward intersection against exact ground truth on the thesis validation triplet (section 5.1.1, eq. 6.1)."""

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.surface import IntersectionStatus as S
from dapuzzo_nb.surface import forward_intersection
from dapuzzo_nb.synth.rigs import rig


@pytest.fixture(scope="module")
def cams():
    return rig("validation-triplet")  # with lens distortion, affinity and shear


def _points(n, seed=1):
    rng = np.random.default_rng(seed)
    return rng.uniform([-80, -60, -90], [80, 60, 110], (n, 3))


def _project(cams, X):
    return np.stack([c.project(X) for c in cams], axis=1)


def test_exact_points_recovered(cams):
    X = _points(300)
    uv = _project(cams, X)
    assert all(c.in_image(uv[:, j]).all() for j, c in enumerate(cams))
    r = forward_intersection(cams, uv, 0.1)
    assert (r.status == S.OK).all()
    assert np.abs(r.xyz - X).max() < 1e-6
    assert np.nanmax(np.abs(r.residuals_px)) < 1e-6
    assert (r.n_rays == 3).all() and (r.redundancy == 3).all()
    assert r.camera_names == ("left", "centre", "right")
    d = np.stack([X - c.projection_centre_mm for c in cams], 1)
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    widest = np.degrees(np.arccos(np.abs(np.einsum("ij,ij->i", d[:, 0], d[:, 2]))))  # left-right pair
    np.testing.assert_allclose(r.angle_deg, widest, atol=1e-6)
    assert 40 < widest.mean() < 50
    # the same with a camera missing per point (two rays)
    uv2 = uv.copy()
    uv2[::3, 0] = np.nan
    r2 = forward_intersection(cams, uv2)
    assert np.abs(r2.xyz - X).max() < 1e-6
    assert (r2.n_rays[::3] == 2).all() and np.isnan(r2.residuals_px[::3, 0]).all()


def test_predicted_covariance_matches_monte_carlo(cams):
    rng = np.random.default_rng(5)
    X0 = np.array([[0.0, -40.0, 20.0], [60.0, 30.0, -50.0]])
    draws = 3000
    sig = 0.2  # px
    for x in X0:
        X = np.repeat(x[None], draws, axis=0)
        uv = _project(cams, X) + rng.normal(0.0, sig, (draws, 3, 2))
        r = forward_intersection(cams, uv, sig, variance="a-priori")
        assert (r.status == S.OK).all()
        err = r.xyz - x
        emp = np.sqrt((err**2).mean(axis=0))
        pred = r.sigma_xyz.mean(axis=0)
        ratio = emp / pred
        assert np.all((ratio > 0.9) & (ratio < 1.1)), ratio
        helmert = np.sqrt((err**2).sum(axis=1).mean()) / r.sigma.mean()
        assert 0.9 < helmert < 1.1
        # full covariance, including the correlations
        emp_cov = err.T @ err / draws
        assert np.allclose(emp_cov, r.cov.mean(axis=0), atol=0.12 * pred.max() ** 2)
        assert np.allclose(r.sigma**2, np.trace(r.cov, axis1=1, axis2=2))
        # a-posteriori: σ̂0 estimates the unit-weight σ, mean σ̂0² = 1; covariance on average the same
        ra = forward_intersection(cams, uv, sig, variance="a-posteriori")
        assert 0.93 < np.mean(ra.sigma0**2) < 1.07
        ratio_a = emp / np.sqrt(np.diagonal(ra.cov, axis1=1, axis2=2).mean(axis=0))
        assert np.all((ratio_a > 0.9) & (ratio_a < 1.1)), ratio_a


def test_sigma0_matches_injected_noise(cams):
    rng = np.random.default_rng(9)
    X = _points(4000, seed=2)
    noise = 0.35
    uv = _project(cams, X) + rng.normal(0.0, noise, (len(X), 3, 2))
    r = forward_intersection(cams, uv, 1.0)  # unit weights: σ̂0 in px
    assert np.sqrt(np.mean(r.sigma0**2)) == pytest.approx(noise, rel=0.03)
    # wrong a-priori σ: a-posteriori covariance corrects it, a-priori does not
    ra = forward_intersection(cams, uv, 0.1, variance="a-priori")
    rp = forward_intersection(cams, uv, 0.1, variance="a-posteriori")
    assert np.median(rp.sigma / ra.sigma) == pytest.approx(noise / 0.1, rel=0.25)


def test_two_cameras_redundancy_one(cams):
    pair = [cams[0], cams[2]]
    rng = np.random.default_rng(3)
    X = _points(4000, seed=3)
    uv = _project(pair, X)
    r = forward_intersection(pair, uv)
    assert np.abs(r.xyz - X).max() < 1e-6 and (r.redundancy == 1).all()
    noise = 0.25
    rn = forward_intersection(pair, uv + rng.normal(0, noise, uv.shape), noise, variance="a-priori")
    assert (rn.status == S.OK).all()
    assert 0.93 < np.mean(rn.sigma0**2) < 1.07  # χ² with one degree of freedom
    emp = np.sqrt(((rn.xyz - X) ** 2).sum(axis=1).mean())
    assert emp / rn.sigma.mean() == pytest.approx(1.0, abs=0.1)


def test_outlier_is_flagged(cams):
    X = _points(20, seed=4)
    rng = np.random.default_rng(4)
    uv = _project(cams, X) + rng.normal(0, 0.05, (20, 3, 2))
    uv[7, 1, 0] += 25.0  # 25 px blunder in the centre camera
    # no absolute rule by default (scale-free rules: find_blunders); the thesis's 1.5 mm is an explicit option
    assert forward_intersection(cams, uv, 0.05).status[7] == S.OK
    r = forward_intersection(cams, uv, 0.05, blunder_mm=1.5)
    assert r.status[7] == S.BLUNDER
    assert r.sigma[7] > 1.5
    assert np.nanmax(np.abs(r.residuals_px[7])) > 5.0
    others = np.delete(np.arange(20), 7)
    assert (r.status[others] == S.OK).all() and r.sigma[others].max() < 0.2
    # a-priori variance does not see it through σ; the residual test does
    ra = forward_intersection(cams, uv, 0.05, variance="a-priori", max_residual_px=1.0)
    assert ra.status[7] == S.BLUNDER and (ra.status[others] == S.OK).all()
    assert forward_intersection(cams, uv, 0.05, blunder_mm=None).status[7] == S.OK


def test_near_parallel_rays_ill_conditioned(cams):
    c = cams[1]
    twin = c.replace(name="twin", projection_centre_mm=c.projection_centre_mm + np.array([1.0, 0.0, 0.0]))
    X = np.array([[0.0, 0.0, 10.0], [20.0, 10.0, -30.0]])
    uv = _project([c, twin], X)
    r = forward_intersection([c, twin], uv, 0.1, variance="a-priori")
    assert (r.status == S.ILL_CONDITIONED).all()
    # baseline 1 mm at ≈ 1.1 m: ≈ 0.05°
    np.testing.assert_allclose(
        r.angle_deg, np.degrees(1.0 / np.linalg.norm(X - c.projection_centre_mm, axis=1)), rtol=0.05
    )
    assert np.isfinite(r.xyz).all() and np.isfinite(r.sigma).all()
    assert np.abs(r.xyz - X).max() < 1e-3  # exact data: still the point, but σ is large
    good = forward_intersection(cams, _project(cams, X), 0.1, variance="a-priori")
    assert r.sigma.min() > 100 * good.sigma.max()
    identical = forward_intersection([c, c], _project([c, c], X))  # one ray twice: no unique point
    assert (identical.status == S.ILL_CONDITIONED).all()
    assert forward_intersection([c, twin], uv, min_angle_deg=0.0).status.tolist() == [S.OK, S.OK]


def test_too_few_rays_and_behind_camera(cams):
    X = _points(3, seed=6)
    uv = _project(cams, X)
    uv[1, :2] = np.nan
    r = forward_intersection(cams, uv)
    assert list(r.status) == [S.OK, S.TOO_FEW_RAYS, S.OK]
    assert np.isnan(r.xyz[1]).all() and r.status_names()[1] == "too_few_rays"
    assert r.counts() == {"ok": 2, "too_few_rays": 1, "ill_conditioned": 0, "behind_camera": 0, "blunder": 0}
    # a camera turned away: its ray line still passes through X, but X is behind it
    right = cams[2]
    flipped = right.replace(name="flipped", rotation=right.rotation @ np.diag([-1.0, 1.0, -1.0]))
    Q = 2 * right.projection_centre_mm - X[0]
    uvb = np.stack([cams[0].project(X[:1])[0], flipped.project(Q[None])[0]])[None]
    rb = forward_intersection([cams[0], flipped], uvb)
    assert rb.status[0] == S.BEHIND_CAMERA


def test_behind_camera_at_the_converged_point(cams):
    """The last Gauss-Newton step takes X behind a camera: status behind camera, the other rays' residuals,
    σ̂0 and the covariance (last Gauss-Newton N⁻¹) are kept; that camera's residuals stay NaN."""
    side = cams[2].replace(
        name="side", projection_centre_mm=[73.85244745354257, -2.3536020000722786, -50.09565977448031]
    )
    uv = [
        [307.21984614769065, 325.7848095249446],
        [280.3584176880305, 333.6099415737267],
        [-19335661458.98449, -5357665922.18027],
    ]
    r = forward_intersection([cams[0], cams[1], side], uv, 1.0, max_iter=1)
    assert r.status[0] == S.BEHIND_CAMERA
    assert np.isfinite(r.residuals_px[0, :2]).all() and np.isnan(r.residuals_px[0, 2]).all()
    assert np.isfinite(r.sigma0[0]) and np.isfinite(r.cov[0]).all() and np.isfinite(r.xyz[0]).all()
    assert np.isnan(side.project(r.xyz)).all()  # X is behind the side camera


def test_bad_input(cams):
    uv = _project(cams, _points(2))
    with pytest.raises(InputError, match="image_points_px"):
        forward_intersection(cams, uv[:, :2])
    with pytest.raises(InputError, match="sigma_px"):
        forward_intersection(cams, uv, -1.0)
    with pytest.raises(InputError, match="sigma_px"):
        forward_intersection(cams, uv, np.ones((2, 2)))
    with pytest.raises(InputError, match="variance"):
        forward_intersection(cams, uv, variance="posterior")
    with pytest.raises(InputError, match="cameras"):
        forward_intersection([], uv)
    one = forward_intersection(cams, uv[0])  # a single point as (k, 2)
    assert one.xyz.shape == (1, 3)
