"""Video → session frames with cv2.VideoCapture: frame selection, fields, truncated/unreadable video."""

import cv2
import numpy as np
import pytest

from dapuzzo_nb.acquisition import Session
from dapuzzo_nb.acquisition.video import video_info, video_to_session
from dapuzzo_nb.errors import InputError

W, H, N = 64, 48, 10


@pytest.fixture()
def video(tmp_path):
    path = tmp_path / "cam.avi"
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 25, (W, H), isColor=True)
    assert wr.isOpened()
    for k in range(N):
        img = np.full((H, W, 3), 20 * k + 10, np.uint8)
        img[::2, :, 2] = 255  # even rows red (BGR order), odd rows plain grey
        wr.write(img)
    wr.release()
    return path


def test_all_frames_into_a_session(video, tmp_path):
    info = video_info(video)
    assert info["frames"] == N and info["size"] == (W, H) and info["fps"] == pytest.approx(25)
    frames = video_to_session(video, tmp_path / "s", "cam")
    assert frames == list(range(N))
    s = Session.open(tmp_path / "s")
    assert s.camera_names == ["cam"] and s.frames == list(range(N)) and not s.calibrated
    for k in (0, 5, 9):
        img = s.image("cam", k)
        assert img.shape == (H, W)
        assert np.all(img[1::2] == 20 * k + 10)  # FFV1 is lossless


def test_selection_offset_fields_and_colour(video, tmp_path):
    assert video_to_session(video, tmp_path / "a", "cam", start=2, step=3, frame_offset=100) == [102, 105, 108]
    assert video_to_session(video, tmp_path / "b", "cam", start=1, stop=4) == [1, 2, 3]
    video_to_session(video, tmp_path / "c", "cam", stop=2, field="odd")
    video_to_session(video, tmp_path / "c", "cam2", stop=2, field="even", grey=False)
    s = Session.open(tmp_path / "c")
    odd, even = s.image("cam", 1), s.image("cam2", 1, grey=False)
    assert odd.shape == (H // 2, W) and even.shape == (H // 2, W, 3)
    assert np.all(odd == 30)  # odd rows: grey
    assert np.all(even[..., 0] == 255) and np.all(even[..., 2] == 30)  # even rows red, stored as RGB


def test_truncated_video_keeps_frames_and_says_so(video, tmp_path):
    data = video.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: int(len(data) * 0.8)])
    with pytest.raises(InputError, match=r"cut.avi: truncated or corrupt, it ended after \d of 10 frames"):
        video_to_session(cut, tmp_path / "s", "cam")
    written = sorted((tmp_path / "s" / "images" / "cam").glob("*.png"))
    assert 0 < len(written) < N  # what could be read is kept


def test_unreadable_and_bad_arguments(video, tmp_path):
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"junk" * 100)
    with pytest.raises(InputError, match="junk.avi: cannot be opened"):
        video_to_session(junk, tmp_path / "s", "cam")
    with pytest.raises(InputError, match="not found"):
        video_to_session(tmp_path / "none.avi", tmp_path / "s", "cam")
    with pytest.raises(InputError, match="no frame"):
        video_to_session(video, tmp_path / "s", "cam", start=50, stop=60)
    for kw in ({"step": 0}, {"start": -1}, {"start": 3, "stop": 3}, {"field": "top"}):
        with pytest.raises(InputError):
            video_to_session(video, tmp_path / "s", "cam", **kw)
    with pytest.raises(InputError, match="camera name"):
        video_to_session(video, tmp_path / "s", "../x")
