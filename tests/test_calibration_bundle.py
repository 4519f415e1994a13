"""Self-calibrating bundle adjustment against exact synthetic truth with injected image noise of known σ.

Image coordinates are the exact projections of the rig cameras (distortion included) plus Gaussian
noise; the calibration starts from its own automatic approximations (DLT / calibrateCamera / PnP /
essential matrix), never from the truth.
"""

import numpy as np
import pytest

from dapuzzo_nb.calibration import Observations, calibrate_bar, calibrate_rigid
from dapuzzo_nb.camera import rotation_from_angles
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.synth import targets as T
from dapuzzo_nb.synth.rigs import rig

FREE_ALL = ("c", "xh", "yh", "k1", "k2", "p1", "p2", "sc", "sh")
IO = list(FREE_ALL)


@pytest.fixture(scope="module")
def field():
    return T.reference_field()


@pytest.fixture(scope="module")
def triplet():
    return rig("validation-triplet")


def _obs(cams, rows):
    return Observations.build([c.name for c in cams], [c.size for c in cams], rows)


def _local(field):
    return {int(i): x for i, x in zip(field.ids, field.xyz_mm)}


def test_field_sigma0_and_interior_within_3_sigma(field, triplet):
    sigma = 0.05
    rows = T.projected_observations(triplet, field.xyz_mm, field.ids, noise_px=sigma, seed=11)
    res = calibrate_rigid(_obs(triplet, rows), _local(field), triplet[0].pixel_mm, free=FREE_ALL)
    assert res.converged and not res.rank_deficient
    assert 0.9 < res.sigma0_px / sigma < 1.1
    assert res.sigma0_um == pytest.approx(res.sigma0_px * 7.4, rel=1e-9)
    df = res.with_truth(triplet)
    io = df[df.parameter.isin(IO)]
    assert len(io) == 3 * len(IO)
    assert (io.error_sigma.abs() < 3.0).all(), io[io.error_sigma.abs() >= 3.0]
    # the camera constant to < 0.05 mm (0.3 %) from one image per camera
    c = df[df.parameter == "c"]
    assert (np.abs(c.value - c.truth) < 0.05).all()
    # exterior orientation too (the field defines the datum: same frame as the truth)
    x0 = df[df.parameter.isin(["X0", "Y0", "Z0"])]
    assert (x0.error_sigma.abs() < 3.5).all()
    assert len(res.check_points) == 0
    assert {"camera", "parameter_a", "parameter_b", "rho"} <= set(res.correlations.columns)
    assert (res.correlations.rho.abs() > 0.9).all()
    per_img = res.per_image()
    assert len(per_img) == 3 and (per_img.rms_px < 2 * sigma).all()


def test_reported_sigma_agrees_with_spread_over_noise_draws(field, triplet):
    sigma = 0.05
    vals, sigs = [], []
    for seed in range(10):
        rows = T.projected_observations(triplet, field.xyz_mm, field.ids, noise_px=sigma, seed=100 + seed)
        res = calibrate_rigid(
            _obs(triplet, rows), _local(field), triplet[0].pixel_mm, free=("c", "xh", "yh", "k1", "k2", "p1", "p2")
        )
        p = res.parameters[res.parameters.camera == "centre"].set_index("parameter")
        vals.append(p.loc[["c", "xh", "yh", "k1"], "value"].to_numpy(float))
        sigs.append(p.loc[["c", "xh", "yh", "k1"], "sigma"].to_numpy(float))
    ratio = np.std(vals, axis=0, ddof=1) / np.mean(sigs, axis=0)
    # 10 draws: the sample std scatters by ~25 %
    assert np.all((ratio > 0.55) & (ratio < 1.6)), ratio


def test_moved_field_check_points_within_1_50000_of_field_size(field):
    cams = rig("face-five")
    rng = np.random.default_rng(3)
    ctr = field.xyz_mm.mean(0)
    poses = []
    for k in range(6):
        R = rotation_from_angles(*rng.uniform(-0.15, 0.15, 3)) if k else np.eye(3)
        poses.append((R, ctr - R @ ctr + (rng.uniform(-20, 20, 3) if k else 0.0)))
    # 0.01 px: about twice the precision measured on the rendered circles (0.0055 px, test_calibration_targets)
    rows = T.projected_observations(cams, field.xyz_mm, field.ids, poses, noise_px=0.01, seed=1)
    circ = field.ids[np.array([k == "circle" for k in field.kind])]
    check = circ[::8]
    res = calibrate_rigid(_obs(cams, rows), _local(field), cams[0].pixel_mm, free=FREE_ALL, check_ids=check)
    assert 0.9 < res.sigma0_px / 0.01 < 1.1
    assert len(res.check_points) == len(check)
    rms = float(np.sqrt(np.mean(res.check_points.error_mm**2)))
    assert res.check_points.error_mm.max() <= field.size_mm / 50_000
    assert rms <= field.size_mm / 100_000
    # the reported check-point σ agrees with the actual errors
    assert 0.5 < rms / np.sqrt(np.mean(res.check_points.sigma_mm**2)) < 2.0
    df = res.with_truth(cams)
    io = df[df.parameter.isin(IO)]
    assert (io.error_sigma.abs() < 3.0).all()


def test_charuco_board_sequence(triplet):
    spec = T.CharucoSpec()
    poses = T.charuco_poses(triplet, 10, spec, seed=4)
    corners = spec.corners_mm()
    rows = T.projected_observations(triplet, corners, np.arange(len(corners)), poses, noise_px=0.1, seed=2)
    local = {i: x for i, x in enumerate(corners)}
    res = calibrate_rigid(_obs(triplet, rows), local, triplet[0].pixel_mm, free=FREE_ALL)
    assert 0.9 < res.sigma0_px / 0.1 < 1.1
    df = res.with_truth(triplet)
    io = df[df.parameter.isin(IO)]
    assert (io.error_sigma.abs() < 3.0).all(), io
    # the world is the board at the reference frame: the exterior orientation agrees within 3 σ
    R0, t0 = poses[res.extras["reference_frame"]]
    truth_board = [
        c.replace(projection_centre_mm=R0.T @ (c.projection_centre_mm - t0), rotation=R0.T @ c.rotation)
        for c in triplet
    ]
    eo = res.with_truth(truth_board)
    eo = eo[eo.parameter.isin(["X0", "Y0", "Z0", "omega", "phi", "kappa"])]
    assert (eo.error_sigma.abs() < 3.0).all(), eo


def test_bar_recovers_scale_to_0_05_percent(triplet):
    L = 150.0
    ends = T.bar_sequence(triplet, 40, L, seed=5)
    rng = np.random.default_rng(9)
    rows = []
    for f in range(len(ends)):
        for c, cam in enumerate(triplet):
            uv = cam.project(ends[f]) + rng.normal(0, 0.05, (2, 2))
            if rng.random() < 0.5:  # the detector gives the two targets in arbitrary order
                uv = uv[::-1]
            rows.append((c, f, np.array([0, 1]), uv))
    res = calibrate_bar(_obs(triplet, rows), L, triplet[0].pixel_mm, focal_mm=16.0, free=FREE_ALL)
    assert 0.9 < res.sigma0_px / 0.05 < 1.1
    est = {c.name: c.projection_centre_mm for c in res.cameras}
    tru = {c.name: c.projection_centre_mm for c in triplet}
    for a, b in (("left", "right"), ("left", "centre"), ("centre", "right")):
        scale = np.linalg.norm(est[a] - est[b]) / np.linalg.norm(tru[a] - tru[b])
        assert abs(scale - 1) < 5e-4, (a, b, scale)
    df = res.with_truth(triplet)
    io = df[df.parameter.isin(IO)]
    assert (io.error_sigma.abs() < 3.0).all(), io


def test_camera_that_never_sees_the_target_is_reported_and_rest_calibrated(field, triplet):
    rows = T.projected_observations(triplet, field.xyz_mm, field.ids, noise_px=0.05, seed=3)
    rows = [r for r in rows if r[0] != 2]
    res = calibrate_rigid(_obs(triplet, rows), _local(field), triplet[0].pixel_mm)
    assert [c.name for c in res.cameras] == ["left", "centre"]
    assert any(r.camera == "right" and "never sees" in r.reason for r in res.skipped.itertuples())
    assert 0.9 < res.sigma0_px / 0.05 < 1.1


def test_too_few_targets_is_a_clear_error(field, triplet):
    rows = T.projected_observations(triplet, field.xyz_mm[:5], field.ids[:5], noise_px=0.05)
    with pytest.raises(InputError, match="no camera|enough|too few"):
        calibrate_rigid(_obs(triplet, rows), _local(field), triplet[0].pixel_mm)


def test_blunders_are_rejected_by_data_snooping(field, triplet):
    rows = T.projected_observations(triplet, field.xyz_mm, field.ids, noise_px=0.05, seed=8)
    c, f, ids, uv = rows[1]
    uv = uv.copy()
    uv[[3, 50, 100]] += [[4.0, -3.0], [-5.0, 0.0], [0.0, 6.0]]
    rows[1] = (c, f, ids, uv)
    res = calibrate_rigid(_obs(triplet, rows), _local(field), triplet[0].pixel_mm)
    r = res.residuals
    bad = r[(r.camera == triplet[1].name) & r.point.isin(ids[[3, 50, 100]])]
    assert len(bad) == 3 and not bad.used.any()
    assert r.used.sum() >= len(r) - 6
    assert 0.9 < res.sigma0_px / 0.05 < 1.1
