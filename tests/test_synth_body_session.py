"""Full-body sessions (thesis 7.7): layout, interlaced frames, truth files and `dapuzzo synth body`."""

import json

import cv2
import numpy as np
import pandas as pd
import pytest

from dapuzzo_nb.acquisition import Session, field_camera, split_fields
from dapuzzo_nb.camera import read_calibration
from dapuzzo_nb.cli.main import main
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.synth import (
    BodyRenderSettings,
    HumanBody,
    motion_pose,
    read_body_truth,
    read_joints,
    read_tracks,
    write_body_session,
)
from dapuzzo_nb.synth.body import BONES

FRAMES = 3


@pytest.fixture(scope="module")
def walking(tmp_path_factory):
    out = tmp_path_factory.mktemp("body") / "walk"
    return write_body_session(out, "walking", scale=0.25, frames=FRAMES, seed=2, truth_points=600)


def test_walking_session_layout_and_interlaced_frames(walking):
    s = Session.open(walking)
    assert [c.name for c in s.cameras] == ["left", "right"] and list(s.frames) == list(range(FRAMES))
    full = Session.open(walking / "interlaced")
    for cam, fcam in zip(s.cameras, full.cameras):
        assert cam.size == (192, 72) and fcam.size == (192, 144)
        X = np.random.default_rng(0).uniform([-1000, -200, -800], [1000, 200, 800], (100, 3))
        np.testing.assert_allclose(field_camera(fcam, "odd").project(X), cam.project(X), atol=1e-6)
        for f in range(FRAMES):
            odd, even = split_fields(full.image(cam.name, f, dtype=None))
            assert np.array_equal(odd, s.image(cam.name, f, dtype=None))  # the processed image is the odd field
            assert np.abs(odd.astype(float) - even).mean() > 1.0  # the other field: another instant
    meta = json.loads((walking / "truth" / "settings.json").read_text())
    assert meta["interlaced"] and meta["frame_rate_hz"] == 25.0 and meta["motion"] == "walking"


def test_pixel_truth_matches_the_body_and_the_room(walking):
    body = HumanBody()
    cams = read_calibration(walking / "calibration.toml")
    for f in range(FRAMES):
        pose = motion_pose(body, "walking", f)
        for cam in cams:
            tr = read_body_truth(walking, cam.name, f)
            b = tr["body"]
            assert b.sum() > 200
            vv, uu = np.nonzero(b)
            X = tr["xyz_mm"][b]
            assert np.abs(cam.project(X) - np.column_stack([uu, vv])).max() < 0.01
            assert np.abs(pose.implicit(X)).max() < 1e-3  # float32 files at 5 m
            pure = b & ~tr["blend"]
            lab = tr["label"][pure].astype(int) - 10
            np.testing.assert_allclose(pose.to_world(tr["material_mm"][pure], lab), tr["xyz_mm"][pure], atol=1e-3)
            vb, ub = np.nonzero(~b)  # the wall and floor points, recomputed from the calibration
            assert np.abs(cam.project(tr["xyz_mm"][~b]) - np.column_stack([ub, vb])).max() < 0.01


def test_joints_and_tracks(walking):
    body = HumanBody()
    joints = read_joints(walking)
    assert len(joints) == FRAMES * len(body.joints)
    pts = pd.read_csv(walking / "truth" / "points.csv")
    tracks = read_tracks(walking)
    assert len(pts) == 600 and len(tracks) == 600 * FRAMES
    cams = read_calibration(walking / "calibration.toml")
    bone_joint = {b: j for b, _, j in BONES}
    dist = []
    for f in range(FRAMES):
        pose = motion_pose(body, "walking", f)
        jf = joints[joints.frame == f].set_index("joint")
        for name, p in pose.joint_positions().items():
            np.testing.assert_allclose(jf.loc[name, ["X", "Y", "Z"]].to_numpy(float), p, atol=1e-5)
        t = tracks[tracks.frame == f].sort_values("point_id")
        X = t[["X", "Y", "Z"]].to_numpy()
        np.testing.assert_allclose(pose.to_world(pts[["x_mm", "y_mm", "z_mm"]].to_numpy(), pts.part), X, atol=1e-6)
        J = np.array([jf.loc[bone_joint[body.parts[k].bone], ["X", "Y", "Z"]].to_numpy(float) for k in pts.part])
        dist.append(np.linalg.norm(X - J, axis=1))
        on = t.on_surface.to_numpy()
        assert on.mean() > 0.9 and np.abs(pose.implicit(X[on])).max() < 1e-6
        for cam in cams:
            uv = t[[f"u_{cam.name}", f"v_{cam.name}"]].to_numpy(float)
            np.testing.assert_allclose(uv, cam.project(X), atol=1e-3)
            vis = t[f"visible_{cam.name}"].to_numpy()
            assert 0.2 < vis.mean() < 0.6 and (on | ~vis).all() and cam.in_image(uv[vis]).all()
            assert (t[f"cos_{cam.name}"].to_numpy()[vis] > 0).all()
            # a visible point's pixel sees the same material point (up to the pixel footprint)
            tr = read_body_truth(walking, cam.name, f)
            px = np.rint(uv[vis]).astype(int)
            m_seen = tr["material_mm"][px[:, 1], px[:, 0]]
            gap = np.linalg.norm(m_seen - pts[["x_mm", "y_mm", "z_mm"]].to_numpy()[vis], axis=1)
            gsd = 5000 * cam.pixel_mm[1] / cam.c_mm  # ≈ 42 mm per field row at 5 m, scale 0.25
            on_body = np.isfinite(gap)  # else the nearest pixel centre is past a silhouette (thin limbs at 1/4 size)
            assert on_body.mean() > 0.75
            assert np.median(gap[on_body]) < 0.6 * gsd and np.mean(gap[on_body] < 2 * gsd) > 0.9
    dist = np.array(dist)
    assert np.abs(dist - dist[0]).max() < 1e-6  # rigid parts: a material point keeps its distance to its joint


def test_same_seed_same_images(tmp_path, walking):
    b = write_body_session(tmp_path / "b", "walking", scale=0.25, frames=1, seed=2, truth_points=10)
    for name in ("left", "right"):
        a_img = cv2.imread(str(walking / "images" / name / "000000.png"), cv2.IMREAD_UNCHANGED)
        b_img = cv2.imread(str(b / "images" / name / "000000.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(a_img, b_img)


def test_cli_writes_a_pitch_session_and_reports_errors(tmp_path, capsys):
    out = tmp_path / "pitch"
    rc = main(
        ["synth", "body", str(out), "--motion", "pitch", "--scale", "0.2", "--frames", "2", "--truth-points", "100"]
    )
    assert rc == 0 and "wrote" in capsys.readouterr().out
    s = Session.open(out)
    assert [c.name for c in s.cameras] == ["bottom", "left", "right"] and s.cameras[0].size == (128, 96)
    assert list(s.frames) == [0, 1] and not (out / "interlaced").exists()
    tracks = read_tracks(out)
    assert {"visible_bottom", "u_left", "cos_right"} <= set(tracks.columns)
    for args, word in (
        (["--scale", "-1"], "scale"),
        (["--frames", "0"], "frames"),
        (["--truth-points", "-5"], "truth_points"),
        (["--supersampling", "9"], "supersampling"),
        (["--seed", "-1"], "seed"),
    ):
        rc = main(["synth", "body", str(tmp_path / "bad"), *args])
        err = capsys.readouterr().err
        assert rc == 2 and word in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    rc = main(["synth", "body", str(out), "--motion", "pitch", "--scale", "0.2", "--frames", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and "already holds a session" in err and len(err.strip().splitlines()) == 1
    for bad in (["--motion", "dance"], ["--rig", "nope"]):
        with pytest.raises(SystemExit) as exc:
            main(["synth", "body", str(tmp_path / "r"), *bad])
        assert exc.value.code == 2


def test_bad_arguments(tmp_path, walking):
    with pytest.raises(InputError, match="unknown motion"):
        write_body_session(tmp_path / "x", "dance")
    with pytest.raises(InputError, match="unknown rig"):
        write_body_session(tmp_path / "x", rig="nope")
    with pytest.raises(InputError, match="quantize"):
        write_body_session(tmp_path / "x", settings=BodyRenderSettings(quantize=False))
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        write_body_session(tmp_path / "file")
    with pytest.raises(InputError, match="missing"):
        read_body_truth(walking, "left", 99)
    with pytest.raises(InputError, match="missing"):
        read_tracks(tmp_path)
