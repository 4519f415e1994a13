"""Förstner interest operator on an exact image of blurred squares (corners known analytically)."""

import numpy as np
import pytest
from scipy.special import erf

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.imaging.interest import forstner, forstner_points


def _squares(size=120, sigma=1.0):
    """Two bright squares, Gaussian-blurred analytically (separable erf); returns image and corners."""
    u = np.arange(size, dtype=float)

    def box(lo, hi):
        s = np.sqrt(2) * sigma
        return 0.5 * (erf((u - lo) / s) - erf((u - hi) / s))

    img = (
        40.0 + 150.0 * np.outer(box(20.5, 50.5), box(30.5, 70.5)) + 150.0 * np.outer(box(70.5, 100.5), box(60.5, 90.5))
    )
    corners = np.array(
        [
            [u0, v0]
            for (v0s, u0s) in (((20.5, 50.5), (30.5, 70.5)), ((70.5, 100.5), (60.5, 90.5)))
            for v0 in v0s
            for u0 in u0s
        ]
    )
    return img, corners


def test_weight_and_roundness_values():
    img, _ = _squares()
    w, q = forstner(img, window=5)
    assert w.shape == img.shape and q.shape == img.shape
    assert np.all((q >= 0) & (q <= 1))
    # flat area: no weight; straight edge: round-ness ~ 0; corner: round
    assert w[5, 5] == 0.0
    assert q[35, 50] < 0.05
    assert q[20, 30] > 0.5
    # analytic value on a pure x-ramp: N = diag(n·g², 0) -> w = 0
    ramp = np.tile(np.arange(50.0) * 3.0, (50, 1))
    w2, q2 = forstner(ramp)
    assert np.allclose(w2[10:40, 10:40], 0.0) and np.allclose(q2[10:40, 10:40], 0.0)


def test_points_are_the_corners():
    img, corners = _squares()
    pts = forstner_points(img, window=5, min_roundness=0.5, weight_factor=1.0, nms_radius=4)
    assert len(pts) == 8
    d = np.linalg.norm(pts.points[:, None, :] - corners[None, :, :], axis=2)
    # optimal point estimation: near the corner (the w maximum itself is 2.1 px inside); the blur
    # rounds the corner, which leaves ~0.2 px along the diagonal
    assert d.min(axis=1).max() <= 0.3, d.min(axis=1)
    assert (d.min(axis=0) <= 0.3).all()  # every corner found
    assert np.all(np.diff(pts.weight) <= 0)
    # mask and max_points
    mask = np.zeros_like(img, dtype=bool)
    mask[:60] = True
    assert len(forstner_points(img, nms_radius=4, mask=mask)) == 4
    assert len(forstner_points(img, nms_radius=4, max_points=3)) == 3


def test_bad_input():
    with pytest.raises(InputError, match="window"):
        forstner(np.zeros((10, 10)), window=4)
    with pytest.raises(InputError, match="2-D"):
        forstner(np.zeros((10, 10, 3)))
    with pytest.raises(InputError, match="mask"):
        forstner_points(np.random.default_rng(0).normal(size=(30, 30)), mask=np.ones((3, 3), bool))
    assert len(forstner_points(np.full((40, 40), 7.0))) == 0
