"""Thesis camera ↔ OpenCV (dapuzzo_nb.camera.opencv): cv2.projectPoints agrees to < 1e-6 px on 10 000
points where the models coincide; the shear (skew) residual is reported where they do not."""

import cv2
import numpy as np
import pytest

from dapuzzo_nb.camera import Camera, from_opencv, look_at_rotation, opencv_skew_residual_px, to_opencv

W, H, PX = 640, 480, 0.0074


def camera(sh=0.0, **kw) -> Camera:
    centre = np.array([250.0, -950.0, 140.0])
    R = look_at_rotation(centre, (0.0, 0.0, 0.0))
    base = dict(xh_mm=0.06, yh_mm=-0.04, k1=-3e-3, k2=5e-5, k3=-2e-7, p1=3e-5, p2=-2e-5, sc=1.0015, sh=sh)
    base.update(kw)
    return Camera("cv", (W, H), 12.0, (PX, PX * 1.02), centre, R, **base)


def view_points(cam: Camera, n=10_000, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    uv = np.column_stack([rng.uniform(0, W - 1, n), rng.uniform(0, H - 1, n)])
    return cam.projection_centre_mm + cam.rays(uv) * rng.uniform(500, 1500, n)[:, None]


def cv_project(ocv, pts) -> np.ndarray:
    proj, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), ocv.rvec, ocv.t, ocv.K, ocv.dist)
    return proj.reshape(-1, 2)


def test_to_opencv_matches_project_points_10000():
    cam = camera()
    ocv = to_opencv(cam)
    pts = view_points(cam)
    err = np.abs(cv_project(ocv, pts) - cam.project(pts)).max()
    assert err < 1e-6
    assert ocv.K[0, 1] == 0.0 and ocv.K[2].tolist() == [0.0, 0.0, 1.0]
    assert ocv.K[0, 0] == pytest.approx(1.0015 * 12.0 / PX)
    assert ocv.K[1, 1] == pytest.approx(12.0 / (PX * 1.02))
    assert ocv.dist[0] == pytest.approx(-3e-3 * 144.0) and ocv.dist[4] == pytest.approx(-2e-7 * 12.0**6)
    # OpenCV's camera looks along +z: points in view have positive camera z
    zc = (ocv.R @ pts.T).T[:, 2] + ocv.t[2]
    assert np.all(zc > 0)


def test_from_opencv_inverse_of_to_opencv():
    for sh in (0.0, 2e-3):
        cam = camera(sh=sh)
        ocv = to_opencv(cam)
        back = from_opencv(cam.name, cam.size, ocv.K, ocv.dist, ocv.R, ocv.t, pixel_mm=cam.pixel_mm)
        for k in ("c_mm", "xh_mm", "yh_mm", "k1", "k2", "k3", "p1", "p2", "sc", "sh"):
            assert getattr(back, k) == pytest.approx(getattr(cam, k), rel=1e-9, abs=1e-15), k
        assert np.abs(back.rotation - cam.rotation).max() < 1e-12
        assert np.abs(back.projection_centre_mm - cam.projection_centre_mm).max() < 1e-9
        pts = view_points(cam, 2000)
        assert np.abs(back.project(pts) - cam.project(pts)).max() < 1e-9
        # rvec form gives the same camera
        via_rvec = from_opencv(cam.name, cam.size, ocv.K, ocv.dist, rvec=ocv.rvec, t=ocv.t, pixel_mm=cam.pixel_mm)
        assert np.abs(via_rvec.project(pts) - cam.project(pts)).max() < 1e-8


def test_from_random_opencv_parameters_matches_project_points():
    rng = np.random.default_rng(4)
    for trial in range(5):
        fx, fy = rng.uniform(800, 2500), rng.uniform(800, 2500)
        Kmat = np.array([[fx, 0.0, rng.uniform(280, 360)], [0.0, fy, rng.uniform(200, 280)], [0.0, 0.0, 1.0]])
        dist = np.array(
            [
                rng.uniform(-0.3, 0.1),
                rng.uniform(-0.2, 0.2),
                rng.normal(0, 1e-3),
                rng.normal(0, 1e-3),
                rng.uniform(-0.1, 0.1),
            ]
        )
        rvec = rng.normal(0, 0.6, 3)
        t = np.array([rng.normal(0, 50), rng.normal(0, 50), rng.uniform(800, 1200)])
        px = None if trial % 2 else 0.0055
        cam = from_opencv(f"r{trial}", (W, H), Kmat, dist, rvec=rvec, t=t, pixel_mm=px)
        # points in front of the OpenCV camera, inside the image (distortion is monotonic there)
        xn = np.column_stack([rng.uniform(-0.15, 0.15, 10_000), rng.uniform(-0.12, 0.12, 10_000)])
        z = rng.uniform(500, 2000, 10_000)
        Xc = np.column_stack([xn * z[:, None], z])
        Rm = cv2.Rodrigues(rvec)[0]
        pts = (Rm.T @ (Xc - t).T).T
        proj, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), rvec, t, Kmat, dist)
        assert np.abs(proj.reshape(-1, 2) - cam.project(pts)).max() < 1e-6
        if px is not None:
            assert cam.c_mm == pytest.approx(fy * px) and cam.pixel_mm == (px, px)


def test_four_term_distortion_and_rational_terms_rejected():
    cam = camera(k3=0.0)
    ocv = to_opencv(cam)
    four = from_opencv("f", cam.size, ocv.K, ocv.dist[:4], ocv.R, ocv.t, pixel_mm=cam.pixel_mm)
    assert four.k3 == 0.0 and four.k1 == pytest.approx(cam.k1)
    eight_zero = from_opencv("f", cam.size, ocv.K, np.r_[ocv.dist, 0, 0, 0], ocv.R, ocv.t, pixel_mm=cam.pixel_mm)
    assert eight_zero.k2 == pytest.approx(cam.k2)
    with pytest.raises(ValueError, match="rational"):
        from_opencv("f", cam.size, ocv.K, np.r_[ocv.dist, 0.1, 0, 0], ocv.R, ocv.t)
    with pytest.raises(ValueError, match="rvec"):
        from_opencv("f", cam.size, ocv.K, ocv.dist)


def test_shear_goes_to_skew_and_residual_is_reported():
    cam = camera(sh=1e-3)
    ocv = to_opencv(cam)
    assert ocv.K[0, 1] == pytest.approx(np.sin(1e-3) * 12.0 / PX)
    pts = view_points(cam, 5000, seed=2)
    # with the skew applied by hand (normalized distorted coordinates through the full K) it is exact
    nd, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), ocv.rvec, ocv.t, np.eye(3), ocv.dist)
    nd = nd.reshape(-1, 2)
    full = (ocv.K @ np.column_stack([nd, np.ones(len(nd))]).T).T[:, :2]
    assert np.abs(full - cam.project(pts)).max() < 1e-6
    # cv2.projectPoints drops the skew: the residual is |s · y_n| ≈ sin(sh) c/px · max |y_n|
    res = opencv_skew_residual_px(cam)
    skew_only = np.abs(cv_project(ocv, pts) - cam.project(pts)).max()
    assert res > 0.1 and res == pytest.approx(skew_only, rel=0.05)
    y_max = np.abs(nd[:, 1]).max()
    assert res == pytest.approx(ocv.K[0, 1] * y_max, rel=0.05)
    assert opencv_skew_residual_px(camera(sh=0.0)) < 1e-6
