"""Chessboard targets: corners, orientation, session calibration against the truth, stereo quantities,
the pose jackknife, the CLI and bad input (calibration.chessboard, calibration.stereo, calibration.validate)."""

import json
import shutil

import cv2
import numpy as np
import pytest

from dapuzzo_nb.calibration import Observations, calibrate_rigid, calibrate_session, parse_target
from dapuzzo_nb.calibration.chessboard import (
    Chessboard,
    ChessboardOptions,
    find_corners,
    measure_chessboard,
    orientation_candidates,
    suggest_pattern,
)
from dapuzzo_nb.calibration.validate import leave_one_pose_out, truth_projection_error
from dapuzzo_nb.camera import read_calibration
from dapuzzo_nb.cli.main import main
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.synth import targets as T
from dapuzzo_nb.synth.rigs import rig

SPEC = T.ChessboardSpec(9, 6, 20.0)


@pytest.fixture(scope="module")
def cams():
    return rig("validation-triplet", scale=0.75)


@pytest.fixture(scope="module")
def board_session(tmp_path_factory, cams):
    return T.write_chessboard_session(
        tmp_path_factory.mktemp("cb"), cams, n_frames=8, spec=SPEC, seed=5, supersample=2, tilt_deg=35.0
    )


@pytest.fixture(scope="module")
def board_result(board_session, cams):
    return calibrate_session(board_session.folder, "chessboard:9x6,20", pixel_um=cams[0].pixel_mm[0] * 1000)


@pytest.fixture(scope="module")
def pair_session(tmp_path_factory):
    """A stereo pair (two cameras of the triplet, 0.6 scale), six poses: the bad-input cases copy it."""
    pair = [c for c in rig("validation-triplet", scale=0.6) if c.name in ("left", "centre")]
    return T.write_chessboard_session(
        tmp_path_factory.mktemp("pair"), pair, n_frames=6, spec=SPEC, seed=8, supersample=2, tilt_deg=30.0
    )


def _copy(session, tmp_path):
    dst = tmp_path / "s"
    shutil.copytree(session.folder, dst)
    return dst


def _truth_uv(cam, pose, spec=SPEC):
    R, t = pose
    return cam.project(spec.corners_mm() @ np.asarray(R).T + np.asarray(t))


# --- corners in one image -------------------------------------------------------------------------


# measured here: classic 0.066 px RMS, max 0.26; sb 0.051 px RMS but single corners off by up to 1.15 px
@pytest.mark.parametrize("detector, rms_max, max_px", [("classic", 0.09, 0.4), ("sb", 0.09, 2.0)])
def test_rendered_corners_against_truth_in_the_board_order(cams, detector, rms_max, max_px):
    poses = T.chessboard_poses(cams, 3, SPEC, seed=2, tilt_deg=35.0)
    board = Chessboard(9, 6, 20.0)
    rng = np.random.default_rng(1)
    errs = []
    for pose in poses:
        moved = T._move_panel(SPEC.panel(), *pose)
        for cam in cams:
            img = T.render_panels(cam, [moved], noise_sigma=2.0, rng=rng, supersample=2)
            uv = find_corners(img, board, ChessboardOptions(detector=detector))
            cands = orientation_candidates(img, uv, 9, 6)
            # 9 + 6 is odd: the square colours tell the 180° turn apart, one labelling is left: the truth's
            assert len(cands) == 1
            errs.append(cands[0] - _truth_uv(cam, pose))
    e = np.concatenate(errs)
    assert np.sqrt(np.mean(e**2)) < rms_max
    assert np.abs(e).max() < max_px


def test_symmetric_boards_are_labelled_consistently_across_the_cameras_of_a_frame(tmp_path, cams):
    """8x6 (180° symmetric) and 5x5 (also 90°): the turn is free per frame but the same in every camera."""
    for cols, rows in ((8, 6), (5, 5)):
        spec = T.ChessboardSpec(cols, rows, 20.0)
        s = T.write_chessboard_session(
            tmp_path / f"b{cols}{rows}", cams, n_frames=5, spec=spec, seed=3, supersample=2, tilt_deg=35.0
        )
        obs, local, _, notes = measure_chessboard(s.folder, Chessboard(cols, rows, 20.0), cams[0].pixel_mm)
        assert "symmetric board" in notes[1]
        idx = np.arange(rows * cols).reshape(rows, cols)
        turns = [idx.ravel(), idx[::-1, ::-1].ravel()] + (
            [np.rot90(idx, 1).ravel(), np.rot90(idx, 3).ravel()] if cols == rows else []
        )
        names = list(obs.camera_names)
        turned = 0
        for f in np.unique(obs.frame):
            chosen = set()
            for c in np.unique(obs.cam[obs.frame == f]):
                m = (obs.cam == c) & (obs.frame == f)
                uv = obs.uv[m][np.argsort(obs.point[m])]
                truth = _truth_uv(next(x for x in cams if x.name == names[c]), s.truth["poses"][f], spec)
                err = [np.abs(uv - truth[p]).max() for p in turns]
                assert min(err) < 0.5
                chosen.add(int(np.argmin(err)))
            assert len(chosen) == 1, f"frame {f}: cameras disagree on the board's turn"
            turned += chosen != {0}
        assert len(np.unique(obs.frame)) == 5
        # the same calibration quality as an asymmetric board
        res = calibrate_rigid(obs, local, cams[0].pixel_mm)
        assert res.sigma0_px < 0.1


# --- a session -------------------------------------------------------------------------------------


def test_chessboard_session_projects_within_0_05_px_of_the_truth(board_session, board_result, cams):
    res = board_result
    assert [c.name for c in res.cameras] == ["centre", "left", "right"]
    assert res.target.startswith("chessboard 9x6")
    assert 0.02 < res.sigma0_px < 0.1
    tp = truth_projection_error(res, cams, board_session.truth["poses"], dict(enumerate(SPEC.corners_mm())))
    assert (tp.rms_px <= 0.05).all(), tp
    df = res.with_truth(cams)
    io = df[df.parameter.isin(["c", "xh", "yh", "k1", "k2", "p1", "p2", "sc", "sh"])]
    # within 4 σ of the pose jackknife (the formal σ of a rendered board is a little optimistic)
    sig = np.maximum(io.sigma, io.sigma_jackknife)
    assert (np.abs(io.value - io.truth) < 4 * sig).all(), io
    c = df[df.parameter == "c"]
    assert (np.abs(c.value - c.truth) / c.truth < 5e-3).all()  # eight poses of a small board: c to ~0.4 %


def test_stereo_quantities_against_the_truth(board_result, cams):
    st = board_result.stereo
    assert len(st) == 3 and {"baseline_sigma_jk_mm", "rotation_sigma_jk_deg"} <= set(st.columns)
    truth = {c.name: c for c in cams}
    for r in st.itertuples():
        a, b = truth[r.camera_a], truth[r.camera_b]
        B = np.linalg.norm(a.projection_centre_mm - b.projection_centre_mm)
        sig = max(r.baseline_sigma_mm, r.baseline_sigma_jk_mm)
        assert abs(r.baseline_mm - B) < 4 * sig and sig < 1e-2 * B
        Ra, Rb = (np.diag([1.0, -1.0, -1.0]) @ x.rotation.T for x in (a, b))
        ang = np.degrees(np.linalg.norm(cv2.Rodrigues(Rb @ Ra.T)[0]))
        assert abs(r.rotation_deg - ang) < 4 * max(r.rotation_sigma_deg, r.rotation_sigma_jk_deg)
        # corner noise ≈ σ0 per coordinate; the epipolar distance adds both images' across-line components
        assert 0.7 < r.epipolar_rms_px / (np.sqrt(2) * board_result.sigma0_px) < 1.5
        assert r.n_epipolar > 100
    assert "baseline" in board_result.summary() and "leave-one-pose-out" in board_result.summary()


def test_formal_sigma_and_jackknife_agree_with_the_spread_of_independent_noise():
    """Exact projections + independent noise: σ of the baseline from the covariance = the spread over noise
    draws, and the pose jackknife gives the same σ (no error shared within a pose here)."""
    tri = rig("validation-triplet")
    board = Chessboard(9, 6, 20.0)
    poses = T.chessboard_poses(tri, 12, SPEC, seed=4, tilt_deg=35.0)
    X = board.corners_mm()
    local = board.local()
    base, sig, jk = [], [], []
    for seed in range(12):
        rows = T.projected_observations(tri, X, np.arange(len(X)), poses, noise_px=0.1, seed=seed)
        obs = Observations.build([c.name for c in tri], [c.size for c in tri], rows)
        res = calibrate_rigid(obs, local, tri[0].pixel_mm, jackknife=seed < 5)
        base.append(res.stereo.baseline_mm.to_numpy())
        sig.append(res.stereo.baseline_sigma_mm.to_numpy())
        if seed < 5:
            jk.append(res.stereo.baseline_sigma_jk_mm.to_numpy() / res.stereo.baseline_sigma_mm.to_numpy())
    ratio = np.std(base, axis=0, ddof=1) / np.mean(sig, axis=0)
    assert ((ratio > 0.6) & (ratio < 1.5)).all(), ratio
    # a jackknife over 12-14 poses scatters by ~40 % (0.45-2.5 seen); its mean over draws and pairs is ~1
    assert 0.75 < np.mean(jk) < 1.35, jk


def test_leave_one_pose_out_repeats_the_adjustment(board_result):
    per_pose, per_pair = leave_one_pose_out(board_result, frames=[0, 3, 5])
    assert list(per_pose.frame) == [0, 3, 5] and (per_pose.sigma0_px > 0).all()
    assert len(per_pair) == 3 and (per_pair.n_poses == 3).all()
    # each repeat moves the baselines by less than a few of their σ (the poses agree)
    for r in per_pair.itertuples():
        col = per_pose[f"baseline_mm {r.camera_a}-{r.camera_b}"]
        assert (
            np.abs(col - r.baseline_mm)
            < 5
            * board_result.stereo.set_index(["camera_a", "camera_b"]).loc[
                (r.camera_a, r.camera_b), "baseline_sigma_jk_mm"
            ]
        ).all()


def test_single_camera_session_uses_every_view(pair_session, tmp_path):
    s = tmp_path / "mono"
    shutil.copytree(pair_session.folder / "images" / "left", s / "images" / "left")
    res = calibrate_session(s, "chessboard:9x6,20", pixel_um=7.4 / 0.6, free=("c", "xh", "yh", "k1"))
    assert [c.name for c in res.cameras] == ["left"] and len(res.stereo) == 0
    assert res.residuals.frame.nunique() == 6 and res.sigma0_px < 0.15


# --- frames left out, bad input --------------------------------------------------------------------


def test_frames_without_board_blurred_or_seen_by_one_camera_are_reported_by_name(pair_session, tmp_path):
    s = _copy(pair_session, tmp_path)
    left = s / "images" / "left"
    img = cv2.imread(str(left / "000001.png"), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(left / "000001.png"), np.full_like(img, 90))  # no board in left frame 1
    cam = next(c for c in pair_session.cameras if c.name == "centre")
    moved = T._move_panel(SPEC.panel(), *pair_session.truth["poses"][3])
    blurred = T.render_panels(cam, [moved], noise_sigma=2.0, rng=1, supersample=2, blur_px=3.5)
    cv2.imwrite(str(s / "images" / "centre" / "000003.png"), blurred)
    res = calibrate_session(s, "chessboard:9x6,20", pixel_um=7.4 / 0.6)
    reasons = {(r.camera, r.frame): r.reason for r in res.skipped.itertuples()}
    assert "no 9x6 chessboard found in images/left/000001.png" in reasons[("left", 1)]
    assert "board found by centre only" in reasons[("centre", 1)]
    assert "images/centre/000003.png: image blurred" in reasons[("centre", 3)]
    assert "board found by left only" in reasons[("left", 3)]
    assert sorted(res.residuals.frame.unique()) == [0, 2, 4, 5]


def test_board_seen_by_one_camera_only_is_a_clear_error(pair_session, tmp_path):
    s = _copy(pair_session, tmp_path)
    for p in (s / "images" / "centre").iterdir():
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(p), np.full_like(img, 90))
    with pytest.raises(InputError, match=r"never seen by 2 cameras in the same frame \(centre: 0 views, left: 6"):
        calibrate_session(s, "chessboard:9x6,20")


def test_wrong_pattern_size_suggests_the_size_in_the_images(pair_session, capsys):
    rc = main(["calibrate", str(pair_session.folder), "--target", "chessboard:8x5,20"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0
    assert "no chessboard of 8x5 inner corners found in any of the 12 images" in err
    assert "use --target chessboard:9x6,20" in err
    imgs = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted((pair_session.folder / "images").rglob("*.png"))]
    assert suggest_pattern(imgs)[0] == (9, 6)
    assert suggest_pattern([np.full((100, 100), 128, np.uint8)]) == (None, 0)


@pytest.mark.parametrize(
    "spec, msg",
    [
        ("chessboard:9x6,0", "square size must be positive"),
        ("chessboard:9x6,-2", "square size must be positive"),
        ("chessboard:2x6,20", "at least 3x3 inner corners"),
        ("chessboard:9x6", "expected chessboard:COLSxROWS,SQUARE_MM"),
        ("chessboard:9by6,20", "expected chessboard:COLSxROWS,SQUARE_MM"),
    ],
)
def test_chessboard_spec_errors(spec, msg, pair_session, capsys):
    with pytest.raises(InputError, match=msg):
        parse_target(spec)
    rc = main(["calibrate", str(pair_session.folder), "--target", spec])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0 and msg.split()[0] in err and spec in err


def test_options_check_themselves():
    with pytest.raises(InputError, match="detector 'fast'"):
        ChessboardOptions(detector="fast")
    with pytest.raises(InputError, match="blur_ratio"):
        ChessboardOptions(blur_ratio=0.5)
    assert parse_target("chessboard:9X6, 24.5").chessboard == Chessboard(9, 6, 24.5)


# --- the command line ------------------------------------------------------------------------------


def test_cli_chessboard_writes_toml_report_exports_and_json(board_session, tmp_path, capsys):
    out = tmp_path / "cal.toml"
    rep = tmp_path / "report.html"
    rc = main(
        [
            "calibrate",
            str(board_session.folder),
            "--target",
            "chessboard:9x6,20",
            "--pixel-um",
            str(7.4 / 0.75),
            "--out",
            str(out),
            "--report",
            str(rep),
            "--opencv",
            str(tmp_path / "ocv"),
            "--openptv",
            str(tmp_path / "ptv"),
            "--json",
            "-",
        ]
    )
    cap = capsys.readouterr()
    assert rc == 0
    doc = json.loads(cap.out)  # stdout holds the JSON and nothing else
    assert doc["target"].startswith("chessboard 9x6") and len(doc["stereo"]) == 3
    assert {c["name"] for c in doc["cameras"]} == {"centre", "left", "right"}
    assert "sigma0" in cap.err and "baseline" in cap.err
    truth = {c.name: c for c in read_calibration(board_session.folder / "truth" / "calibration_truth.toml")}
    for c in read_calibration(out):
        assert abs(c.c_mm - truth[c.name].c_mm) / truth[c.name].c_mm < 5e-3
    text = rep.read_text()
    assert "Camera pairs" in text and "baseline_mm" in text and "epipolar_rms_px" in text
    assert (tmp_path / "ocv" / "left.yml").is_file() and (tmp_path / "ptv").is_dir()
    assert not [p for p in tmp_path.rglob(".*") if p.is_file()]  # no temporary files left


def test_cli_refuses_to_write_into_the_images(pair_session, tmp_path, capsys):
    rc = main(
        [
            "calibrate",
            str(pair_session.folder),
            "--target",
            "chessboard:9x6,20",
            "--report",
            str(pair_session.folder / "images" / "left" / "000000.png"),
        ]
    )
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "refusing to overwrite an input" in err and err.count("\n") == 0
