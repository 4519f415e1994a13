"""calibration.toml (anipose / Pose2Sim layout + thesis sub-table): round trips, plain-tomllib
readability, files written like anipose's, and clear errors naming the file."""

import tomllib

import cv2
import numpy as np
import pytest

import dapuzzo_nb.camera as camera_pkg
from dapuzzo_nb.camera import CalibrationError, Camera, look_at_rotation, read_calibration, write_calibration
from dapuzzo_nb.errors import InputError

W, H, PX = 640, 480, 0.0074
ANIPOSE_KEYS = {"name", "size", "matrix", "distortions", "rotation", "translation", "fisheye"}


def cams(sh=1e-3) -> list[Camera]:
    out = []
    for i, x in enumerate((-400.0, 0.0, 400.0)):
        centre = np.array([x, -1000.0, 60.0 * i])
        out.append(
            Camera(
                ["left", "centre", "right"][i],
                (W, H),
                16.0 + 0.01 * i,
                (PX, PX * 1.001),
                centre,
                look_at_rotation(centre, (0.0, 0.0, 0.0)),
                xh_mm=0.01 * (i + 1),
                yh_mm=-0.02,
                k1=-1.2e-3 * (i + 1),
                k2=3e-6,
                k3=1e-9,
                p1=1.5e-5,
                p2=-2e-5,
                sc=1.0002,
                sh=sh,
                extra={"serial": 1000 + i, "lens": "16 mm"},
            )
        )
    return out


def view_points(cam, n=10_000, seed=0):
    rng = np.random.default_rng(seed)
    uv = np.column_stack([rng.uniform(0, W - 1, n), rng.uniform(0, H - 1, n)])
    return cam.projection_centre_mm + cam.rays(uv) * rng.uniform(600, 1500, n)[:, None]


def test_public_entry_points_exist():
    for name in ("read_calibration", "write_calibration", "Camera", "CalibrationError"):
        assert hasattr(camera_pkg, name)


def test_round_trip_exact(tmp_path):
    original = cams()
    path = write_calibration(tmp_path / "calibration.toml", original, metadata={"session": "s1"})
    back = read_calibration(path)
    assert [c.name for c in back] == ["left", "centre", "right"]
    for a, b in zip(original, back):
        assert b.size == a.size and b.pixel_mm == a.pixel_mm
        for k in ("c_mm", "xh_mm", "yh_mm", "k1", "k2", "k3", "p1", "p2", "sc", "sh"):
            assert getattr(b, k) == getattr(a, k), k  # repr floats: bit-exact
        assert np.array_equal(b.rotation, a.rotation)
        assert np.array_equal(b.projection_centre_mm, a.projection_centre_mm)
        assert b.extra == a.extra
        pts = view_points(a, 500)
        assert np.abs(b.project(pts) - a.project(pts)).max() == 0.0


def test_plain_tomllib_sees_anipose_keys(tmp_path):
    original = cams(sh=0.0)
    path = write_calibration(tmp_path / "calibration.toml", original)
    data = tomllib.loads(path.read_text())
    assert set(data) == {"cam_0", "cam_1", "cam_2", "metadata"}
    for i, cam in enumerate(original):
        t = data[f"cam_{i}"]
        assert ANIPOSE_KEYS <= set(t)
        assert t["name"] == cam.name and t["size"] == [W, H] and t["fisheye"] is False
        Kmat, dist = np.array(t["matrix"]), np.array(t["distortions"])
        rvec, tvec = np.array(t["rotation"]), np.array(t["translation"])
        assert Kmat.shape == (3, 3) and dist.shape == (5,) and rvec.shape == (3,) and tvec.shape == (3,)
        # what anipose would do with these keys: cv2.projectPoints, world → camera
        pts = view_points(cam)
        proj, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), rvec, tvec, Kmat, dist)
        assert np.abs(proj.reshape(-1, 2) - cam.project(pts)).max() < 1e-6
    assert data["metadata"]["units"] == "mm"


def _anipose_text(cam_params) -> str:
    lines = []
    for i, (name, Kmat, dist, rvec, tvec) in enumerate(cam_params):
        lines += [
            f"[cam_{i}]",
            f'name = "{name}"',
            f"size = [ {W}, {H},]",
            "matrix = [ " + ", ".join("[ " + ", ".join(repr(float(x)) for x in row) + ",]" for row in Kmat) + ",]",
            "distortions = [ " + ", ".join(repr(float(x)) for x in dist) + ",]",
            "rotation = [ " + ", ".join(repr(float(x)) for x in rvec) + ",]",
            "translation = [ " + ", ".join(repr(float(x)) for x in tvec) + ",]",
            "",
        ]
    lines += ["[metadata]", "adjusted = false", "error = 0.0", ""]
    return "\n".join(lines)


def test_reads_file_written_like_anipose(tmp_path):
    """anipose writes no thesis sub-table, no fisheye key in old versions, trailing commas (toml package)."""
    rng = np.random.default_rng(8)
    params = []
    for i in range(2):
        Kmat = np.array([[1500.0 + 10 * i, 0.0, 320.2], [0.0, 1498.0, 241.7], [0.0, 0.0, 1.0]])
        dist = np.array([-0.21, 0.08, 1e-3, -5e-4, 0.01])
        rvec = rng.normal(0, 0.3, 3)
        tvec = np.array([rng.normal(0, 100), rng.normal(0, 100), 1000.0])
        params.append((f"cam{i}", Kmat, dist, rvec, tvec))
    path = tmp_path / "calibration.toml"
    path.write_text(_anipose_text(params))
    got = read_calibration(path)
    assert [c.name for c in got] == ["cam0", "cam1"] and all(c.size == (W, H) for c in got)
    for cam, (_, Kmat, dist, rvec, tvec) in zip(got, params):
        xn = np.column_stack([rng.uniform(-0.18, 0.18, 10_000), rng.uniform(-0.14, 0.14, 10_000)])
        z = rng.uniform(500, 2000, 10_000)
        Rm = cv2.Rodrigues(rvec)[0]
        pts = (Rm.T @ (np.column_stack([xn * z[:, None], z]) - tvec).T).T
        proj, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), rvec, tvec, Kmat, dist)
        assert np.abs(proj.reshape(-1, 2) - cam.project(pts)).max() < 1e-6


def test_opencv_keys_alone_reproduce_camera_without_shear(tmp_path):
    """Strip the thesis sub-table: the anipose keys alone give the same projections (sh = 0)."""
    original = cams(sh=0.0)
    path = write_calibration(tmp_path / "calibration.toml", original)
    text = "\n".join(ln for ln in _strip_tables(path.read_text(), (".thesis", ".extra")).splitlines())
    stripped = tmp_path / "stripped.toml"
    stripped.write_text(text)
    got = read_calibration(stripped)
    for a, b in zip(original, got):
        pts = view_points(a, 3000)
        assert np.abs(b.project(pts) - a.project(pts)).max() < 1e-6


def _strip_tables(text: str, suffixes) -> str:
    out, skip = [], False
    for ln in text.splitlines():
        if ln.startswith("["):
            skip = any(ln.rstrip("]").endswith(s) for s in suffixes)
        if not skip:
            out.append(ln)
    return "\n".join(out)


def test_corrupt_and_missing_files_name_the_file(tmp_path):
    bad = tmp_path / "corrupt.toml"
    bad.write_text("[cam_0]\nname = 'x'\nsize = [640, 480\n")
    with pytest.raises(CalibrationError, match="corrupt.toml"):
        read_calibration(bad)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(CalibrationError, match="binary.toml"):
        read_calibration(binary)
    with pytest.raises(CalibrationError, match="nothere.toml"):
        read_calibration(tmp_path / "nothere.toml")
    empty = tmp_path / "empty.toml"
    empty.write_text("[metadata]\nadjusted = false\n")
    with pytest.raises(CalibrationError, match="empty.toml.*no camera"):
        read_calibration(empty)


def test_invalid_tables_name_file_and_table(tmp_path):
    good = _anipose_text(
        [
            (
                "a",
                np.diag([1500.0, 1500.0, 1.0]) + [[0, 0, 320], [0, 0, 240], [0, 0, 0]],
                np.zeros(5),
                np.zeros(3),
                [0, 0, 1000.0],
            )
        ]
    )
    cases = {
        "nokey.toml": good.replace("translation", "translatio"),
        "fisheye.toml": good.replace("[cam_0]\n", "[cam_0]\nfisheye = true\n"),
        "size.toml": good.replace(f"size = [ {W}, {H},]", "size = [ 1, 480,]"),
        "dup.toml": good + good.replace("[cam_0]", "[cam_1]").split("[metadata]")[0],
    }
    for fname, text in cases.items():
        p = tmp_path / fname
        p.write_text(text)
        with pytest.raises(CalibrationError, match=fname):
            read_calibration(p)


def test_duplicate_names_and_non_finite_values_refused_on_write(tmp_path):
    a = cams()[0]
    with pytest.raises(CalibrationError, match="duplicate"):
        write_calibration(tmp_path / "c.toml", [a, a])
    with pytest.raises(CalibrationError, match="non-finite"):
        write_calibration(tmp_path / "c.toml", [a.replace(extra={"x": float("nan")})])


def test_calibration_error_is_input_error():
    assert issubclass(CalibrationError, InputError)


def test_extra_keys_needing_quotes_round_trip(tmp_path):
    cam = cams()[0].replace(extra={"serial number": "A-1", "lens.model": "H1616"})
    path = write_calibration(tmp_path / "calibration.toml", [cam])
    assert read_calibration(path)[0].extra == {"serial number": "A-1", "lens.model": "H1616"}


def test_shear_written_with_a_warning_and_read_exactly(tmp_path):
    from dapuzzo_nb.camera import ConversionWarning

    cam = cams()[0].replace(sh=1e-3)
    with pytest.warns(ConversionWarning, match="skew"):
        path = write_calibration(tmp_path / "calibration.toml", [cam])
    assert read_calibration(path)[0].sh == cam.sh


def test_metadata_units_in_metres_scale_the_translation(tmp_path):
    import tomllib

    cam = cams()[0].replace(sh=0.0)
    path = write_calibration(tmp_path / "a.toml", [cam])
    data = tomllib.loads(path.read_text())
    t = data["cam_0"]
    lines = [
        "[cam_0]",
        f'name = "{t["name"]}"',
        f"size = {t['size']}",
        f"matrix = {t['matrix']}",
        f"distortions = {t['distortions']}",
        f"rotation = {t['rotation']}",
        f"translation = {[v / 1000.0 for v in t['translation']]}",
        "fisheye = false",
        "[metadata]",
        'units = "m"',
    ]
    p2 = tmp_path / "metres.toml"
    p2.write_text("\n".join(lines))
    back = read_calibration(p2)[0]
    np.testing.assert_allclose(back.projection_centre_mm, cam.projection_centre_mm, atol=1e-9)
    p2.write_text(p2.read_text().replace('units = "m"', 'units = "furlong"'))
    with pytest.raises(CalibrationError, match="furlong"):
        read_calibration(p2)
