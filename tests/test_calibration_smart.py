"""Smart change of orientation, thesis eq. A.1–A.3 (appendix A.2.5), against the formulas written out."""

import numpy as np
import pytest

from dapuzzo_nb.calibration import pan, rotate, zoom
from dapuzzo_nb.calibration.smart import drag_to_pan, rotate_thesis_delta
from dapuzzo_nb.camera import Camera, rotation_from_angles


@pytest.fixture
def cam():
    R = rotation_from_angles(1.3, -0.4, 0.2)
    return Camera("c", (640, 480), 16.0, (0.0074, 0.0074), np.array([100.0, -900.0, 50.0]), R)


def test_zoom_moves_along_r3(cam):
    z = zoom(cam, 25.0)
    R = cam.rotation
    assert np.allclose(z.projection_centre_mm - cam.projection_centre_mm, [R[0, 2] * 25, R[1, 2] * 25, R[2, 2] * 25])
    assert np.array_equal(z.rotation, cam.rotation)
    # positive zoom = away from the scene: a point in front gets farther
    X = cam.projection_centre_mm + 500 * cam.viewing_direction
    assert z.depth(X[None])[0] == pytest.approx(525.0)


def test_pan_eq_A2(cam):
    p = pan(cam, 3.0, -7.0)
    R = cam.rotation
    expect = np.array([R[i, 0] * 3.0 + R[i, 1] * -7.0 for i in range(3)])
    assert np.allclose(p.projection_centre_mm - cam.projection_centre_mm, expect)
    assert np.array_equal(p.rotation, cam.rotation)


def test_drag_to_pan_moves_points_with_the_mouse(cam):
    X = cam.projection_centre_mm + 800 * cam.viewing_direction
    uv0 = cam.project(X[None])[0]
    dh, dv = drag_to_pan(cam, 12.0, -5.0, 800.0)
    uv1 = pan(cam, dh, dv).project(X[None])[0]
    assert np.allclose(uv1 - uv0, [12.0, -5.0], atol=1e-6)


@pytest.mark.parametrize("a1, a2", [(0.2, 0.0), (0.0, -0.15), (-0.3, 0.0)])
def test_rotate_matches_eq_A3_with_one_angle(cam, a1, a2):
    d = 750.0
    centre = cam.projection_centre_mm + d * cam.viewing_direction
    r = rotate(cam, a1, a2, centre)
    # ΔX0 of eq. A.3, written literally
    assert np.allclose(
        r.projection_centre_mm - cam.projection_centre_mm, rotate_thesis_delta(cam, a1, a2, d), atol=1e-9
    )
    # r'' of eq. A.3 (with the evident r32'' = r32 cos α2 + r33' sin α2)
    R = cam.rotation
    c1, s1, c2, s2 = np.cos(a1), np.sin(a1), np.cos(a2), np.sin(a2)
    r3p = R[:, 0] * s1 + R[:, 2] * c1
    expect = np.column_stack([R[:, 0] * c1 - R[:, 2] * s1, R[:, 1] * c2 + r3p * s2, -R[:, 1] * s2 + r3p * c2])
    assert np.allclose(r.rotation, expect)
    # the centre stays on the optical axis at the same distance
    assert np.allclose(r.project(centre[None])[0], cam.project(centre[None])[0], atol=1e-6)
    assert np.linalg.norm(r.projection_centre_mm - centre) == pytest.approx(d)


def test_rotate_both_angles_keeps_the_centre_fixed(cam):
    centre = cam.projection_centre_mm + 600 * cam.viewing_direction
    r = rotate(cam, 0.25, -0.2, centre)
    assert np.allclose(r.project(centre[None])[0], cam.project(centre[None])[0], atol=1e-6)
    assert np.allclose(r.rotation @ r.rotation.T, np.eye(3))
    # pose really changed
    assert np.linalg.norm(r.projection_centre_mm - cam.projection_centre_mm) > 100
