"""OpenPTV interop (.ori + .addpar): exact where the models coincide (< 1e-6 px on 10 000 points against
an independent transcription of liboptv's img_coord / metric_to_pixel), fitted with a reported
residual where they do not (distortion centred on the sensor vs on the principal point)."""

import warnings

import numpy as np
import pytest

from dapuzzo_nb.camera import Camera, look_at_rotation, rotation_from_angles
from dapuzzo_nb.camera.openptv import (
    ConversionWarning,
    OpenPTVCalibration,
    camera_to_openptv,
    openptv_project,
    openptv_to_camera,
    pixels_from_openptv,
    pixels_to_openptv,
    read_openptv,
    read_openptv_files,
    write_openptv,
    write_openptv_files,
)
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.synth.rigs import rig

W, H, PX = 640, 480, 0.0074


def liboptv_pixel(pos, x0, omega, phi, kappa, xh, yh, cc, ap, imx, imy, pix_x, pix_y):
    """Transcription of liboptv: flat_image_coord → flat_to_dist (xh, yh added, distort_brown_affin)
    → metric_to_pixel (x/pix + imx/2, imy/2 − y/pix). One point, plain floats, no multimedia."""
    k1, k2, k3, p1, p2, scx, she = ap
    cp, sp, co, so, ck, sk = np.cos(phi), np.sin(phi), np.cos(omega), np.sin(omega), np.cos(kappa), np.sin(kappa)
    dm = [
        [cp * ck, -cp * sk, sp],
        [co * sk + so * sp * ck, co * ck - so * sp * sk, -so * cp],
        [so * sk - co * sp * ck, so * ck + co * sp * sk, co * cp],
    ]
    d = [pos[i] - x0[i] for i in range(3)]
    deno = dm[0][2] * d[0] + dm[1][2] * d[1] + dm[2][2] * d[2]
    x = -cc * (dm[0][0] * d[0] + dm[1][0] * d[1] + dm[2][0] * d[2]) / deno
    y = -cc * (dm[0][1] * d[0] + dm[1][1] * d[1] + dm[2][1] * d[2]) / deno
    x += xh
    y += yh
    r = np.sqrt(x * x + y * y)
    if r != 0:
        rad = k1 * r * r + k2 * r**4 + k3 * r**6
        xn = x + x * rad + p1 * (r * r + 2 * x * x) + 2 * p2 * x * y
        yn = y + y * rad + p2 * (r * r + 2 * y * y) + 2 * p1 * x * y
        x, y = scx * xn - np.sin(she) * yn, np.cos(she) * yn
    else:
        x, y = 0.0, 0.0
    return x / pix_x + imx / 2.0, imy / 2.0 - y / pix_y


def liboptv_project(calib: OpenPTVCalibration, size, pixel_mm, pts) -> np.ndarray:
    ap = (calib.k1, calib.k2, calib.k3, calib.p1, calib.p2, calib.scx, calib.she)
    return np.array(
        [
            liboptv_pixel(
                p,
                calib.projection_centre_mm,
                calib.omega,
                calib.phi,
                calib.kappa,
                calib.xh_mm,
                calib.yh_mm,
                calib.c_mm,
                ap,
                size[0],
                size[1],
                *pixel_mm,
            )
            for p in pts
        ]
    )


def camera(**kw) -> Camera:
    centre = np.array([-250.0, -950.0, 120.0])
    base = dict(xh_mm=0.0, yh_mm=0.0, k1=-2.5e-3, k2=3e-5, k3=-1e-7, p1=2e-5, p2=-3e-5, sc=1.0008, sh=4e-4)
    base.update(kw)
    return Camera("c1", (W, H), 12.0, (PX, PX * 1.01), centre, look_at_rotation(centre, (0.0, 0.0, 0.0)), **base)


def view_points(cam: Camera, n=10_000, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    uv = np.column_stack([rng.uniform(0, W - 1, n), rng.uniform(0, H - 1, n)])
    return cam.projection_centre_mm + cam.rays(uv) * rng.uniform(500, 1500, n)[:, None]


def test_pixel_convention_half_pixel():
    cam = Camera("c", (W, H), 16.0, (PX, PX), (0.0, 0.0, 1000.0), np.eye(3))
    calib, rep = camera_to_openptv(cam)
    assert rep.exact
    on_axis = np.array([[0.0, 0.0, 0.0]])
    assert openptv_project(calib, cam.size, cam.pixel_mm, on_axis)[0] == pytest.approx([W / 2, H / 2], abs=1e-12)
    assert liboptv_project(calib, cam.size, cam.pixel_mm, on_axis)[0] == pytest.approx([W / 2, H / 2], abs=1e-12)
    assert cam.project(on_axis)[0] == pytest.approx([(W - 1) / 2, (H - 1) / 2], abs=1e-12)
    uv = np.array([[0.0, 0.0], [12.25, 7.5]])
    assert np.array_equal(pixels_to_openptv(uv), uv + 0.5)
    assert np.array_equal(pixels_from_openptv(pixels_to_openptv(uv)), uv)


def test_openptv_project_matches_liboptv_transcription():
    calib, _ = camera_to_openptv(camera(xh_mm=0.05, yh_mm=-0.03))
    pts = view_points(camera(), 500)
    a = openptv_project(calib, (W, H), (PX, PX * 1.01), pts)
    b = liboptv_project(calib, (W, H), (PX, PX * 1.01), pts)
    assert np.abs(a - b).max() < 1e-9


@pytest.mark.parametrize(
    "kw,why",
    [
        ({}, "principal point at the sensor centre: full distortion, exact"),
        (
            {
                "xh_mm": 0.08,
                "yh_mm": -0.05,
                "k1": 0.0,
                "k2": 0.0,
                "k3": 0.0,
                "p1": 0.0,
                "p2": 0.0,
                "sc": 1.002,
                "sh": 2e-3,
            },
            "affinity only",
        ),
    ],
)
def test_exact_cases_both_directions_10000_points(kw, why):
    cam = camera(**kw)
    pts = view_points(cam)
    calib, rep = camera_to_openptv(cam)
    assert rep.exact and rep.max_residual_px < 1e-9, why
    ptv_uv = liboptv_project(calib, cam.size, cam.pixel_mm, pts)
    assert np.abs(pixels_from_openptv(ptv_uv) - cam.project(pts)).max() < 1e-6
    back, rep2 = openptv_to_camera(calib, cam.name, cam.size, cam.pixel_mm)
    assert rep2.exact
    assert np.abs(back.project(pts) - cam.project(pts)).max() < 1e-6
    for k in ("c_mm", "xh_mm", "yh_mm", "k1", "k2", "k3", "p1", "p2", "sc", "sh"):
        assert getattr(back, k) == pytest.approx(getattr(cam, k), rel=1e-12, abs=1e-15), k


def test_fitted_case_reports_residual():
    cam = rig("validation-triplet")[2]  # xh, yh and distortion: the models differ
    assert cam.xh_mm != 0 and cam.k1 != 0
    calib, rep = camera_to_openptv(cam)
    assert not rep.exact and "fitted" in rep.note and rep.n_points == 10_000
    rng = np.random.default_rng(1)
    w, h = cam.size
    uv = np.column_stack([rng.uniform(0, w - 1, 10_000), rng.uniform(0, h - 1, 10_000)])
    pts = cam.projection_centre_mm + cam.rays(uv) * 1000.0
    measured = np.abs(pixels_from_openptv(liboptv_project(calib, cam.size, cam.pixel_mm, pts)) - uv).max()
    # the report is honest (same order as an independent measurement) and the fit is good
    assert 0.5 * rep.max_residual_px < measured < 1.5 * rep.max_residual_px
    assert rep.max_residual_px < 0.02
    assert rep.rms_residual_px < rep.max_residual_px
    # without fitting (parameters copied) the difference would be ~0.1 px: the fit is needed
    copied = OpenPTVCalibration(
        calib.projection_centre_mm,
        calib.omega,
        calib.phi,
        calib.kappa,
        cam.xh_mm,
        cam.yh_mm,
        cam.c_mm,
        calib.glass_vector_mm,
        cam.k1,
        cam.k2,
        cam.k3,
        cam.p1,
        cam.p2,
        cam.sc,
        cam.sh,
    )
    naive = np.abs(pixels_from_openptv(liboptv_project(copied, cam.size, cam.pixel_mm, pts[:2000])) - uv[:2000]).max()
    assert naive > 10 * rep.max_residual_px
    # and back: OpenPTV → ours is fitted too, residual of the same size
    back, rep2 = openptv_to_camera(calib, cam.name, cam.size, cam.pixel_mm)
    assert not rep2.exact and rep2.max_residual_px < 0.02
    ptv_uv = pixels_from_openptv(liboptv_project(calib, cam.size, cam.pixel_mm, pts))
    assert np.abs(back.project(pts) - ptv_uv).max() < 1.5 * rep2.max_residual_px
    assert back.extra["openptv"]["conversion_max_residual_px"] == rep2.max_residual_px


def test_file_round_trip_exact(tmp_path):
    cam = camera()
    rep = write_openptv(cam, tmp_path / "cam1.tif.ori", tmp_path / "cam1.tif.addpar")
    assert rep.exact
    back = read_openptv(tmp_path / "cam1.tif.ori", tmp_path / "cam1.tif.addpar", cam.size, cam.pixel_mm, "c1")
    pts = view_points(cam)
    assert np.abs(back.project(pts) - cam.project(pts)).max() < 1e-6
    assert np.abs(back.rotation - cam.rotation).max() < 1e-14
    assert back.extra["openptv"]["glass_vector_mm"] == [0.0, 0.0, 1.0]
    ori = (tmp_path / "cam1.tif.ori").read_text().split()
    assert len(ori) == 21 and float(ori[15]) == 0.0 and float(ori[17]) == 12.0
    assert [float(x) for x in (tmp_path / "cam1.tif.addpar").read_text().split()] == [
        -2.5e-3,
        3e-5,
        -1e-7,
        2e-5,
        -3e-5,
        1.0008,
        4e-4,
    ]


def test_file_round_trip_fitted_warns(tmp_path):
    cam = rig("validation-triplet")[0]
    with pytest.warns(ConversionWarning, match=r"max residual \d\.\d\de-0\d px"):
        rep = write_openptv(cam, tmp_path / "a.ori", tmp_path / "a.addpar")
    with pytest.warns(ConversionWarning):
        back = read_openptv(tmp_path / "a.ori", tmp_path / "a.addpar", cam.size, cam.pixel_mm, cam.name)
    pts = view_points(cam.replace(size=cam.size), 3000)
    assert np.abs(back.project(pts) - cam.project(pts)).max() < 2 * rep.max_residual_px + 1e-9


def test_reads_liboptv_written_layout(tmp_path):
    """A file printed with liboptv write_ori's formats (%11.8f, %10.7f, %8.4f, %20.15f)."""
    X0, (om, ph, ka) = (-250.0, -30.0, 700.0), (0.01, -0.35, 0.02)
    dm = rotation_from_angles(om, ph, ka)
    xh, yh, cc = 0.0, 0.0, 16.0
    text = "{:11.8f} {:11.8f} {:11.8f}\n    {:10.8f}  {:10.8f}  {:10.8f}\n\n".format(*X0, om, ph, ka)
    text += "".join("    {:10.7f} {:10.7f} {:10.7f}\n".format(*tuple(row)) for row in dm)
    text += f"\n    {xh:8.4f} {yh:8.4f}\n    {cc:8.4f}\n"
    text += f"\n    {0.0:20.15f} {0.0:20.15f}  {1.0:20.15f}\n"
    (tmp_path / "cam1.ori").write_text(text)
    ap = (-1e-3, 2e-6, 0.0, 1e-5, -1e-5, 1.0001, 1e-4)
    (tmp_path / "cam1.addpar").write_text("{:.8f} {:.8f} {:.8f} {:.8f} {:.8f} {:.8f} {:.8f}".format(*ap))
    cam = read_openptv(tmp_path / "cam1.ori", tmp_path / "cam1.addpar", (W, H), PX, "cam1")
    assert cam.pixel_mm == (PX, PX) and cam.size == (W, H)
    calib = read_openptv_files(tmp_path / "cam1.ori", tmp_path / "cam1.addpar")
    pts = view_points(cam, 3000)
    ref = liboptv_project(calib, (W, H), (PX, PX), pts)
    assert np.abs(pixels_from_openptv(ref) - cam.project(pts)).max() < 1e-6
    # the file carries 8 decimals: "%.8f" of 2e-6 is 0.00000200, read back exactly
    assert cam.k2 == 2e-6 and cam.sh == 1e-4
    # without an .addpar file liboptv assumes no distortion
    plain = read_openptv_files(tmp_path / "cam1.ori", None)
    assert plain.brown == (0.0,) * 5 and plain.scx == 1.0


def test_bad_files_name_the_file(tmp_path):
    cam = camera()
    write_openptv(cam, tmp_path / "ok.ori", tmp_path / "ok.addpar")
    good = (tmp_path / "ok.ori").read_text()
    cases = {
        "short.ori": " ".join(good.split()[:18]),
        "text.ori": good.replace(good.split()[4], "abc", 1),
        "cneg.ori": " ".join(good.split()[:17] + ["-12.0"] + good.split()[18:]),
    }
    for fname, text in cases.items():
        (tmp_path / fname).write_text(text)
        with pytest.raises(InputError, match=fname):
            read_openptv(tmp_path / fname, tmp_path / "ok.addpar", cam.size, cam.pixel_mm, "c")
    (tmp_path / "rot.ori").write_text(good.replace(good.split()[6], repr(float(good.split()[6]) + 0.01), 1))
    with pytest.warns(
        ConversionWarning, match=r"rot.ori: the rotation matrix disagrees with ω φ κ by 0.01; the angles are used"
    ):
        rot = read_openptv(tmp_path / "rot.ori", tmp_path / "ok.addpar", cam.size, cam.pixel_mm, "c")
    assert np.abs(rot.rotation - cam.rotation).max() < 1e-14
    (tmp_path / "six.addpar").write_text("0 0 0 0 0 1")
    with pytest.raises(InputError, match="six.addpar"):
        read_openptv(tmp_path / "ok.ori", tmp_path / "six.addpar", cam.size, cam.pixel_mm, "c")
    with pytest.raises(InputError, match="missing.addpar"):
        read_openptv(tmp_path / "ok.ori", tmp_path / "missing.addpar", cam.size, cam.pixel_mm, "c")
    with pytest.raises(InputError, match="nothere.ori"):
        read_openptv(tmp_path / "nothere.ori", None, cam.size, cam.pixel_mm, "c")
    for size, px in (((640,), PX), ((640.5, 480), PX), ((640, 480), 0.0), ((640, 480), (PX, np.nan))):
        with pytest.raises(InputError, match="'c'"):
            read_openptv(tmp_path / "ok.ori", tmp_path / "ok.addpar", size, px, "c")


def test_glass_vector_kept_through_camera(tmp_path):
    calib = OpenPTVCalibration(np.array([0.0, 0.0, 800.0]), 0.0, 0.0, 0.0, 0.0, 0.0, 16.0, (0.0, 0.0, 55.5))
    write_openptv_files(calib, tmp_path / "g.ori", tmp_path / "g.addpar")
    cam = read_openptv(tmp_path / "g.ori", tmp_path / "g.addpar", (W, H), PX, "g")
    write_openptv(cam, tmp_path / "h.ori", tmp_path / "h.addpar")
    assert read_openptv_files(tmp_path / "h.ori", tmp_path / "h.addpar").glass_vector_mm == (0.0, 0.0, 55.5)


def test_no_warning_when_exact(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        write_openptv(camera(), tmp_path / "e.ori", tmp_path / "e.addpar")
        read_openptv(tmp_path / "e.ori", tmp_path / "e.addpar", (W, H), (PX, PX * 1.01), "e")


def test_values_of_liboptv_unit_tests():
    """Expected values published in liboptv's own tests (check_trafo.c, check_imgcoord.c)."""
    # metric_to_pixel: 1024 x 1008, 10 um pixels: metric (0, 0) -> (512, 504), (1, 0) -> (612, 504), (0, -1) -> (512,
    # 604)
    cam = Camera("t", (1024, 1008), 10.0, (0.010, 0.010), (0.0, 0.0, 1000.0), np.eye(3))
    calib, rep = camera_to_openptv(cam)
    pts = np.array(
        [[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [0.0, -100.0, 0.0]]
    )  # metric (0,0), (1,0), (0,-1) at c/Z = 1/100
    expected_ptv = np.array([[512.0, 504.0], [612.0, 504.0], [512.0, 604.0]])
    assert openptv_project(calib, cam.size, cam.pixel_mm, pts) == pytest.approx(expected_ptv, abs=1e-9)
    assert cam.project(pts) == pytest.approx(expected_ptv - 0.5, abs=1e-9)
    # flat_image_coord: camera at (0, 0, 40), c = 10, point (10, 5, -20) -> metric (10/6, 5/6)
    px = 0.001
    sensor = (2001, 2001)  # odd size: metric (0, 0) is our pixel (1000, 1000)
    centred = OpenPTVCalibration(np.array([0.0, 0.0, 40.0]), 0.0, 0.0, 0.0, 0.0, 0.0, 10.0, (0.0, 0.0, 20.0))
    c1, _ = openptv_to_camera(centred, "a", sensor, px)
    uv = c1.project([[10.0, 5.0, -20.0]])[0]
    assert (uv - 1000.0) * [px, -px] == pytest.approx([10 / 6, 5 / 6], abs=1e-12)
    # camera at (-20, 0, 40) with phi = -atan(0.5) looks at (10, 0, -20): the image centre
    tilted = OpenPTVCalibration(np.array([-20.0, 0.0, 40.0]), 0.0, -np.arctan(0.5), 0.0, 0.0, 0.0, 10.0)
    c2, _ = openptv_to_camera(tilted, "b", sensor, px)
    assert c2.project([[10.0, 0.0, -20.0]])[0] == pytest.approx([1000.0, 1000.0], abs=1e-9)
    # img_coord with barrel distortion k1 = -0.01: x = 10/6 (1 - 0.01 r^2), x = 2 y
    barrel = OpenPTVCalibration(np.array([0.0, 0.0, 40.0]), 0.0, 0.0, 0.0, 0.0, 0.0, 10.0, k1=-0.01)
    c3, rep3 = openptv_to_camera(barrel, "c", sensor, px)
    assert rep3.exact
    x, y = (c3.project([[10.0, 5.0, -20.0]])[0] - 1000.0) * [px, -px]
    r2 = (10 / 6) ** 2 + (5 / 6) ** 2
    assert x == pytest.approx(10 / 6 * (1 - 0.01 * r2), abs=1e-12) and x == pytest.approx(2 * y, abs=1e-12)
    # distort_brown_affin(1, 1) with scx = 1, she = 1 -> (0.158529, 0.540302)
    sheared = OpenPTVCalibration(np.array([0.0, 0.0, 10.0]), 0.0, 0.0, 0.0, 0.0, 0.0, 10.0, scx=1.0, she=1.0)
    c4, _ = openptv_to_camera(sheared, "d", sensor, px)
    x, y = (c4.project([[1.0, 1.0, 0.0]])[0] - 1000.0) * [px, -px]
    assert (x, y) == pytest.approx((0.158529, 0.540302), abs=1e-6)


def test_large_principal_point_offset_needs_the_kappa_turn():
    """OpenPTV setups often have xh, yh of millimetres (distortion about the sensor centre): the
    shifted radial term has a linear part that only a turn about the optical axis absorbs."""
    calib = OpenPTVCalibration(np.array([105.0, 102.0, 403.0]), -0.238, 0.244, 0.055, -2.4742, 3.2567, 100.0, k1=6.4e-5)
    size, px = (1280, 1024), 0.012
    cam, rep = openptv_to_camera(calib, "c", size, px)
    assert not rep.exact and rep.max_residual_px < 0.01
    assert abs(cam.angles[2] - calib.kappa) > 1e-4  # κ really is turned (≈ 1e-3 rad)
    rng = np.random.default_rng(5)
    uv = np.column_stack([rng.uniform(0, 1279, 10_000), rng.uniform(0, 1023, 10_000)])
    pts = cam.projection_centre_mm + cam.rays(uv) * 400.0
    ptv = pixels_from_openptv(liboptv_project(calib, size, (px, px), pts))
    measured = np.abs(ptv - uv).max()
    assert measured < 1.5 * rep.max_residual_px
    # same parameters fitted without the turn: > 0.5 px (the reason the turn is fitted)
    from dapuzzo_nb.camera import openptv as optv

    q_src = np.array([calib.c_mm, calib.xh_mm, calib.yh_mm, *calib.brown, calib.scx, calib.she, 0.0])
    tx, ty = optv._fit_tangents(size, (px, px), *q_src[:3])
    from scipy.optimize import least_squares

    def no_turn(q10):
        return optv._residual_px(optv._openptv_metric, q_src, optv._ours_metric, np.r_[q10, 0.0], tx, ty, (px, px))

    q0 = q_src[:10].copy()
    q0[6] += calib.k1 * calib.xh_mm
    q0[7] += calib.k1 * calib.yh_mm
    res = least_squares(no_turn, q0, method="lm", x_scale="jac")
    assert np.abs(res.fun).max() > 0.5
