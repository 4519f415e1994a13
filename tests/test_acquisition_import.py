"""``dapuzzo import``: image globs / folders (frame numbers from the file names), videos (every decodable
frame, timestamps, fields), different lengths and frame rates, synchronised import, bad input."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from dapuzzo_nb.acquisition import Session
from dapuzzo_nb.acquisition.importing import frame_number_of, import_sources
from dapuzzo_nb.acquisition.recorder import read_sidecar, read_timestamps
from dapuzzo_nb.acquisition.synthetic import CamcorderScene, write_camcorder_videos, write_video
from dapuzzo_nb.cli.main import main
from dapuzzo_nb.errors import InputError


def _images(folder, prefix, numbers, ext=".jpg", shape=(24, 32)):
    folder.mkdir(parents=True, exist_ok=True)
    for k in numbers:
        img = np.full(shape, (7 * k) % 250, np.uint8)
        img[: 2 * (k % 5 + 1)] = 255
        cv2.imwrite(str(folder / f"{prefix}{k:04d}{ext}"), img)


def test_stereo_globs_with_names_as_the_calibration_docs_say(tmp_path, monkeypatch, capsys):
    _images(tmp_path / "calib", "left", [3, 4, 7])
    _images(tmp_path / "calib", "right", [3, 4, 7])
    monkeypatch.chdir(tmp_path)
    rc = main(["import", "stereo", "calib/left*.jpg", "calib/right*.jpg", "--names", "left,right", "--quiet"])
    assert rc == 0 and "3 frames of left, right" in capsys.readouterr().out
    s = Session.open(tmp_path / "stereo")
    assert s.camera_names == ["left", "right"] and s.frames == [3, 4, 7]
    # copied byte for byte (no recompression of the JPEGs)
    assert (tmp_path / "stereo/images/left/000007.jpg").read_bytes() == (tmp_path / "calib/left0007.jpg").read_bytes()
    assert read_sidecar(tmp_path / "stereo")["runs"][0]["kind"] == "images"
    # default names from the patterns and from a folder; fields of images
    _images(tmp_path / "cams" / "top", "img_", [1, 2], ext=".png")
    _images(tmp_path / "cams" / "side", "img_", [1, 2], ext=".png")
    summary = import_sources(
        tmp_path / "s2", [tmp_path / "cams/top", tmp_path / "cams/side"], fields="odd", show_progress=False
    )
    assert summary.cameras == ("top", "side")
    assert Session.open(tmp_path / "s2").image("top", 2).shape == (12, 32)


def test_image_sources_bad_input(tmp_path, monkeypatch, capsys):
    _images(tmp_path / "c", "left", [1, 2, 3])
    _images(tmp_path / "c", "right", [1, 3, 4])
    monkeypatch.chdir(tmp_path)
    assert main(["import", "s", "c/left*.jpg", "c/right*.jpg", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "different frames (left only: [2]; right only: [4])" in err and len(err.strip().splitlines()) == 1
    assert main(["import", "s", "c/nothing*.jpg"]) == 2
    assert "no file matches 'c/nothing*.jpg'" in capsys.readouterr().err
    assert main(["import", "s", "c/left*.jpg", "c/right*.jpg", "--names", "a"]) == 2
    assert "1 names (--names) for 2 sources" in capsys.readouterr().err
    assert main(["import", "s", "c/left000*.jpg", "c/left000*.jpg"]) == 2
    assert "cannot name the cameras" in capsys.readouterr().err
    assert frame_number_of("cam2_take3_000041.png") == 41
    with pytest.raises(InputError, match="no frame number"):
        frame_number_of("left.png")
    _images(tmp_path / "ok", "a", [1])
    import_sources(tmp_path / "done", [tmp_path / "ok"], ["cam"], show_progress=False)
    with pytest.raises(InputError, match="already has images"):
        import_sources(tmp_path / "done", [tmp_path / "ok"], ["cam"], show_progress=False)
    _images(tmp_path / "loop/images/cam", "", [5], ext=".png")  # importing a session's own folder into itself
    with pytest.raises(InputError, match="already has images"):
        import_sources(tmp_path / "loop", [tmp_path / "loop/images/cam"], ["cam"], show_progress=False)


def test_a_stereo_pair_of_unnumbered_files_is_one_frame(tmp_path, monkeypatch, capsys):
    # 'left.png right.png' (a rectified pair as downloaded): one frame, 0; with numbered single files, their number
    for name in ("left.png", "right.png", "b_0007.png", "c_0007.png", "im0.png", "im1.png"):
        cv2.imwrite(str(tmp_path / name), np.full((24, 32), 90, np.uint8))
    monkeypatch.chdir(tmp_path)
    assert main(["import", "pair", "left.png", "right.png", "--names", "Cam A,cam-B", "--quiet"]) == 0
    s = Session.open(tmp_path / "pair")
    assert s.camera_names == ["Cam A", "cam-B"] and s.frames == [0]
    assert s.image("Cam A", 0).shape == (24, 32)
    summary = import_sources(tmp_path / "p7", [tmp_path / "b_0007.png", tmp_path / "c_0007.png"], show_progress=False)
    assert summary.frames == (7,)
    # Middlebury's im0 / im1: the digits name the camera, not the frame
    summary = import_sources(tmp_path / "mb", [tmp_path / "im0.png", tmp_path / "im1.png"], show_progress=False)
    assert summary.cameras == ("im0", "im1") and summary.frames == (0,)
    # an unnumbered image beside a numbered sequence of several frames cannot be paired: the error names the file
    _images(tmp_path / "seq", "r", [1, 2])
    with pytest.raises(InputError, match="left.png: its name has no frame number"):
        import_sources(tmp_path / "p3", [tmp_path / "left.png", tmp_path / "seq"], ["a", "b"], show_progress=False)


def _frames(n, h=48, w=64, k=0):
    f = np.zeros((n, h, w), np.uint8)
    for i in range(n):
        f[i] = 10 + 3 * i + k
        f[i, 1::2] += 100  # odd rows brighter: the fields differ
    return f


def test_videos_every_frame_with_timestamps_and_fields(tmp_path):
    a = write_video(tmp_path / "a.mkv", _frames(12), 25.0, codec="ffv1")
    b = write_video(tmp_path / "b.mkv", _frames(9, k=1), 25.0, codec="ffv1")
    summ = import_sources(tmp_path / "s", [a, b], show_progress=False)
    assert summ.frames == tuple(range(9))
    assert any("b" not in m and "3 frames after frame 000008" in m for m in summ.messages)
    s = Session.open(tmp_path / "s")
    assert s.camera_names == ["a", "b"] and s.frames == list(range(9))
    assert s.image("a", 4)[0, 0] == 10 + 12 and s.image("b", 4)[1, 0] == 10 + 12 + 1 + 100  # FFV1: lossless
    ts = read_timestamps(tmp_path / "s")
    assert np.allclose(ts[ts.camera == "a"].device_time_s[:9], np.arange(9) / 25.0)
    both = import_sources(tmp_path / "f", [a], ["cam"], fields="both", show_progress=False)
    assert both.frames == tuple(range(24))
    f = Session.open(tmp_path / "f")
    assert f.image("cam", 6).shape == (24, 64)
    assert f.image("cam", 6)[0, 0] == 10 + 9 and f.image("cam", 7)[0, 0] == 10 + 9 + 100  # tff: even rows first
    t = read_timestamps(tmp_path / "f").device_time_s.to_numpy()
    assert np.allclose(np.diff(t), 0.5 / 25.0)
    import_sources(tmp_path / "o", [a], ["cam"], fields="odd", show_progress=False)
    assert Session.open(tmp_path / "o").image("cam", 2)[0, 0] == 10 + 6 + 100
    # the frame rate a tracking of these sessions takes (no calibration yet): the videos', per field with both
    assert s.frame_rate_hz == 25.0 and f.frame_rate_hz == 50.0 and Session.open(tmp_path / "o").frame_rate_hz == 25.0


def test_damaged_video_keeps_the_decodable_frames(tmp_path):
    a = write_video(tmp_path / "a.mkv", _frames(30), 25.0, codec="ffv1")
    data = bytearray(a.read_bytes())
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(bytes(data[: int(len(data) * 0.6)]))
    summ = import_sources(tmp_path / "s", [cut], ["cam"], show_progress=False)
    assert 5 < len(summ.frames) < 30
    s = Session.open(tmp_path / "s")
    assert all(s.image("cam", k)[0, 0] == 10 + 3 * k for k in s.frames)


def test_frame_rates_differ_and_synchronised_import(tmp_path, capsys):
    paths, lags = write_camcorder_videos(
        tmp_path / "v",
        [0.2, 0.9137],
        fps=[25.0, 30.0],
        scene=CamcorderScene(duration_s=6.0, claps_s=(2.5,), flashes_s=(3.5,), seed=11),
        seed=12,
    )
    with pytest.raises(InputError, match=r"different frame rates \(cam0 25.000 fps, cam1 30.000 fps\)"):
        import_sources(tmp_path / "s", paths, show_progress=False)
    rc = main(["import", str(tmp_path / "s"), *map(str, paths), "--sync", "audio", "--quiet", "--json", "-"])
    out = capsys.readouterr()
    doc = json.loads(out.out)
    assert rc == 0 and "synchronised by audio" in out.err
    assert abs(doc["lags_s"]["cam1"] - lags["cam1"]) * 25 <= 0.1
    assert doc["residual_s"]["cam1"]["max_abs"] <= 0.5 / 30 + 1e-6
    s = Session.open(tmp_path / "s")
    assert s.frames == list(range(doc["frames"]))
    side = read_sidecar(tmp_path / "s")["runs"][0]["sync"]
    assert side["method"] == "audio" and side["resample"] == "nearest"
    # the synchronised frames show the same scene instant: the flash appears in the same session frame
    mean = {c: np.array([s.image(c, k).mean() for k in s.frames]) for c in s.camera_names}
    jumps = {c: int(np.argmax(np.diff(m))) for c, m in mean.items()}
    assert abs(jumps["cam0"] - jumps["cam1"]) <= 1
    lin = import_sources(tmp_path / "lin", paths, sync="audio", resample="linear", show_progress=False)
    assert lin.residual_s["cam1"]["max_abs"] == 0.0 and len(lin.frames) > 100


def test_full_disk_during_import_is_one_message(tmp_path, monkeypatch):
    import errno

    from dapuzzo_nb.acquisition import importing

    a = write_video(tmp_path / "a.mkv", _frames(10), 25.0, codec="ffv1")
    original, calls = importing._write_bytes, {"n": 0}

    def filling(path, data):
        calls["n"] += 1
        if calls["n"] > 4:
            raise OSError(errno.ENOSPC, "No space left on device")
        original(path, data)

    monkeypatch.setattr(importing, "_write_bytes", filling)
    with pytest.raises(
        InputError, match=r"disk full writing .*000004.png .*the 4 frames of 'cam' written so far are kept"
    ):
        import_sources(tmp_path / "s", [a], ["cam"], show_progress=False)
    assert len(list((tmp_path / "s/images/cam").glob("*.png"))) == 4
