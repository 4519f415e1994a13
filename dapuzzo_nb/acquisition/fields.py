"""Interlaced frames → fields, and the camera of a field (thesis 7.7.1: CCIR 768×576 → 768×288).

An interlaced frame holds two fields exposed at different instants. Rows are counted from 0 (top):
the **odd field** is rows 1, 3, 5, … and the **even field** rows 0, 2, 4, … (OpenPTV's ``chfield``
1 = odd lines with frame row 2j + 1, 2 = even lines with frame row 2j). Field row j is frame row
2j + o, o = 1 (odd) or 0 (even).

The field camera has the same lens and orientation, the frame's width, half the rows and twice the
pixel height; its sensor centre moves by a fraction of a pixel, absorbed exactly by the principal
point: yh_field = yh − ((H − 1)/2 − o − (h_field − 1))·py (= yh ∓ py/2 for even H). Projections then
satisfy v_frame = 2·v_field + o exactly.
"""

from __future__ import annotations

import numpy as np

from dapuzzo_nb.camera import Camera
from dapuzzo_nb.errors import InputError

FIELD_OFFSETS = {"even": 0, "odd": 1}


def split_fields(image) -> tuple[np.ndarray, np.ndarray]:
    """Interlaced frame (h, w) or (h, w, ch) → (odd field = rows 1, 3, …; even field = rows 0, 2, …)."""
    img = np.asarray(image)
    if img.ndim not in (2, 3) or img.shape[0] < 2:
        raise InputError(f"split_fields: expected an image (h, w) or (h, w, ch) with h >= 2, got shape {img.shape}")
    return np.ascontiguousarray(img[1::2]), np.ascontiguousarray(img[0::2])


def merge_fields(odd, even) -> np.ndarray:
    """Inverse of :func:`split_fields`: interleave the odd (rows 1, 3, …) and even (rows 0, 2, …) fields."""
    o, e = np.asarray(odd), np.asarray(even)
    if o.shape[1:] != e.shape[1:] or o.dtype != e.dtype or not (e.shape[0] - 1 <= o.shape[0] <= e.shape[0]):
        raise InputError(f"merge_fields: fields do not fit together: odd {o.shape} {o.dtype}, even {e.shape} {e.dtype}")
    out = np.empty((o.shape[0] + e.shape[0], *e.shape[1:]), e.dtype)
    out[0::2] = e
    out[1::2] = o
    return out


def field_camera(frame_camera: Camera, field: str) -> Camera:
    """The camera of the ``field`` ("odd" or "even") images of a frame camera (same name and lens)."""
    if field not in FIELD_OFFSETS:
        raise InputError(f"field_camera: field must be 'odd' or 'even', got {field!r}")
    o = FIELD_OFFSETS[field]
    w, H = frame_camera.size
    h_f = (H - o + 1) // 2  # rows o, o + 2, … below H
    if h_f < 2:
        raise InputError(f"field_camera: camera {frame_camera.name!r} has too few rows ({H}) for a field")
    px, py = frame_camera.pixel_mm
    yh = frame_camera.yh_mm - ((H - 1) / 2 - o - (h_f - 1)) * py
    extra = dict(frame_camera.extra)
    extra["field"] = field
    return frame_camera.replace(size=(w, h_f), pixel_mm=(px, 2 * py), yh_mm=yh, extra=extra)


def frame_row_from_field(v_field, field: str):
    """Field row coordinate → frame row coordinate [px]: v_frame = 2·v_field + o."""
    if field not in FIELD_OFFSETS:
        raise InputError(f"field must be 'odd' or 'even', got {field!r}")
    return 2.0 * np.asarray(v_field, float) + FIELD_OFFSETS[field]
