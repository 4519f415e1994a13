"""The thesis camera model (dapuzzo_nb.camera.model / kernels): conventions, projection against an
independent implementation of the formulas, ray round trips, Jacobians, epipolar curves, image
undistortion and validation. Numbers are asserted against exact ground truth."""

import cv2
import numpy as np
import pytest

from dapuzzo_nb.camera import (
    Camera,
    angles_from_rotation,
    epipolar_curve,
    epipolar_line,
    look_at_rotation,
    rotation_from_angles,
    undistort_image,
)
from dapuzzo_nb.camera import kernels as K
from dapuzzo_nb.errors import InputError

W, H, PX = 640, 480, 0.0074


def strong_camera(name="strong", centre=(40.0, -900.0, 120.0), target=(0.0, 0.0, 0.0)) -> Camera:
    """8 mm lens on a 640x480 sensor, ~28 px barrel distortion in the corners, decentring, affinity, shear."""
    R = look_at_rotation(centre, target, up=(0.0, 0.0, 1.0))
    return Camera(
        name,
        (W, H),
        8.0,
        (PX, PX * 1.01),
        np.array(centre),
        R,
        xh_mm=0.05,
        yh_mm=-0.03,
        k1=-8e-3,
        k2=2e-4,
        k3=-1e-6,
        p1=2e-4,
        p2=-1e-4,
        sc=1.002,
        sh=1e-3,
    )


def reference_project(cam: Camera, pts: np.ndarray) -> np.ndarray:
    """The thesis model written out once more with numpy (docs/camera.md, eqs. 1-4)."""
    d = pts - cam.projection_centre_mm
    xc = d @ cam.rotation  # rows: R^T (X - X0)
    xb = -cam.c_mm * xc[:, 0] / xc[:, 2]
    yb = -cam.c_mm * xc[:, 1] / xc[:, 2]
    r2 = xb**2 + yb**2
    rad = cam.k1 * r2 + cam.k2 * r2**2 + cam.k3 * r2**3
    xd = xb * (1 + rad) + cam.p1 * (r2 + 2 * xb**2) + 2 * cam.p2 * xb * yb
    yd = yb * (1 + rad) + cam.p2 * (r2 + 2 * yb**2) + 2 * cam.p1 * xb * yb
    x = cam.sc * xd - np.sin(cam.sh) * yd + cam.xh_mm
    y = np.cos(cam.sh) * yd + cam.yh_mm
    w, h = cam.size
    return np.column_stack([(w - 1) / 2 + x / cam.pixel_mm[0], (h - 1) / 2 - y / cam.pixel_mm[1]])


def points_in_view(cam: Camera, n: int, depth=(600.0, 1300.0), seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w, h = cam.size
    uv = np.column_stack([rng.uniform(0, w - 1, n), rng.uniform(0, h - 1, n)])
    d = rng.uniform(*depth, n)
    return cam.projection_centre_mm + cam.rays(uv) * d[:, None]


# --- conventions ---------------------------------------------------------------------------------
def test_optical_axis_projects_to_image_centre_and_opencv_agrees():
    cam = Camera("c", (W, H), 16.0, (PX, PX), (0.0, 0.0, 1000.0), np.eye(3))
    uv = cam.project([[0.0, 0.0, 0.0]])[0]
    assert uv == pytest.approx([(W - 1) / 2, (H - 1) / 2], abs=1e-12)
    assert cam.principal_point_px == pytest.approx(((W - 1) / 2, (H - 1) / 2), abs=1e-12)
    # object +X is image right (u grows), object +Y is image up (v decreases)
    right_up = cam.project([[10.0, 10.0, 0.0]])[0]
    step = 16.0 / PX * 10.0 / 1000.0
    assert right_up == pytest.approx([(W - 1) / 2 + step, (H - 1) / 2 - step], abs=1e-9)
    from dapuzzo_nb.camera import to_opencv

    ocv = to_opencv(cam)
    proj, _ = cv2.projectPoints(np.array([[0.0, 0.0, 0.0], [10.0, 10.0, 0.0]]), ocv.rvec, ocv.t, ocv.K, ocv.dist)
    assert proj.reshape(-1, 2) == pytest.approx(np.array([uv, right_up]), abs=1e-9)


def test_rendered_dot_centroid_is_its_projection():
    """Integers are pixel centres: the grey-value centroid (indices u, v) of a rendered dot is its projection."""
    cam = Camera("c", (160, 120), 16.0, (PX * 4, PX * 4), (0.0, 0.0, 1000.0), np.eye(3))
    dot = np.array([[12.3, -7.1, 0.0]])
    v, u = np.mgrid[0:120, 0:160].astype(float)
    uv = np.column_stack([u.ravel(), v.ravel()])
    rays = cam.rays(uv)
    t = -cam.projection_centre_mm[2] / rays[:, 2]
    hit = cam.projection_centre_mm + rays * t[:, None]
    sigma_mm = 4.0  # ≈ 2.2 px
    img = np.exp(-((hit - dot) ** 2).sum(axis=1) / (2 * sigma_mm**2)).reshape(120, 160)
    centroid = np.array([(img * u).sum(), (img * v).sum()]) / img.sum()
    expected = cam.project(dot)[0]
    assert np.abs(centroid - expected).max() < 1e-4
    # a +0.5 convention error would show up as a 0.5 px offset
    assert expected == pytest.approx([79.5 + 12.3 / 1000 * 16 / (4 * PX), 59.5 + 7.1 / 1000 * 16 / (4 * PX)], abs=1e-9)


def test_project_matches_reference_formulas():
    cam = strong_camera()
    pts = points_in_view(cam, 5000)
    assert np.abs(cam.project(pts) - reference_project(cam, pts)).max() < 1e-9


def test_behind_camera_is_nan_and_depth_sign():
    cam = strong_camera()
    front = cam.projection_centre_mm + 500 * cam.viewing_direction
    back = cam.projection_centre_mm - 500 * cam.viewing_direction
    uv = cam.project(np.array([front, back]))
    assert np.isfinite(uv[0]).all() and np.isnan(uv[1]).all()
    assert cam.depth(np.array([front, back])) == pytest.approx([500.0, -500.0])


# --- rays and undistortion --------------------------------------------------------------------------
def test_ray_round_trip_whole_image_strong_distortion():
    cam = strong_camera()
    u, v = np.meshgrid(np.linspace(0, W - 1, 41), np.linspace(0, H - 1, 31))
    uv = np.column_stack([u.ravel(), v.ravel()])
    corner_shift = cam.undistort_points(np.array([[0.0, 0.0]])) - np.array([[0.0, 0.0]])
    assert np.hypot(*corner_shift[0]) > 20.0  # the distortion really is strong
    pts = cam.projection_centre_mm + cam.rays(uv) * 700.0
    assert np.abs(cam.project(pts) - uv).max() < 1e-6
    ideal = cam.undistort_points(uv)
    assert np.abs(cam.distort_points(ideal) - uv).max() < 1e-6
    # ideal pixels are the projections of the distortion-free camera
    assert np.abs(cam.without_distortion().project(pts) - ideal).max() < 1e-6


def test_rays_are_unit_and_through_projection():
    cam = strong_camera()
    pts = points_in_view(cam, 200, seed=3)
    rays = cam.rays(cam.project(pts))
    assert np.linalg.norm(rays, axis=1) == pytest.approx(np.ones(200), abs=1e-12)
    d = pts - cam.projection_centre_mm
    d /= np.linalg.norm(d, axis=1)[:, None]
    assert np.abs(rays - d).max() < 1e-9


# --- Jacobians ------------------------------------------------------------------------------------
def test_jacobian_against_central_differences():
    cam = strong_camera()
    pts = points_in_view(cam, 300, seed=5)
    uv, J = cam.project_with_jacobian(pts)
    assert np.abs(uv - cam.project(pts)).max() < 1e-12
    h = 1e-3  # mm
    num = np.empty_like(J)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        num[:, :, k] = (cam.project(pts + e) - cam.project(pts - e)) / (2 * h)
    scale = np.abs(J).max()
    assert scale > 0.1  # px/mm: ~ c / (px * depth)
    assert np.abs(J - num).max() < 1e-6 * scale


# --- epipolar geometry ------------------------------------------------------------------------------
def test_epipolar_curve_through_projection_of_ray_points():
    tmpl = strong_camera("t", centre=(-300.0, -900.0, 50.0))
    srch = strong_camera("s", centre=(350.0, -880.0, 90.0))
    P = np.array([[20.0, 30.0, -15.0]])
    p_t = tmpl.project(P)[0]
    dep = float(tmpl.depth(P)[0])
    curve = epipolar_curve(tmpl, p_t, srch, (dep - 200.0, dep + 200.0), n=3)
    assert curve.shape == (3, 2)
    assert np.abs(curve[1] - srch.project(P)[0]).max() < 1e-5  # the true depth is the middle sample
    # every sample is the projection of a point on the template ray at that depth
    ray = tmpl.rays(p_t[None])[0]
    for d, uv in zip(np.linspace(dep - 200.0, dep + 200.0, 3), curve):
        X = tmpl.projection_centre_mm + ray * d / float(ray @ tmpl.viewing_direction)
        assert np.abs(tmpl.project(X[None])[0] - p_t).max() < 1e-6
        assert np.abs(srch.project(X[None])[0] - uv).max() < 1e-9
    # distortion bends the curve: a dense curve still passes within 1e-3 px of the true point
    dense = epipolar_curve(tmpl, p_t, srch, (dep - 317.0, dep + 211.0), n=2000)
    q = srch.project(P)[0]
    a, b = dense[:-1], dense[1:]
    t = np.clip(((q - a) * (b - a)).sum(1) / ((b - a) ** 2).sum(1), 0, 1)
    assert np.min(np.linalg.norm(a + t[:, None] * (b - a) - q, axis=1)) < 1e-3


def test_epipolar_line_exact_without_distortion():
    tmpl = strong_camera("t", centre=(-300.0, -900.0, 50.0)).without_distortion()
    srch = strong_camera("s", centre=(350.0, -880.0, 90.0)).without_distortion()
    P = np.array([[20.0, 30.0, -15.0], [60.0, -40.0, 80.0]])
    p_t = tmpl.project(P[:1])[0]
    # the second point on the same template ray, other depth
    ray = tmpl.rays(p_t[None])[0]
    P[1] = tmpl.projection_centre_mm + ray * 1300.0
    centre, direction = epipolar_line(tmpl, p_t, srch, (500.0, 1500.0))
    assert np.linalg.norm(direction) == pytest.approx(1.0)
    normal = np.array([-direction[1], direction[0]])
    for q in srch.project(P):
        assert abs((q - centre) @ normal) < 1e-6
    # consistent with the fundamental matrix of the two pinhole cameras
    from dapuzzo_nb.camera import to_opencv

    a, b = to_opencv(tmpl), to_opencv(srch)
    R_rel = b.R @ a.R.T
    t_rel = b.t - R_rel @ a.t
    tx = np.array([[0, -t_rel[2], t_rel[1]], [t_rel[2], 0, -t_rel[0]], [-t_rel[1], t_rel[0], 0]])
    F = np.linalg.inv(b.K).T @ tx @ R_rel @ np.linalg.inv(a.K)
    line = F @ np.array([p_t[0], p_t[1], 1.0])
    line /= np.hypot(line[0], line[1])
    assert abs(line[:2] @ direction) < 1e-9
    assert abs(line @ np.array([centre[0], centre[1], 1.0])) < 1e-6


def test_epipolar_bad_depth_range():
    cam = strong_camera()
    with pytest.raises(ValueError):
        epipolar_curve(cam, (100.0, 100.0), cam, (500.0, 400.0))


# --- image undistortion (appendix A.2.2, fig. A.8) -----------------------------------------------------
def _pincushion() -> Camera:
    return Camera("p", (160, 120), 8.0, (PX * 4, PX * 4), (0.0, 0.0, 1000.0), np.eye(3), k1=6e-3, xh_mm=0.04)


def test_undistort_image_constant_and_black_outside():
    cam = _pincushion()
    v, u = np.mgrid[0:120, 0:160].astype(float)
    uv = np.column_stack([u.ravel(), v.ravel()])
    src = cam.distort_points(uv)
    inside = ((src[:, 0] >= 0) & (src[:, 0] <= 159) & (src[:, 1] >= 0) & (src[:, 1] <= 119)).reshape(120, 160)
    margin = np.minimum.reduce([src[:, 0], 159 - src[:, 0], src[:, 1], 119 - src[:, 1]]).reshape(120, 160)
    clear = np.abs(margin) > 1e-9
    assert (~inside).sum() > 200  # pincushion: the corners of the new image are black
    out = undistort_image(np.full((120, 160), 200.0), cam)
    assert np.abs(out[inside & clear] - 200.0).max() < 1e-12
    assert np.all(out[~inside & clear] == 0.0)


def test_undistort_image_recovers_ideal_image():
    cam = _pincushion()

    def f(u, v):
        return 100.0 + 80.0 * np.sin(2 * np.pi * u / 50.0) * np.cos(2 * np.pi * v / 60.0)

    v, u = np.mgrid[0:120, 0:160].astype(float)
    uv = np.column_stack([u.ravel(), v.ravel()])
    ideal_of_observed = cam.undistort_points(uv)  # where each observed pixel sits in the ideal image
    observed = f(ideal_of_observed[:, 0], ideal_of_observed[:, 1]).reshape(120, 160)
    out = undistort_image(observed, cam)
    src = cam.distort_points(uv)
    ok = ((src[:, 0] > 0.5) & (src[:, 0] < 158.5) & (src[:, 1] > 0.5) & (src[:, 1] < 118.5)).reshape(120, 160)
    err = np.abs(out - f(u, v))[ok]
    assert err.mean() < 0.3 and err.max() < 1.5  # bilinear resampling of a smooth image
    # without distortion the image is unchanged, and integer dtypes are kept
    img8 = np.clip(observed, 0, 255).astype(np.uint8)
    same = undistort_image(img8, cam.without_distortion())
    assert same.dtype == np.uint8 and np.array_equal(same, img8)
    rgb = np.stack([img8, img8 // 2, 255 - img8], axis=-1)
    out_rgb = undistort_image(rgb, cam)
    assert out_rgb.shape == rgb.shape and np.array_equal(out_rgb[..., 0], undistort_image(img8, cam))
    with pytest.raises(ValueError, match="size"):
        undistort_image(np.zeros((100, 160)), cam)


# --- rotations ------------------------------------------------------------------------------------
def test_rotation_angles_round_trip_and_composition():
    rng = np.random.default_rng(11)
    for _ in range(200):
        om, ph, ka = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5), rng.uniform(-np.pi, np.pi)
        R = rotation_from_angles(om, ph, ka)
        assert np.abs(R @ R.T - np.eye(3)).max() < 1e-12 and np.linalg.det(R) == pytest.approx(1.0)
        co, so, cp, sp, ck, sk = np.cos(om), np.sin(om), np.cos(ph), np.sin(ph), np.cos(ka), np.sin(ka)
        Rx = np.array([[1, 0, 0], [0, co, -so], [0, so, co]])
        Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        Rz = np.array([[ck, -sk, 0], [sk, ck, 0], [0, 0, 1]])
        assert np.abs(R - Rx @ Ry @ Rz).max() < 1e-12
        assert np.array(angles_from_rotation(R)) == pytest.approx([om, ph, ka], abs=1e-10)
    cam = Camera.from_angles("a", (W, H), 16.0, (PX, PX), (1.0, 2.0, 3.0), 0.1, -0.2, 0.3)
    assert cam.angles == pytest.approx((0.1, -0.2, 0.3), abs=1e-12)


def test_look_at_centres_target_with_image_up():
    centre, target = np.array([300.0, -1000.0, 200.0]), np.array([10.0, 20.0, 30.0])
    cam = Camera("c", (W, H), 16.0, (PX, PX), centre, look_at_rotation(centre, target))
    assert cam.project(target[None])[0] == pytest.approx([(W - 1) / 2, (H - 1) / 2], abs=1e-9)
    above = cam.project((target + [0.0, 0.0, 50.0])[None])[0]
    assert above[1] < (H - 1) / 2 - 10 and abs(above[0] - (W - 1) / 2) < 0.2 * ((H - 1) / 2 - above[1])
    d = target - centre
    assert cam.viewing_direction == pytest.approx(d / np.linalg.norm(d))


# --- properties and packing -------------------------------------------------------------------------
def test_properties_and_packed_vector():
    cam = strong_camera()
    assert cam.focal_px == pytest.approx((8.0 / PX, 8.0 / (PX * 1.01)))
    u0 = (W - 1) / 2 + 0.05 / PX
    v0 = (H - 1) / 2 + 0.03 / (PX * 1.01)
    assert cam.principal_point_px == pytest.approx((u0, v0))
    p = cam.packed()
    assert p.shape == (K.N_PACKED,) and not p.flags.writeable
    assert p[K.P_C] == 8.0 and p[K.P_K1] == -8e-3 and p[K.P_SH] == 1e-3
    assert np.array_equal(p[K.P_R : K.P_R + 9], cam.rotation.ravel())
    assert K.project_point(p, 10.0, 20.0, 30.0) == pytest.approx(tuple(cam.project([[10.0, 20.0, 30.0]])[0]))
    inside = cam.in_image(np.array([[0.0, 0.0], [W - 1.0, H - 1.0], [-0.1, 5.0], [5.0, np.nan], [3.0, 3.0]]), 0.0)
    assert inside.tolist() == [True, True, False, False, True]
    assert cam.in_image(np.array([[3.0, 3.0]]), margin_px=4.0).tolist() == [False]
    assert cam.name == "strong" and cam.size == (W, H)
    assert cam.distortion == {"k1": -8e-3, "k2": 2e-4, "k3": -1e-6, "p1": 2e-4, "p2": -1e-4, "sc": 1.002, "sh": 1e-3}


def test_replace_keeps_validation_and_bad_shapes():
    cam = strong_camera()
    assert cam.replace(c_mm=9.0).c_mm == 9.0 and cam.c_mm == 8.0
    with pytest.raises(ValueError):
        cam.replace(size=(1, 480))
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        cam.project(np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        cam.rays(np.zeros((4, 3)))


@pytest.mark.parametrize(
    "change",
    [
        {"rotation": np.diag([1.0, 1.0, -1.0])},  # reflection
        {"rotation": np.eye(3) * 1.01},  # not orthonormal
        {"rotation": np.full((3, 3), np.nan)},
        {"size": (0, 480)},
        {"size": (640, 1)},
        {"c_mm": 0.0},
        {"c_mm": -16.0},
        {"pixel_mm": (0.0, 0.0074)},
    ],
)
def test_invalid_parameters_raise(change):
    kw = dict(
        name="bad", size=(W, H), c_mm=16.0, pixel_mm=(PX, PX), projection_centre_mm=np.zeros(3), rotation=np.eye(3)
    )
    kw.update(change)
    with pytest.raises(ValueError, match="bad"):
        Camera(**kw)


def test_invalid_camera_raises_input_error():
    with pytest.raises(InputError):
        Camera("bad", (W, H), 16.0, (PX, PX), np.zeros(3), np.diag([1.0, 1.0, -1.0]))


@pytest.mark.parametrize(
    "change", [{"c_mm": float("nan")}, {"k1": float("nan")}, {"projection_centre_mm": [0, 0, np.inf]}]
)
def test_non_finite_parameters_raise(change):
    kw = dict(
        name="bad", size=(W, H), c_mm=16.0, pixel_mm=(PX, PX), projection_centre_mm=np.zeros(3), rotation=np.eye(3)
    )
    kw.update(change)
    with pytest.raises(ValueError):
        Camera(**kw)
