"""CMM reference profiles (thesis 6.1): counts, noise, frame transform."""

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.synth import DummyHead, cmm_profiles


@pytest.fixture(scope="module")
def head():
    return DummyHead()


@pytest.fixture(scope="module")
def cmm(head):
    return cmm_profiles(head, seed=4, return_true_points=True)


def test_counts_and_profiles(cmm):
    ref, ids, T, true_pts = cmm
    assert ref.shape == (2448, 3) and ids.shape == (2448,)
    assert np.array_equal(np.unique(ids), np.arange(37))
    counts = np.bincount(ids)
    assert counts.min() >= 10 and counts.sum() == 2448 and counts.max() < 120
    # each profile lies in a plane x = const of the object frame, on the right half of the face
    for k in range(37):
        x = true_pts[ids == k, 0]
        assert np.ptp(x) < 1e-9
    assert true_pts[:, 0].min() > 0 and (true_pts[:, 1] < 0).mean() > 0.9


def test_noise_and_true_points_on_surface(head, cmm):
    ref, ids, T, true_pts = cmm
    assert np.abs(head.signed_distance(true_pts)).max() < 1e-6
    R, t = T[:3, :3], T[:3, 3]
    back = (ref - t) @ R  # object frame
    e = back - true_pts
    assert 0.0045 < e.std() < 0.0055 and abs(e.mean()) < 0.0005  # 5 µm per coordinate
    d = head.signed_distance(back)
    assert 0.003 < d.std() < 0.007  # noise along the normal


def test_transform_is_rigid_and_unknown(cmm):
    ref, ids, T, true_pts = cmm
    R, t = T[:3, :3], T[:3, 3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    angle = np.degrees(np.arccos((np.trace(R) - 1) / 2))
    assert 5.0 <= angle <= 15.0
    assert (np.abs(t) >= 20.0).all() and (np.abs(t) <= 60.0).all()
    assert np.abs(ref - true_pts).max() > 20.0  # not given in the object frame


def test_spacing_is_even_along_each_profile(cmm):
    _, ids, _, true_pts = cmm
    for k in (0, 18, 36):
        p = true_pts[ids == k]
        step = np.linalg.norm(np.diff(p, axis=0), axis=1)
        assert step.max() < 1.3 * np.median(step)


def test_seed_and_bad_arguments(head):
    a = cmm_profiles(head, n_profiles=5, n_points=100, seed=1)
    b = cmm_profiles(head, n_profiles=5, n_points=100, seed=1)
    c = cmm_profiles(head, n_profiles=5, n_points=100, seed=2)
    assert np.array_equal(a[0], b[0]) and not np.allclose(a[2], c[2])
    with pytest.raises(InputError, match="n_points"):
        cmm_profiles(head, n_profiles=37, n_points=10)
    with pytest.raises(InputError, match="noise_mm"):
        cmm_profiles(head, noise_mm=-1)
    with pytest.raises(InputError, match="head"):
        cmm_profiles("head")
    with pytest.raises(InputError, match="x_range_mm"):
        cmm_profiles(head, x_range_mm=(10.0, 200.0))
