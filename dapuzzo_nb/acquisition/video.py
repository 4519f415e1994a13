"""Video file → session folder frames with OpenCV (``cv2.VideoCapture``; thesis 7.7.1 video sequences).

Frames are written one by one as ``images/<camera>/<frame:06d>.png`` (nothing is lost if the video
breaks off: the frames read so far stay on disk and the error says how many). Frame number = video
frame index + ``frame_offset``, so synchronised videos trimmed alike keep matching frame numbers.
Interlaced video: ``field="odd"`` / ``"even"`` writes one field per frame (see :mod:`.fields`).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from dapuzzo_nb.errors import InputError

from .fields import FIELD_OFFSETS, split_fields
from .session import write_image


def video_info(video_path) -> dict:
    """{"frames": count from the container (−1 if unknown), "fps": float, "size": (w, h)} of a video file."""
    cap = _open(Path(video_path))
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        return {
            "frames": n if n > 0 else -1,
            "fps": float(cap.get(cv2.CAP_PROP_FPS)),
            "size": (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))),
        }
    finally:
        cap.release()


def video_to_session(
    video_path,
    session_dir,
    camera_name: str,
    *,
    start: int = 0,
    stop: int | None = None,
    step: int = 1,
    field: str | None = None,
    grey: bool = True,
    frame_offset: int = 0,
) -> list[int]:
    """Write frames ``start, start + step, …`` (< ``stop``) of a video into ``session_dir``; returns the frame numbers.

    grey: store grey (OpenCV luminance) instead of RGB. field: None (whole frame), "odd" or "even".
    Raises InputError for a missing/unreadable video, no frame read, or a video that ends before the
    frame count its container announces (truncated): the frames read before stay written.
    """
    video_path = Path(video_path)
    if int(step) != step or step < 1 or int(start) != start or start < 0:
        raise InputError(
            f"video_to_session: start must be >= 0 and step >= 1 (integers), got start={start}, step={step}"
        )
    if stop is not None and stop <= start:
        raise InputError(f"video_to_session: stop ({stop}) must be greater than start ({start})")
    if field is not None and field not in FIELD_OFFSETS:
        raise InputError(f"video_to_session: field must be None, 'odd' or 'even', got {field!r}")
    if not camera_name or "/" in camera_name or camera_name.startswith("."):
        raise InputError(f"video_to_session: invalid camera name {camera_name!r}")
    cap = _open(video_path)
    announced = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    end = stop if stop is not None else (announced if announced > 0 else None)
    written: list[int] = []
    i = 0
    try:
        while end is None or i < end:
            if i < start or (i - start) % step:
                ok = cap.grab()
                frame = None
            else:
                ok, frame = cap.read()
            if not ok:
                break
            if frame is not None:
                written.append(_write(session_dir, camera_name, i + frame_offset, frame, grey, field))
            i += 1
    finally:
        cap.release()
    if not written:
        raise InputError(f"video {video_path}: no frame could be read (from frame {start}); {announced} announced")
    if end is not None and i < end and (announced > 0 and i < announced):
        raise InputError(
            f"video {video_path}: truncated or corrupt, it ended after {i} of {announced} frames; "
            f"{len(written)} frames written to {Path(session_dir) / 'images' / camera_name}"
        )
    return written


def _open(path: Path):
    if not path.is_file():
        raise InputError(f"video file not found: {path}")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        cap.release()
        raise InputError(f"video {path}: cannot be opened (unreadable, truncated or unsupported codec)")
    return cap


def _write(session_dir, camera_name, number, frame_bgr: np.ndarray, grey: bool, field) -> int:
    if frame_bgr.ndim == 3:
        img = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2GRAY) if grey else frame_bgr[..., ::-1]
    else:
        img = frame_bgr
    if field is not None:
        odd, even = split_fields(img)
        img = odd if field == "odd" else even
    write_image(session_dir, camera_name, number, np.ascontiguousarray(img))
    return number
