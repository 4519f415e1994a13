"""Interlaced fields (thesis 7.7.1): split/merge, and the field camera reproduces the frame geometry
exactly (v_frame = 2 v_field + o)."""

import numpy as np
import pytest

from dapuzzo_nb.acquisition.fields import field_camera, frame_row_from_field, merge_fields, split_fields
from dapuzzo_nb.camera import Camera, look_at_rotation
from dapuzzo_nb.errors import InputError


def ccir_camera(h=576) -> Camera:
    centre = np.array([-800.0, -5000.0, 200.0])
    return Camera(
        "left",
        (768, h),
        8.0,
        (0.00833, 0.00833),
        centre,
        look_at_rotation(centre, (0.0, 0.0, 0.0)),
        xh_mm=0.03,
        yh_mm=-0.02,
        k1=-2e-3,
        k2=1e-5,
        p1=1e-5,
        p2=-2e-5,
        sc=1.001,
        sh=2e-4,
    )


def test_split_and_merge_fields():
    frame = np.arange(7 * 5).reshape(7, 5)
    odd, even = split_fields(frame)
    assert odd[:, 0].tolist() == [5, 15, 25] and even[:, 0].tolist() == [0, 10, 20, 30]
    assert np.array_equal(merge_fields(odd, even), frame)
    rgb = np.random.default_rng(0).integers(0, 255, (576, 16, 3), dtype=np.uint8)
    o, e = split_fields(rgb)
    assert o.shape == e.shape == (288, 16, 3) and o.flags.c_contiguous
    assert np.array_equal(merge_fields(o, e), rgb)
    with pytest.raises(InputError):
        split_fields(np.zeros((1, 5)))
    with pytest.raises(InputError):
        merge_fields(np.zeros((3, 5)), np.zeros((3, 6)))


@pytest.mark.parametrize("h", [576, 577])
@pytest.mark.parametrize("field", ["odd", "even"])
def test_field_camera_matches_frame_geometry(h, field):
    cam = ccir_camera(h)
    fc = field_camera(cam, field)
    o = 1 if field == "odd" else 0
    assert fc.size == (768, len(range(o, h, 2))) and fc.pixel_mm == (0.00833, 0.01666)
    assert fc.extra["field"] == field and fc.name == "left"
    rng = np.random.default_rng(2)
    uv = np.column_stack([rng.uniform(0, 767, 2000), rng.uniform(0, h - 1, 2000)])
    pts = cam.projection_centre_mm + cam.rays(uv) * rng.uniform(4000, 6000, 2000)[:, None]
    frame_uv = cam.project(pts)
    field_uv = fc.project(pts)
    assert np.abs(field_uv[:, 0] - frame_uv[:, 0]).max() < 1e-9
    assert np.abs(frame_row_from_field(field_uv[:, 1], field) - frame_uv[:, 1]).max() < 1e-9
    # a field pixel's ray is the frame pixel's ray (row 2 j + o)
    j = np.array([[100.0, 10.0], [700.0, fc.size[1] - 1.0]])
    frame_px = np.column_stack([j[:, 0], 2 * j[:, 1] + o])
    assert np.abs(fc.rays(j) - cam.rays(frame_px)).max() < 1e-12


def test_field_rows_are_the_frame_rows():
    """Sampling a frame at field rows gives the field image: row j of the field is row 2 j + o."""
    cam = ccir_camera(8)
    frame = np.arange(8 * 3).reshape(8, 3)
    odd, even = split_fields(frame)
    for field, img in (("odd", odd), ("even", even)):
        rows = frame_row_from_field(np.arange(field_camera(cam, field).size[1]), field).astype(int)
        assert np.array_equal(frame[rows], img)


def test_field_camera_errors():
    with pytest.raises(InputError, match="odd"):
        field_camera(ccir_camera(), "top")
    with pytest.raises(InputError, match="too few rows"):
        field_camera(ccir_camera(3), "odd")
