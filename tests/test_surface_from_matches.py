"""Matching results → observations → forward intersection → point cloud, on exact triplet projections."""

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching.lsm import LSMResult
from dapuzzo_nb.matching.multi import MultiResult
from dapuzzo_nb.status import Status
from dapuzzo_nb.surface import IntersectionStatus, cloud_from_matches, observations_from_matches
from dapuzzo_nb.synth.rigs import rig


def _lsm(points, status, sigma):
    n = len(points)
    aff = np.tile([0.0, 1.0, 0.01, 0.0, -0.02, 1.0], (n, 1)) + np.arange(n)[:, None] * 1e-3
    return LSMResult(
        points=points,
        sigma0=np.full(n, 3.0),
        sigma_xy=np.full((n, 2), sigma),
        zncc=np.linspace(0.7, 0.99, n),
        iterations=np.full(n, 5, np.int32),
        affine=aff,
        quadratic=np.zeros((n, 6)),
        radiometric=np.tile([0.0, 1.0], (n, 1)),
        epipolar_distance=np.zeros(n),
        shift=np.zeros((n, 2)),
        n_params=np.full(n, 8, np.int32),
        excluded=np.zeros(n, np.int32),
        status=np.asarray(status, np.int32),
    )


@pytest.fixture(scope="module")
def scene():
    left, centre, right = rig("validation-triplet", scale=0.5)
    rng = np.random.default_rng(3)
    X = rng.uniform([-60, -40, -60], [60, 40, 80], (40, 3))
    tp = centre.project(X)
    st_l = np.zeros(40, int)
    st_r = np.zeros(40, int)
    st_l[[3, 5]] = Status.ZNCC_LOW  # point 3: only the right image; point 5: neither
    st_r[[5]] = Status.SEARCH_FAILED
    per = (_lsm(left.project(X), st_l, 0.05), _lsm(right.project(X), st_r, 0.08))
    per[1].points[5] = np.nan  # failed search: NaN position
    multi = MultiResult(
        points=np.stack([p.points for p in per]),
        status=np.stack([st_l, st_r]),
        per_image=per,
        search_status=np.zeros((2, 40), int),
    )
    return (left, centre, right), X, tp, multi


def test_observations(scene):
    (left, centre, right), X, tp, multi = scene
    uv, sig = observations_from_matches(tp, multi)
    assert uv.shape == (40, 3, 2)
    np.testing.assert_array_equal(uv[:, 0], tp)
    assert np.isnan(uv[3, 1]).all() and np.isfinite(uv[3, 2]).all() and np.isnan(uv[5, 1:]).all()
    h = np.sqrt(0.5)  # the relative LSM variance shared by template and search image
    assert sig[0, 1, 0] == pytest.approx(0.05 * h) and sig[0, 2, 1] == pytest.approx(0.08 * h)
    assert sig[0, 0, 0] == pytest.approx(0.065 * h) and sig[3, 0, 0] == pytest.approx(0.08 * h)  # mean search σ
    _, sig2 = observations_from_matches(tp, multi, template_sigma_px=0.5, split_noise=False)
    assert (sig2[:, 0] == 0.5).all() and sig2[0, 1, 0] == 0.05
    with pytest.raises(InputError, match="template points"):
        observations_from_matches(tp[:5], multi)


def test_cloud_from_matches(scene):
    (left, centre, right), X, tp, multi = scene
    img = (np.arange(240 * 320) % 251).astype(np.uint8).reshape(240, 320)
    cloud, inter = cloud_from_matches(centre, [left, right], tp, multi, template_image=img, variance="a-priori")
    assert inter.camera_names == ("centre", "left", "right")
    assert inter.status[5] == IntersectionStatus.TOO_FEW_RAYS and inter.n_rays[3] == 2
    assert len(cloud) == 39
    keep = np.delete(np.arange(40), 5)
    np.testing.assert_allclose(cloud.xyz, X[keep], atol=1e-6)
    assert cloud.camera_names == ("centre", "left", "right")
    np.testing.assert_array_equal(cloud.template_pixels(), tp[keep])
    np.testing.assert_allclose(cloud.diagnostics["zncc_left"], multi.per_image[0].zncc[keep])
    np.testing.assert_allclose(cloud.diagnostics["b1_right"], multi.per_image[1].affine[keep, 4])
    assert cloud.diagnostics["lsm_status_left"][3] == Status.ZNCC_LOW  # point 3 (only point 5 was dropped)
    assert cloud.diagnostics["n_rays"][3] == 2 and (np.delete(cloud.diagnostics["n_rays"], 3) == 3).all()
    assert cloud.colour.dtype == np.uint8 and cloud.colour.shape == (39,)
    # exact data: a-priori σ from the LSM σ only, a-posteriori σ̂0 = 0
    assert (cloud.sigma > 0).all() and (cloud.sigma < 0.5).all()
    with pytest.raises(InputError, match="differs"):
        cloud_from_matches(centre, [left, right], tp, multi, template_image=img[:10])
    with pytest.raises(InputError, match="search cameras"):
        cloud_from_matches(centre, [left], tp, multi)
