"""End to end with the real matcher: speckle plane → epipolar ZNCC + LSM → intersection (σ predicted vs actual).

Kept in its own file: the matcher's numba kernels dominate its run time on a fresh cache.
"""

import numpy as np

from dapuzzo_nb.matching import LSMParams
from dapuzzo_nb.surface import IntersectionStatus, cloud_from_matches
from dapuzzo_nb.synth.rigs import rig


def test_real_matcher_on_exact_plane():
    """Rendered speckle plane Y = 0 in the triplet, image noise σ = 2 grey levels, epipolar ZNCC + LSM
    (dapuzzo_nb.matching), then intersection: errors agree with the predicted σ."""
    from dapuzzo_nb.matching.multi import match_multi_cameras
    from dapuzzo_nb.matching.testing import render_plane_view, speckle_pattern

    cams = rig("validation-triplet")
    left, centre, right = cams
    pat = speckle_pattern(600, seed=5, density=0.1)
    plane = ((-150.0, 0.0, -140.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0), 2.0)
    rng = np.random.default_rng(0)
    imgs = [render_plane_view(pat, c, *plane) + rng.normal(0, 2.0, (480, 640)) for c in cams]
    uu, vv = np.meshgrid(np.arange(180.0, 461.0, 40.0), np.arange(140.0, 341.0, 40.0))
    tp = np.column_stack([uu.ravel(), vv.ravel()])
    r = match_multi_cameras(
        imgs[1],
        centre,
        [imgs[0], imgs[2]],
        [left, right],
        tp,
        (900.0, 1300.0),
        params=LSMParams(interpolation="bspline3"),
    )
    assert r.accepted_all.all()
    rays = centre.rays(tp)
    C = centre.projection_centre_mm
    truth = C + (-C[1] / rays[:, 1])[:, None] * rays
    for variance in ("a-priori", "a-posteriori"):
        cloud, inter = cloud_from_matches(centre, [left, right], tp, r, variance=variance)
        assert len(cloud) == len(tp) and (inter.status == IntersectionStatus.OK).all()
        err = cloud.xyz - truth
        assert np.sqrt(np.mean(err[:, 1] ** 2)) < 0.03  # mm, depth of a plane at 1.1 m
        ratio_y = np.sqrt(np.mean(err[:, 1] ** 2)) / np.sqrt(np.mean(cloud.sigma_xyz[:, 1] ** 2))
        assert 0.7 < ratio_y < 1.4, (variance, ratio_y)
