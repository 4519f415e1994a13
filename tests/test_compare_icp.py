"""ICP alignment (thesis §6.3.1): known rigid transforms recovered on an asymmetric analytic surface."""

import numpy as np
import pytest

from dapuzzo_nb.compare import align, apply_transform, coarse_alignment, detect_unit_mismatch, icp_point_to_plane
from dapuzzo_nb.compare import rotation_angle_deg as angle
from dapuzzo_nb.compare.analytic import bumpy_ellipsoid_cloud, bumpy_ellipsoid_profiles, random_rigid_transform
from dapuzzo_nb.errors import InputError


@pytest.fixture(scope="module")
def scene():
    cloud = bumpy_ellipsoid_cloud(25_000, seed=1)  # dense measured cloud, spacing ≈ 0.35 mm
    truth, _ = bumpy_ellipsoid_profiles(16, 50)  # CMM-like profiles on half of it, exact
    T = random_rigid_transform(12.0, [5.0, -3.0, 8.0], seed=3)  # reference frame -> cloud frame
    ref = apply_transform(np.linalg.inv(T), truth)
    return cloud, ref, truth, T


def _errors(T_est, T_true):
    dT = T_est @ np.linalg.inv(T_true)
    return angle(dT[:3, :3]), float(np.linalg.norm(dT[:3, 3]))


def test_exact_data_recovers_transform(scene):
    cloud, ref, truth, T = scene
    al = align(ref, cloud)
    rot, tra = _errors(al.transform, T)
    assert al.converged
    assert rot < 1e-3 and tra < 1e-3, (rot, tra)  # < 0.001°, < 1 µm
    assert np.linalg.norm(apply_transform(al.transform, ref) - truth, axis=1).max() < 1e-3
    assert al.rms_mm < 1e-3 and al.mean_abs_mm <= al.rms_mm
    assert al.n_inliers > 0.7 * len(ref)


def test_one_percent_gross_outliers_do_not_bias(scene):
    cloud, ref, truth, T = scene
    rng = np.random.default_rng(5)
    bad = ref.copy()
    idx = rng.choice(len(ref), len(ref) // 100, replace=False)
    bad[idx] += rng.normal(0.0, 5.0, (len(idx), 3))  # 5 mm blunders
    al = icp_point_to_plane(bad, cloud, initial_transform=coarse_alignment(ref, cloud))
    rot, tra = _errors(al.transform, T)
    assert rot < 1e-2 and tra < 5e-3, (rot, tra)  # < 0.01°, < 5 µm
    assert not al.inlier[idx].any() or al.inlier[idx].mean() < 0.5  # blunders are down-weighted


def test_given_start_transform_and_noise(scene):
    cloud, ref, truth, T = scene
    rng = np.random.default_rng(7)
    noisy_cloud = cloud + rng.normal(0.0, 0.2 / np.sqrt(3.0), cloud.shape)  # Helmert σ = 0.2 mm
    start = random_rigid_transform(2.0, [0.5, 0.5, -0.5], seed=9) @ T
    al = icp_point_to_plane(ref, noisy_cloud, initial_transform=start)
    rot, tra = _errors(al.transform, T)
    assert rot < 0.2 and tra < 0.2, (rot, tra)
    # the residual reflects the cloud noise (averaged by the local quadric), not an alignment failure
    assert 0.01 < al.rms_mm < 0.2


def test_mirrored_reference_is_detected(scene):
    cloud, ref, _, _ = scene
    mirrored = ref * np.array([1.0, -1.0, 1.0])
    with pytest.raises(InputError, match="mirrored"):
        align(mirrored, cloud)


def test_unit_mismatch_is_detected(scene):
    cloud, ref, _, _ = scene
    assert detect_unit_mismatch(ref, cloud) is None
    msg = detect_unit_mismatch(ref / 1000.0, cloud)
    assert msg is not None and "'m'" in msg and "--reference-unit m" in msg
    assert "'in'" in detect_unit_mismatch(ref / 25.4, cloud)


def test_no_overlap_raises(scene):
    cloud, ref, _, T = scene
    away = T.copy()
    away[:3, 3] += [500.0, 0.0, 0.0]
    with pytest.raises(InputError, match="overlap"):
        icp_point_to_plane(ref, cloud, initial_transform=away)


def test_bad_transform_and_parameters(scene):
    cloud, ref, _, _ = scene
    refl = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(InputError, match="reflection"):
        icp_point_to_plane(ref, cloud, initial_transform=refl)
    with pytest.raises(InputError, match="4x4"):
        icp_point_to_plane(ref, cloud, initial_transform=np.eye(3))
    with pytest.raises(InputError, match="trim"):
        icp_point_to_plane(ref, cloud, trim=0.05)
    nan_cloud = cloud.copy()
    nan_cloud[10] = np.nan
    with pytest.raises(InputError, match="cloud: 1 of"):
        align(ref, nan_cloud)
