"""Session writer and `dapuzzo synth dummy-head`: a readable session with exact truth."""

import json

import cv2
import numpy as np
import pytest

from dapuzzo_nb.camera import read_calibration
from dapuzzo_nb.cli.main import main
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.synth import (
    DummyHead,
    RenderSettings,
    read_cmm_reference,
    read_truth,
    rig,
    write_dummy_head_session,
)

FAST = RenderSettings(supersampling=1)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "s"
    return write_dummy_head_session(out, rig="validation-triplet", seed=3, scale=0.25, settings=FAST, frames=2)


def test_layout_and_calibration(session):
    cams = read_calibration(session / "calibration.toml")
    expect = rig("validation-triplet", scale=0.25)
    assert [c.name for c in cams] == ["left", "centre", "right"]
    for c, e in zip(cams, expect):
        np.testing.assert_allclose(c.projection_centre_mm, e.projection_centre_mm, atol=1e-9)
        assert c.k1 == pytest.approx(e.k1, rel=1e-12) and c.size == (160, 120)
        for f in (0, 1):
            img = cv2.imread(str(session / "images" / c.name / f"{f:06d}.png"), cv2.IMREAD_UNCHANGED)
            assert img.dtype == np.uint8 and img.shape == (120, 160)
    for name in ("settings.json", "cmm_transform.json", "frames.json", "head.json", "projector.toml", "slide.png"):
        assert (session / "truth" / name).exists()
    s = json.loads((session / "truth" / "settings.json").read_text())
    assert s["render_settings"]["supersampling"] == 1 and s["rig"] == "validation-triplet"


def test_session_opens_with_acquisition(session):
    acq = pytest.importorskip("dapuzzo_nb.acquisition.session")
    s = acq.Session.open(session)
    assert [c.name for c in s.cameras] == ["left", "centre", "right"]
    assert list(s.frames) == [0, 1]
    assert s.image("centre", 1).shape == (120, 160)


def test_truth_files_are_exact(session):
    cams = read_calibration(session / "calibration.toml")
    head = DummyHead.from_json((session / "truth" / "head.json").read_text())
    motions = json.loads((session / "truth" / "frames.json").read_text())["frames"]
    assert len(motions) == 2 and np.allclose(motions[0]["rotation"], np.eye(3))
    assert motions[1]["mouth_open"] > 0.5 and not np.allclose(motions[1]["rotation"], np.eye(3))
    for f, m in enumerate(motions):
        hf = head.replace(mouth_open=m["mouth_open"]).with_pose(m["rotation"], m["translation_mm"])
        for cam in cams:
            tr = read_truth(session, cam.name, f)
            hit = tr["hit"]
            assert hit.sum() > 500 and (tr["visible"] <= hit).all()
            vv, uu = np.nonzero(hit)
            X = tr["xyz_mm"][hit].astype(np.float64)
            assert np.abs(cam.project(X) - np.column_stack([uu, vv])).max() < 0.01
            assert np.abs(hf.signed_distance(X)).max() < 1e-4
            assert np.abs(head.signed_distance(tr["material_mm"][hit].astype(np.float64))).max() < 1e-4
            np.testing.assert_allclose(tr["depth_mm"][hit], cam.depth(X), atol=1e-3)
            assert np.isnan(tr["xyz_mm"][~hit]).all()
    # the motion moves the surface: frame 1's points are off the rest head
    X1 = read_truth(session, "centre", 1)["xyz_mm"]
    X1 = X1[np.isfinite(X1[..., 0])].astype(np.float64)
    assert np.median(np.abs(head.signed_distance(X1[::50]))) > 0.3


def test_cmm_reference_in_its_own_frame(session):
    head = DummyHead.from_json((session / "truth" / "head.json").read_text())
    pts, ids = read_cmm_reference(session)
    assert pts.shape == (2448, 3) and len(np.unique(ids)) == 37
    T = np.array(json.loads((session / "truth" / "cmm_transform.json").read_text())["reference_from_object"])
    back = (pts - T[:3, 3]) @ T[:3, :3]
    d = head.signed_distance(back)
    assert np.abs(d).max() < 0.03 and 0.003 < d.std() < 0.007
    assert np.median(np.linalg.norm(pts - back, axis=1)) > 20  # an unknown frame


def test_same_seed_same_images(tmp_path, session):
    b = write_dummy_head_session(tmp_path / "b", seed=3, scale=0.25, settings=FAST, frames=1)
    for name in ("left", "right"):
        a_img = cv2.imread(str(session / "images" / name / "000000.png"), cv2.IMREAD_UNCHANGED)
        b_img = cv2.imread(str(b / "images" / name / "000000.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(a_img, b_img)


def test_bad_arguments(tmp_path, session):
    with pytest.raises(InputError, match="already holds a session"):
        write_dummy_head_session(session, scale=0.25, settings=FAST)
    with pytest.raises(InputError, match="unknown rig"):
        write_dummy_head_session(tmp_path / "x", rig="nope")
    with pytest.raises(InputError, match="scale"):
        write_dummy_head_session(tmp_path / "x", scale=0.0)
    with pytest.raises(InputError, match="frames"):
        write_dummy_head_session(tmp_path / "x", frames=0)
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        write_dummy_head_session(tmp_path / "file")
    with pytest.raises(InputError, match="missing"):
        read_truth(session, "centre", 7)


def test_cli_writes_a_session_and_reports_errors(tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(
        ["synth", "dummy-head", str(out), "--rig", "walking-pair", "--scale", "0.25", "--no-projection", "--seed", "2"]
    )
    assert rc == 0
    assert "wrote" in capsys.readouterr().out
    cams = read_calibration(out / "calibration.toml")
    assert [c.name for c in cams] == ["left", "right"]
    assert not (out / "truth" / "projector.toml").exists()
    tr = read_truth(out, "left")
    assert np.array_equal(tr["hit"], tr["visible"])
    rc = main(["synth", "dummy-head", str(tmp_path / "bad"), "--scale", "-1"])
    err = capsys.readouterr().err
    assert rc == 2 and "scale" in err and "Traceback" not in err
    rc = main(["synth", "dummy-head", str(out), "--scale", "0.25"])
    assert rc == 2 and "already holds a session" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["synth", "dummy-head", str(tmp_path / "r"), "--rig", "nope"])
    assert exc.value.code == 2
    assert main(["synth"]) == 2


def test_session_needs_quantized_images(tmp_path):
    with pytest.raises(InputError, match="quantize"):
        write_dummy_head_session(tmp_path / "q", scale=0.25, settings=RenderSettings(quantize=False))
