"""Target rendering and measurement, session calibration from rendered images, the CLI and bad input."""

import cv2
import numpy as np
import pandas as pd
import pytest

from dapuzzo_nb.calibration import (
    calibrate_session,
    detect_bright_blobs,
    detect_markers,
    measure,
    measure_circle,
    parse_target,
    read_reference_field,
)
from dapuzzo_nb.calibration.measure import measure_circles
from dapuzzo_nb.camera import read_calibration
from dapuzzo_nb.cli.main import main
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.synth import targets as T
from dapuzzo_nb.synth.rigs import rig


@pytest.fixture(scope="module")
def triplet():
    return rig("validation-triplet")


@pytest.fixture(scope="module")
def field_session(tmp_path_factory, triplet):
    return T.write_field_session(tmp_path_factory.mktemp("field"), triplet, noise_sigma=2.0, seed=1, supersample=3)


def test_circle_centres_measured_to_hundredths_of_a_pixel(triplet):
    f = T.reference_field()
    cam = triplet[0]
    img = T.render_panels(cam, f.panels, noise_sigma=2.0, rng=3, supersample=3)
    circ = np.array([k == "circle" for k in f.kind])
    truth = cam.project(f.xyz_mm[circ])
    rng = np.random.default_rng(0)
    uv, st = measure_circles(img, truth + rng.normal(0, 1.0, truth.shape))  # prediction 1 px off
    ok = st == 0
    assert ok.sum() > 60
    err = np.hypot(*(uv[ok] - truth[ok]).T)
    assert np.median(err) < 0.03 and np.percentile(err, 95) < 0.06
    # a prediction on the black pad next to nothing bright: no target there
    _, status = measure_circle(np.zeros((50, 50)), (25, 25))
    assert status == 2


def test_bar_targets_detected_with_subpixel_centres(triplet):
    ends = T.bar_sequence(triplet, 2, 150.0, seed=1)
    cam = triplet[1]
    img = T.render_spheres(cam, ends[0], 4.0, noise_sigma=2.0, rng=1)
    uv, area = detect_bright_blobs(img)
    assert len(uv) == 2 and (area > 20).all()
    truth = cam.project(ends[0])
    d = np.hypot(*(uv[:, None, :] - truth[None]).transpose(2, 0, 1)).min(axis=1)
    assert d.max() < 0.05


def test_duplicate_codes_in_one_image_are_ignored_and_reported():
    d = T.aruco_dictionary("DICT_4X4_250")
    img = np.full((200, 400), 255, np.uint8)
    for x0, mid in ((20, 7), (150, 7), (280, 9)):
        img[50:150, x0 : x0 + 100] = cv2.aruco.generateImageMarker(d, mid, 100, borderBits=1)
    ids, corners, dup = detect_markers(img, "DICT_4X4_250", return_duplicates=True)
    assert ids.tolist() == [9] and dup.tolist() == [7]
    assert np.allclose(corners[0][0], (280, 50), atol=1.0)


def test_field_session_calibrates_from_rendered_images(field_session, triplet):
    res = calibrate_session(field_session.folder, "field:reference_field.csv", pixel_um=7.4)
    assert [c.name for c in res.cameras] == ["centre", "left", "right"]  # folder names, sorted
    assert "eccentricity" in res.summary() and "circular targets" in res.summary()
    # the measurement precision of the rendered circles, from the truth (eccentricity removed exactly)
    f = field_session.truth["field"]
    circ = np.flatnonzero([k == "circle" for k in f.kind])
    normals = measure.plane_normals(f.xyz_mm)
    errs = []
    for cam in triplet:
        img = cv2.imread(str(field_session.folder / "images" / cam.name / "000000.png"), cv2.IMREAD_GRAYSCALE)
        truth = cam.project(f.xyz_mm[circ])
        uv, st = measure_circles(img, truth)
        for k in np.flatnonzero(st == 0):
            e = measure.eccentricity_px(cam, f.xyz_mm[circ[k]], normals[circ[k]], f.circle_radius_mm)
            errs.append(uv[k] - e - truth[k])
    sigma_meas = float(np.sqrt(np.mean(np.square(errs))))
    assert 0.002 < sigma_meas < 0.02
    assert 0.85 < res.sigma0_px / sigma_meas < 1.15
    # interior orientation within 3 σ of the truth, c to < 0.1 %
    df = res.with_truth(triplet)
    io = df[df.parameter.isin(["c", "xh", "yh", "k1", "k2", "p1", "p2", "sc", "sh"])]
    assert (io.error_sigma.abs() < 3.0).all(), io
    c = df[df.parameter == "c"]
    assert (np.abs(c.value - c.truth) / c.truth < 1e-3).all()
    # the distortion at the image corners agrees with the truth to < 0.05 px
    for cam in res.cameras:
        t = next(x for x in triplet if x.name == cam.name)
        corner = np.array([[5.0, 5.0], [634.0, 474.0], [5.0, 474.0], [634.0, 5.0]])
        assert np.abs((cam.undistort_points(corner) - corner) - (t.undistort_points(corner) - corner)).max() < 0.05


def test_cli_calibrate_writes_toml_report_and_exports(field_session, tmp_path, capsys):
    out = tmp_path / "cal.toml"
    rep = tmp_path / "report.html"
    rc = main(
        [
            "calibrate",
            str(field_session.folder),
            "--target",
            "field:reference_field.csv",
            "--out",
            str(out),
            "--report",
            str(rep),
            "--opencv",
            str(tmp_path / "ocv"),
            "--openptv",
            str(tmp_path / "ptv"),
        ]
    )
    assert rc == 0
    cams = read_calibration(out)
    assert [c.name for c in cams] == ["centre", "left", "right"]
    truth = {c.name: c for c in read_calibration(field_session.folder / "truth" / "calibration_truth.toml")}
    for c in cams:
        assert abs(c.c_mm - truth[c.name].c_mm) < 0.05
        assert np.linalg.norm(c.projection_centre_mm - truth[c.name].projection_centre_mm) < 5.0
        assert "sigma_c" in c.extra
    text = rep.read_text()
    assert "Parameters" in text and "sigma" in text and "data:image/png;base64" in text
    assert (tmp_path / "ocv" / "left.yml").is_file() and (tmp_path / "ocv" / "cameras_opencv.npz").is_file()
    fs = cv2.FileStorage(str(tmp_path / "ocv" / "left.yml"), cv2.FILE_STORAGE_READ)
    K = fs.getNode("K").mat()
    assert K[0, 0] == pytest.approx(truth["left"].c_mm / 0.0074, rel=3e-3)
    assert "sigma0" in capsys.readouterr().out


def test_cli_with_initial_calibration_and_fixed_interior(field_session, tmp_path):
    out = tmp_path / "cal.toml"
    truth = field_session.folder / "truth" / "calibration_truth.toml"
    rc = main(
        [
            "calibrate",
            str(field_session.folder),
            "--target",
            "field:reference_field.csv",
            "--initial",
            str(truth),
            "--free",
            "none",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    cams = {c.name: c for c in read_calibration(out)}
    for t in read_calibration(truth):
        assert cams[t.name].c_mm == pytest.approx(t.c_mm, abs=1e-12)  # interior held
        assert np.linalg.norm(cams[t.name].projection_centre_mm - t.projection_centre_mm) < 1.0


def test_cli_wrong_board_spec_is_one_line(field_session, capsys):
    rc = main(["calibrate", str(field_session.folder), "--target", "charuco:7x5,30,40,DICT_4X4_250"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0 and "marker < square" in err
    rc = main(["calibrate", str(field_session.folder), "--target", "charuco:7x5,30,22,DICT_4X4_250"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "no ChArUco corners" in err and err.count("\n") == 0
    rc = main(["calibrate", str(field_session.folder), "--target", "bar:150"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--focal-mm" in err


def test_charuco_session_from_rendered_images(tmp_path, triplet):
    cams = rig("validation-triplet", scale=0.75)
    s = T.write_charuco_session(
        tmp_path / "ch", cams, n_frames=6, noise_sigma=2.0, seed=2, supersample=2, tilt_deg=35.0
    )
    res = calibrate_session(
        s.folder,
        "charuco:7x5,30,22,DICT_4X4_250",
        pixel_um=cams[0].pixel_mm[0] * 1000,
        free=("c", "xh", "yh", "k1", "p1", "p2"),
    )
    assert len(res.cameras) == 3
    assert 0.02 < res.sigma0_px < 0.3
    df = res.with_truth(cams)
    c = df[df.parameter == "c"]
    # six frames of a small board: c is determined to ~0.4 %, and the truth lies within 3 σ
    assert (c.sigma / c.value < 6e-3).all()
    assert (np.abs(c.value - c.truth) < 3 * c.sigma).all()


def test_bar_session_from_rendered_images_recovers_scale(tmp_path, triplet):
    s = T.write_bar_session(
        tmp_path / "bar", triplet, n_frames=30, length_mm=150.0, noise_sigma=2.0, seed=4, supersample=2
    )
    # one frame where the bar leaves camera 'left': skipped with a reason, the rest calibrated
    img = cv2.imread(str(s.folder / "images" / "left" / "000003.png"), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(s.folder / "images" / "left" / "000003.png"), np.full_like(img, 25))
    res = calibrate_session(s.folder, "bar:150", focal_mm=16.0, pixel_um=7.4)
    assert any(r.camera == "left" and r.frame == 3 and "0 bright targets" in r.reason for r in res.skipped.itertuples())
    est = {c.name: c.projection_centre_mm for c in res.cameras}
    tru = {c.name: c.projection_centre_mm for c in triplet}
    scale = np.linalg.norm(est["left"] - est["right"]) / np.linalg.norm(tru["left"] - tru["right"])
    assert abs(scale - 1) < 5e-4
    assert res.sigma0_px < 0.1


# --- bad input ------------------------------------------------------------------------------------


def test_reference_field_file_errors_name_the_file(tmp_path):
    p = tmp_path / "f.csv"
    pd.DataFrame({"id": [1, 1, 2, 3, 4, 5, 6], "X": range(7), "Y": range(7), "Z": range(7)}).to_csv(p, index=False)
    with pytest.raises(InputError, match=r"f\.csv.*duplicate point ids \[1\]"):
        read_reference_field(p)
    pd.DataFrame({"id": range(7), "X": range(7), "Y": range(7)}).to_csv(p, index=False)
    with pytest.raises(InputError, match="missing column 'z'"):
        read_reference_field(p)
    p.write_text("id,X,Y,Z\n1,2,3,abc\n2,0,0,0\n3,0,0,0\n4,0,0,0\n5,0,0,0\n6,0,0,0\n")
    with pytest.raises(InputError, match="row 2"):
        read_reference_field(p)
    with pytest.raises(InputError, match="not found"):
        read_reference_field(tmp_path / "missing.csv")


@pytest.mark.parametrize(
    "spec, msg",
    [
        ("charuco:7x5,30,22,DICT_9X9_1", "unknown ArUco dictionary"),
        ("charuco:1x5,30,22,DICT_4X4_250", "cols, rows >= 2"),
        ("charuco:20x20,30,22,DICT_4X4_50", "needs 200 markers"),
        ("charuco:7-5", "expected charuco:COLSxROWS"),
        ("bar:-3", "positive"),
        ("grid:3", "field, charuco, chessboard or bar"),
    ],
)
def test_target_spec_errors(spec, msg):
    with pytest.raises(InputError, match=msg):
        parse_target(spec)


def test_parse_good_specs():
    t = parse_target("charuco:7x5,30,22,4X4_250")
    assert t.charuco == (7, 5, 30.0, 22.0, "DICT_4X4_250")
    assert not t.charuco_legacy
    assert parse_target("charuco:6x6,30,22,DICT_4X4_250,legacy").charuco_legacy
    assert parse_target("bar:200").bar_length_mm == 200.0


def test_moved_field_rendered_check_points_within_1_50000(tmp_path, triplet):
    field = T.reference_field()
    s = T.write_field_session(
        tmp_path / "moved",
        triplet,
        field,
        noise_sigma=2.0,
        seed=2,
        supersample=3,
        poses=T.field_poses(field, 4, seed=3),
    )
    circles = field.ids[np.array([k == "circle" for k in field.kind])]
    res = calibrate_session(s.folder, "field:reference_field.csv", pixel_um=7.4, check_ids=circles[::8])
    assert len(res.check_points) == len(circles[::8])
    assert res.check_points.error_mm.max() <= field.size_mm / 50_000
    df = res.with_truth(triplet)
    io = df[df.parameter.isin(["c", "xh", "yh", "k1", "k2", "p1", "p2", "sc", "sh"])]
    assert (io.error_sigma.abs() < 3.0).all(), io
    assert res.sigma0_px < 0.01


def test_cli_calibrate_refuses_one_file_for_two_outputs_and_a_held_lock(field_session, tmp_path, capsys):
    import subprocess
    import sys

    out = tmp_path / "cal.toml"
    args = ["calibrate", str(field_session.folder), "--target", "field:reference_field.csv", "--out", str(out)]
    assert main([*args, "--report", str(out)]) == 2
    assert "same file" in capsys.readouterr().err and not out.exists()
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / "cal.toml.lock").write_text(str(other.pid))
        assert main(args) == 2
        assert f"process {other.pid}" in capsys.readouterr().err and not out.exists()
    finally:
        other.kill()
        other.wait()
    assert main(args) == 0 and out.exists() and not list(tmp_path.glob("*.lock"))
