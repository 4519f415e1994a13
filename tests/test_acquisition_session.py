"""Session folders (docs/formats.md): opening, lazy images, validation errors naming the file,
roi.json / seeds.json round trips, describe() and ``dapuzzo info``."""

import json

import cv2
import numpy as np
import pytest

from dapuzzo_nb.acquisition import (
    Roi,
    Seeds,
    Session,
    load_roi,
    load_seeds,
    read_image,
    save_roi,
    save_seeds,
    write_image,
)
from dapuzzo_nb.camera import Camera, look_at_rotation, write_calibration
from dapuzzo_nb.cli.main import main as cli_main
from dapuzzo_nb.errors import InputError

W, H = 64, 48


def cams(names=("right", "left")):
    out = []
    for i, n in enumerate(names):
        centre = np.array([300.0 * (1 - 2 * i), -1000.0, 0.0])
        out.append(Camera(n, (W, H), 16.0, (0.074, 0.074), centre, look_at_rotation(centre, (0.0, 0.0, 0.0))))
    return out


def image_for(cam_index: int, frame: int) -> np.ndarray:
    rng = np.random.default_rng(100 * cam_index + frame)
    return rng.integers(0, 256, (H, W), dtype=np.uint8)


def make_session(root, names=("right", "left"), frames=(0, 1, 2, 5), calibrated=True):
    for i, n in enumerate(names):
        for k in frames:
            write_image(root, n, k, image_for(i, k))
    if calibrated:
        write_calibration(root / "calibration.toml", cams(names))
    return root


def test_open_calibrated_session(tmp_path):
    s = Session.open(make_session(tmp_path))
    assert s.calibrated and [c.name for c in s.cameras] == ["right", "left"]
    assert s.camera_names == ["right", "left"]  # calibration order, not alphabetical
    assert s.frames == [0, 1, 2, 5]
    img = s.image("left", 5)
    assert img.dtype == np.float64 and img.shape == (H, W)
    assert np.array_equal(img, image_for(1, 5).astype(float))
    assert s.image("right", 2, dtype=None).dtype == np.uint8
    assert s.image_path("right", 1).name == "000001.png"
    assert s.camera("left").size == (W, H)
    assert s.roi() is None and s.seeds() is None and s.reference_dir is None and s.truth_dir is None


def test_open_uncalibrated_session(tmp_path):
    s = Session.open(make_session(tmp_path, names=("b_cam", "a_cam"), calibrated=False))
    assert not s.calibrated and s.cameras == []
    assert s.camera_names == ["a_cam", "b_cam"]
    assert np.array_equal(s.image("b_cam", 0, dtype=None), image_for(0, 0))
    assert "unconstrained" in s.describe()
    with pytest.raises(InputError, match="not calibrated"):
        s.camera("a_cam")


def test_image_formats_bit_depths_and_colour(tmp_path):
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 200, 100, 50
    write_image(tmp_path, "c", 0, rgb)
    grey = read_image(tmp_path / "images" / "c" / "000000.png")
    assert grey == pytest.approx(np.full((H, W), 0.299 * 200 + 0.587 * 100 + 0.114 * 50), abs=0.5)
    back = read_image(tmp_path / "images" / "c" / "000000.png", grey=False, dtype=None)
    assert np.array_equal(back, rgb)  # RGB order, not OpenCV's BGR
    deep = (np.arange(H * W, dtype=np.uint16).reshape(H, W) * 20).astype(np.uint16)
    write_image(tmp_path, "d", 0, deep)
    assert np.array_equal(read_image(tmp_path / "images" / "d" / "000000.png", dtype=None), deep)
    g = image_for(0, 0)
    cv2.imwrite(str(tmp_path / "t.tif"), g)
    assert np.array_equal(read_image(tmp_path / "t.tif", dtype=None), g)
    cv2.imwrite(str(tmp_path / "j.jpg"), g)
    assert read_image(tmp_path / "j.jpg").shape == (H, W)
    as_rgb = read_image(tmp_path / "t.tif", grey=False, dtype=None)
    assert as_rgb.shape == (H, W, 3) and np.array_equal(as_rgb[..., 1], g)
    with pytest.raises(InputError, match="uint8 or uint16"):
        write_image(tmp_path, "c", 1, rgb.astype(float))


def test_mixed_extensions_in_session(tmp_path):
    make_session(tmp_path, frames=(0, 1))
    p = tmp_path / "images" / "left" / "000001.png"
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    p.unlink()
    cv2.imwrite(str(p.with_suffix(".tif")), img)
    s = Session.open(tmp_path)
    assert s.image_path("left", 1).suffix == ".tif"
    assert np.array_equal(s.image("left", 1, dtype=None), image_for(1, 1))


def test_missing_camera_folder(tmp_path):
    make_session(tmp_path, names=("right",), calibrated=False)
    write_calibration(tmp_path / "calibration.toml", cams())
    with pytest.raises(InputError, match=r"'left'.*images/left"):
        Session.open(tmp_path)


def test_frames_missing_in_some_camera(tmp_path):
    make_session(tmp_path)
    (tmp_path / "images" / "left" / "000002.png").unlink()
    with pytest.raises(InputError, match=r"images/left: frames missing.*000002"):
        Session.open(tmp_path)
    # a sequence measurement opens it anyway: the complete frames, the others listed with the cameras lacking them
    s = Session.open(tmp_path, incomplete="keep")
    assert 2 not in s.frames and s.incomplete_frames == {2: ("left",)} and len(s.frames) >= 2
    with pytest.raises(InputError, match="no frame 2 for camera 'left'"):
        s.image("left", 2)


def test_image_size_differs_from_calibration(tmp_path):
    make_session(tmp_path)
    write_image(tmp_path, "left", 0, np.zeros((H, W + 2), np.uint8))
    with pytest.raises(InputError, match=r"left/000000.png: size 66x48 differs.*'left' \(64x48\)"):
        Session.open(tmp_path)


def test_later_bad_frames_found_on_load_or_with_check_all(tmp_path):
    make_session(tmp_path)
    write_image(tmp_path, "right", 5, np.zeros((H + 1, W), np.uint8))
    s = Session.open(tmp_path)  # default: only the first frame is checked at open
    with pytest.raises(InputError, match=r"right/000005.png: size 64x49"):
        s.image("right", 5)
    with pytest.raises(InputError, match="000005.png"):
        Session.open(tmp_path, check_sizes="all")


def test_unreadable_files(tmp_path):
    make_session(tmp_path)
    (tmp_path / "images" / "right" / "000000.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(InputError, match=r"unreadable or corrupt: .*right/000000.png"):
        Session.open(tmp_path)
    s = Session.open(tmp_path, check_sizes="none")
    with pytest.raises(InputError, match=r"right/000000.png"):
        s.image("right", 0)
    with pytest.raises(InputError, match="not found"):
        read_image(tmp_path / "nope.png")


def test_bad_folder_layouts(tmp_path):
    with pytest.raises(InputError, match="not found"):
        Session.open(tmp_path / "nothing")
    with pytest.raises(InputError, match="no images/ folder"):
        Session.open(tmp_path)
    (tmp_path / "images").mkdir()
    with pytest.raises(InputError, match="no camera folders"):
        Session.open(tmp_path)
    make_session(tmp_path, calibrated=False)
    (tmp_path / "images" / "left" / "frame_7.png").write_bytes(b"")
    with pytest.raises(InputError, match="frame_7.png: name must be the frame number"):
        Session.open(tmp_path)
    (tmp_path / "images" / "left" / "frame_7.png").unlink()
    cv2.imwrite(str(tmp_path / "images" / "left" / "000001.jpg"), image_for(0, 0))
    with pytest.raises(InputError, match="frame 1 given twice"):
        Session.open(tmp_path)
    (tmp_path / "images" / "left" / "000001.jpg").unlink()
    (tmp_path / "images" / "left" / "notes.txt").write_text("ignored")
    (tmp_path / "images" / "left" / ".DS_Store").write_text("ignored")
    assert Session.open(tmp_path).frames == [0, 1, 2, 5]
    (tmp_path / "calibration.toml").write_text("[cam_0\n")
    with pytest.raises(ValueError, match="calibration.toml"):
        Session.open(tmp_path)


def test_extra_folders_ignored_and_reported(tmp_path):
    make_session(tmp_path)
    write_image(tmp_path, "spare", 0, image_for(9, 0))
    s = Session.open(tmp_path)
    assert s.camera_names == ["right", "left"] and s.ignored_folders == ("spare",)
    assert "spare" in s.describe()
    with pytest.raises(InputError, match="no camera 'spare'"):
        s.image("spare", 0)
    with pytest.raises(InputError, match="no frame 3"):
        s.image("left", 3)


def test_roi_round_trip_and_validation(tmp_path):
    poly = np.array([[10.0, 5.0], [50.5, 6.0], [40.0, 40.25], [12.0, 30.0]])
    p = save_roi(tmp_path / "roi.json", "left", poly)
    assert json.loads(p.read_text()) == {"camera": "left", "polygon": poly.tolist()}
    roi = load_roi(p)
    assert isinstance(roi, Roi) and roi.camera == "left" and np.array_equal(roi.polygon, poly)
    assert np.array_equal(roi["polygon"], poly) and roi["camera"] == "left"
    bad = {
        "two.json": {"camera": "left", "polygon": [[0, 0], [1, 1]]},
        "flat.json": {"camera": "left", "polygon": [[0, 0], [1, 1], [2, 2]]},
        "nan.json": {"camera": "left", "polygon": [[0, 0], [1, "x"], [2, 5]]},
        "nocam.json": {"polygon": [[0, 0], [10, 0], [0, 10]]},
        "list.json": [[0, 0], [10, 0], [0, 10]],
    }
    for name, data in bad.items():
        (tmp_path / name).write_text(json.dumps(data))
        with pytest.raises(InputError, match=name):
            load_roi(tmp_path / name)
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(InputError, match="broken.json: not valid JSON"):
        load_roi(tmp_path / "broken.json")
    with pytest.raises(InputError, match="at least 3"):
        save_roi(tmp_path / "r.json", "left", poly[:2])


def test_seeds_round_trip_and_validation(tmp_path):
    tmpl = np.array([[10.0, 12.0], [30.0, 31.5], [44.0, 20.0]])
    other = np.array([[12.5, 12.0], [np.nan, np.nan], [47.0, 21.0]])
    p = save_seeds(
        tmp_path / "seeds.json", "left", {"left": tmpl, "right": other}, mode="semi-automatic", ids=[4, 7, 9]
    )
    data = json.loads(p.read_text())
    assert data["mode"] == "semi-automatic" and data["template"] == "left"
    assert data["points"][1] == {"id": 7, "left": [30.0, 31.5]}  # not-given positions are omitted
    assert data["points"][0] == {"id": 4, "left": [10.0, 12.0], "right": [12.5, 12.0]}
    s = load_seeds(p)
    assert isinstance(s, Seeds) and len(s) == 3 and s.ids.tolist() == [4, 7, 9]
    assert np.array_equal(s.points["left"], tmpl)
    assert s.given("right").tolist() == [True, False, True] and s.given("elsewhere").tolist() == [False] * 3
    assert np.array_equal(s.points["right"][[0, 2]], other[[0, 2]])
    assert s["mode"] == "semi-automatic" and s["template"] == "left"
    bad = {
        "mode.json": {"mode": "guess", "template": "left", "points": [{"id": 0, "left": [1, 2]}]},
        "tmpl.json": {"mode": "manual", "template": "left", "points": [{"id": 0, "right": [1, 2]}]},
        "dupid.json": {
            "mode": "manual",
            "template": "left",
            "points": [{"id": 0, "left": [1, 2]}, {"id": 0, "left": [3, 4]}],
        },
        "noid.json": {"mode": "manual", "template": "left", "points": [{"left": [1, 2]}]},
        "uv.json": {"mode": "manual", "template": "left", "points": [{"id": 0, "left": [1, 2, 3]}]},
        "empty.json": {"mode": "automatic", "template": "left", "points": []},
    }
    for name, d in bad.items():
        (tmp_path / name).write_text(json.dumps(d))
        with pytest.raises(InputError, match=name):
            load_seeds(tmp_path / name)
    with pytest.raises(InputError, match="template"):
        save_seeds(tmp_path / "x.json", "left", {"right": tmpl})
    with pytest.raises(InputError, match="3 seeds"):
        save_seeds(tmp_path / "x.json", "left", {"left": tmpl, "right": other[:2]})


def test_session_roi_seeds_describe_and_cli(tmp_path, capsys):
    make_session(tmp_path)
    save_roi(tmp_path / "roi.json", "left", [[1, 1], [60, 2], [30, 40]])
    save_seeds(tmp_path / "seeds.json", "left", {"left": [[20, 20], [30, 25]], "right": [[22, 20], [33, 26]]})
    (tmp_path / "reference").mkdir()
    (tmp_path / "reference" / "cmm.txt").write_text("0 0 0\n")
    s = Session.open(tmp_path)
    assert s.roi().camera == "left" and len(s.seeds()) == 2 and s.seeds().mode == "manual"
    text = s.describe()
    for piece in (
        "2 cameras",
        "frames: 4 (000000 … 000005, 2 gaps)",
        "right: 64x48 px",
        "3-vertex polygon in 'left'",
        "2 manual seeds",
        "reference/ 1 files",
        "truth/ none",
    ):
        assert piece in text, piece
    assert cli_main(["info", str(tmp_path)]) == 0
    assert "3-vertex polygon" in capsys.readouterr().out
    save_roi(tmp_path / "roi.json", "middle", [[1, 1], [60, 2], [30, 40]])
    with pytest.raises(InputError, match="'middle' is not in the session"):
        Session.open(tmp_path).roi()
    assert cli_main(["info", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "roi.json" in err
