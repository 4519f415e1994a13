"""Honest failures: bad calibration fields and units are clear errors naming the file and field, an internal bug
shows its traceback with its own exit code, an odd (non-UTF-8) session path works, and a run without a result
the user can trust does not exit 0."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from dapuzzo_nb.camera import CalibrationError, read_calibration, write_calibration
from dapuzzo_nb.camera.opencv import to_opencv
from dapuzzo_nb.cli.main import main
from dapuzzo_nb.synth import rig
from tests.test_cli_measure import session_dir  # noqa: F401  (module fixture: the plane session)

EXIT_RESULT, EXIT_BUG = 3, 70  # dapuzzo_nb.errors.EXIT_RESULT / EXIT_BUG


def _toml(tables: dict) -> str:
    from dapuzzo_nb.camera.calibration_file import _write_table

    lines: list[str] = []
    for name, t in tables.items():
        _write_table(lines, name, t)
    return "\n".join(lines)


def _anipose_tables(cams, scale=1.0, units=None) -> dict:
    """Plain anipose tables (no thesis sub-table), translations multiplied by ``scale``."""
    out = {}
    for i, c in enumerate(cams):
        o = to_opencv(c)
        out[f"cam_{i}"] = {
            "name": c.name,
            "size": list(c.size),
            "matrix": o.K.tolist(),
            "distortions": o.dist.tolist(),
            "rotation": o.rvec.tolist(),
            "translation": (o.t * scale).tolist(),
        }
    if units:
        out["metadata"] = {"units": units}
    return out


def test_pixel_mm_with_one_value_is_a_clear_error(tmp_path, session_dir, capsys):  # noqa: F811
    s = tmp_path / "s"
    shutil.copytree(session_dir, s)
    text = (s / "calibration.toml").read_text()
    data = tomllib.loads(text)
    bad = text.replace(f"pixel_mm = {data['cam_0']['thesis']['pixel_mm']!r}".replace("'", ""), "pixel_mm = [0.0296]")
    assert bad != text
    (s / "calibration.toml").write_text(bad)
    with pytest.raises(CalibrationError, match=r"calibration.toml: \[cam_0.thesis\] pixel_mm: expected 2 numbers"):
        read_calibration(s / "calibration.toml")
    assert main(["info", str(s)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and "pixel_mm" in err


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("size", [640], r"\[cam_1\] size: expected 2 numbers"),
        ("matrix", [[1, 0], [0, 1]], r"\[cam_1\] matrix: expected 3x3 numbers"),
        ("rotation", [0.1, "x", 0.2], r"\[cam_1\] rotation: expected numbers"),
        ("translation", None, r"\[cam_1\] translation: missing"),
    ],
)
def test_every_field_is_checked_and_named(tmp_path, field, value, message):
    cams = rig("validation-triplet", scale=0.5)
    tables = _anipose_tables(cams)
    if value is None:
        del tables["cam_1"][field]
    else:
        tables["cam_1"][field] = value
    p = tmp_path / "calibration.toml"
    p.write_text(_toml(tables))
    with pytest.raises(CalibrationError, match=message):
        read_calibration(p)


def test_translations_in_metres_declared_as_mm_are_refused(tmp_path):
    cams = rig("validation-triplet", scale=0.5)
    p = tmp_path / "calibration.toml"
    p.write_text(_toml(_anipose_tables(cams, scale=1e-3)))  # metres, no unit: read as mm
    with pytest.raises(CalibrationError, match=r"closer than any two real cameras.*units = \"m\""):
        read_calibration(p)
    p.write_text(_toml(_anipose_tables(cams, scale=1e-3, units="m")))  # declared: fine, the same rig
    got = read_calibration(p)
    for a, b in zip(got, cams):
        np.testing.assert_allclose(a.projection_centre_mm, b.projection_centre_mm, atol=1e-6)
    # millimetres declared as metres are not refused (a rig 1000x larger exists), the thesis sub-table as well
    write_calibration(tmp_path / "ok.toml", cams)
    assert len(read_calibration(tmp_path / "ok.toml")) == 3


def test_an_internal_bug_shows_its_traceback_and_exit_code(session_dir, monkeypatch, capsys):  # noqa: F811
    from dapuzzo_nb.acquisition import session as S

    def broken(self):
        raise ValueError("an index went wrong")  # a bug, not a user error

    monkeypatch.setattr(S.Session, "describe", broken)
    assert main(["info", str(session_dir)]) == EXIT_BUG
    err = capsys.readouterr().err
    assert "Traceback" in err and "an index went wrong" in err and "internal error" in err


def test_a_session_path_that_is_not_utf8_works(session_dir, tmp_path):  # noqa: F811
    odd = os.fsdecode(os.fsencode(str(tmp_path)) + b"/sess\xff\xfe")
    shutil.copytree(session_dir, odd)
    out = os.fsdecode(os.fsencode(odd) + b"/measure/cloud.ply")
    r = subprocess.run(
        [sys.executable, "-m", "dapuzzo_nb.cli.main", "measure", odd, "--step", "4", "--quiet", "--out", out],
        capture_output=True,
        timeout=600,
    )
    assert r.returncode == 0, (r.returncode, r.stderr.decode(errors="replace"))
    assert os.path.exists(out) and os.path.exists(out[:-4] + ".vtp")


def test_a_calibrated_run_without_3d_points_is_not_a_success(session_dir, tmp_path, capsys):  # noqa: F811
    out = tmp_path / "c.ply"
    js = tmp_path / "c.json"
    rc = main(["measure", str(session_dir), "--step", "300", "--out", str(out), "--json", str(js), "--quiet"])
    err = capsys.readouterr().err
    assert rc == EXIT_RESULT, err
    assert "no 3-D point" in err and "Traceback" not in err
    assert not out.exists() and not out.with_suffix(".csv").exists()  # no 2-D table dressed as the result
    import json

    assert "no 3-D point" in json.loads(js.read_text())["error"]


def test_camera_model_errors_are_input_errors():
    from dapuzzo_nb.camera.model import epipolar_curve
    from dapuzzo_nb.errors import InputError

    cams = rig("validation-triplet", scale=0.5)
    with pytest.raises(InputError, match="depth_range_mm"):
        epipolar_curve(cams[0], [100.0, 100.0], cams[1], (500.0, 100.0))
