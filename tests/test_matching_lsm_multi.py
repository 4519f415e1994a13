"""Multi-image matching (one template against k search images) on an exact 3-camera plane scene."""

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.matching import LSMParams
from dapuzzo_nb.matching.multi import match_multi, match_multi_cameras
from dapuzzo_nb.matching.testing import render_plane_view, speckle_pattern
from dapuzzo_nb.status import Status


@pytest.fixture(scope="module")
def scene():
    from dapuzzo_nb.synth.rigs import rig

    cams = rig("validation-triplet")
    pat = speckle_pattern(600, seed=5, density=0.1)
    plane = ((-150.0, 0.0, -140.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0), 2.0)
    imgs = [render_plane_view(pat, c, *plane) for c in cams]
    return cams, imgs


def _truth(tcam, scam, tp):
    rays = tcam.rays(tp)
    C = tcam.projection_centre_mm
    return scam.project(C + (-C[1] / rays[:, 1])[:, None] * rays)


def test_centre_template_against_left_and_right(scene):
    (left, centre, right), (IL, IC, IR) = scene
    uu, vv = np.meshgrid(np.arange(200.0, 441.0, 60.0), np.arange(160.0, 321.0, 60.0))
    tp = np.column_stack([uu.ravel(), vv.ravel()])
    tp = np.vstack([tp, [[2.0, 240.0]]])  # one template point at the border
    r = match_multi_cameras(
        IC, centre, [IL, IR], [left, right], tp, (900.0, 1300.0), params=LSMParams(interpolation="bspline3")
    )
    assert r.points.shape == (2, len(tp), 2) and r.status.shape == (2, len(tp))
    assert r.accepted_all[:-1].all(), r.status
    assert (r.status[:, -1] != Status.OK).all()
    for k, cam in enumerate((left, right)):
        truth = _truth(centre, cam, tp[:-1])
        assert np.abs(r.points[k, :-1] - truth).max() < 0.02
        assert np.isfinite(r.per_image[k].sigma_xy[:-1]).all()
    assert (r.n_accepted[:-1] == 2).all()
    # given approximations: the same answer without the search
    approx = [r.points[0, :-1] + 0.4, r.points[1, :-1] - 0.4]
    m = match_multi(IC, [IL, IR], tp[:-1], approx, params=LSMParams(interpolation="bspline3"))
    assert m.accepted_all.all()
    assert np.abs(m.points - r.points[:, :-1]).max() < 0.02
    with pytest.raises(InputError, match="approximation"):
        match_multi(IC, [IL, IR], tp, approx[:1])
