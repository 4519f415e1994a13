"""Dummy head geometry: ray casting, closest points, signed distance, shape (not a sphere)."""

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.synth import DummyHead, rig
from dapuzzo_nb.synth.head import fibonacci_directions


@pytest.fixture(scope="module")
def head():
    return DummyHead()


def test_radial_rays_hit_at_the_analytic_radius(head):
    d = fibonacci_directions(500)
    surf = head.surface_points(d)  # exact surface points along the directions
    origins = head.centre_object_mm + 1000.0 * d
    t, hit = head.intersect(origins, -d)
    assert hit.all()
    # a radial ray of a star-shaped surface crosses it once: the hit is the analytic point
    np.testing.assert_allclose(origins - t[:, None] * d, surf, atol=1e-6)


def test_camera_rays_land_on_surface_and_reproject(head):
    cam = rig("validation-triplet", scale=0.25)[0]
    w, h = cam.size
    uu, vv = np.meshgrid(np.arange(0, w, 3), np.arange(0, h, 3))
    uv = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    rays = cam.rays(uv)
    t, hit = head.intersect(cam.projection_centre_mm[None], rays)
    assert 0.2 < hit.mean() < 0.6
    X = cam.projection_centre_mm + t[hit, None] * rays[hit]
    assert np.abs(head.signed_distance(X)).max() < 1e-6
    assert np.abs(cam.project(X) - uv[hit]).max() < 1e-4
    # no earlier crossing: points 0.5 mm before the hit are outside
    Xb = cam.projection_centre_mm + (t[hit, None] - 0.5) * rays[hit]
    assert (head.implicit_value(Xb) > 0).all()


def test_closest_points_and_signed_distance_on_offset_points(head):
    p = head.sample_surface(400, seed=3)
    n = head.normals(p)
    for off in (-1.5, -0.2, 0.3, 2.0):
        q = p + off * n
        np.testing.assert_allclose(head.signed_distance(q), off, atol=1e-4)
        np.testing.assert_allclose(head.closest_points(q), p, atol=1e-4)


def test_size_and_orientation(head):
    pts = head.surface_points(fibonacci_directions(50_000))
    ext = pts.max(axis=0) - pts.min(axis=0)
    assert 150 < ext[0] < 180  # width
    assert 180 < ext[1] < 205  # depth
    assert 215 < ext[2] < 245  # height incl. neck
    tip = pts[np.argmin(pts[:, 1])]  # most −Y point: the nose tip
    assert abs(tip[0]) < 1.0 and -25 < tip[2] < 5 and tip[1] < -100


def test_not_a_sphere_curvature_varies(head):
    nose_tip = head.surface_points([[0.0, -1.0, -0.10]])
    back = head.surface_points([[0.0, 1.0, 0.1]])
    eye = head.surface_points([[np.sin(0.32) * np.cos(0.12), -np.cos(0.32) * np.cos(0.12), np.sin(0.12)]])
    k_tip = head.principal_curvatures(nose_tip)[0]
    k_back = head.principal_curvatures(back)[0]
    k_eye = head.principal_curvatures(eye)[0]
    # outward normals: convex → positive curvatures, concave → negative
    assert 1 / k_tip.max() < 12.0 and k_tip.min() > -0.05  # nose tip: convex along the ridge, radius < 12 mm
    assert (k_back > 0).all() and 1 / k_back.max() > 60.0  # back of the head: radius > 60 mm
    assert (k_eye < 0).all()  # the eye socket is a dent
    # smooth enough for the matching's assumption: smallest curvature radius ≈ 5 mm
    pts = head.sample_surface(1500, seed=1)
    kmax = np.abs(head.principal_curvatures(pts)).max()
    assert 4.5 < 1 / kmax < 8.0


def test_pose_moves_the_surface(head):
    a = 0.1
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
    moved = head.with_pose(R, (10.0, -5.0, 3.0))
    p = head.sample_surface(100, seed=0)
    q = p @ R.T + np.array([10.0, -5.0, 3.0])
    assert np.abs(moved.signed_distance(q)).max() < 1e-6
    assert np.abs(head.signed_distance(q)).max() > 1.0


def test_json_round_trip_and_bad_input(head):
    h2 = DummyHead.from_json(head.to_json())
    p = head.sample_surface(20, seed=2)
    assert np.abs(h2.signed_distance(p)).max() < 1e-9
    with pytest.raises(InputError, match="mouth_open"):
        DummyHead(mouth_open=2.0)
    with pytest.raises(InputError, match="semi_axes_mm"):
        DummyHead(semi_axes_mm=(1.0, 2.0, 3.0))
    with pytest.raises(InputError, match="points"):
        head.signed_distance(np.zeros((3, 2)))
    with pytest.raises(InputError, match="non-finite"):
        head.closest_points([[np.nan, 0, 0]])
    with pytest.raises(InputError, match="differ"):
        head.intersect(np.zeros((2, 3)), np.ones((3, 3)))


def test_guided_rays_agree_with_plain_casting(head):
    """The renderer's shortcut (sub-pixel and shadow rays guided by a recorded neighbour) is exact."""
    from numba import njit

    from dapuzzo_nb.synth.head import cast_ray, cast_ray_guided, cast_ray_record

    @njit
    def compare(shape, bumps, o, ref_d, d, o2):
        n = d.shape[0]
        out = np.empty((n, 2))
        rt = np.empty(256)
        rf = np.empty(256)
        for i in range(n):
            _, nrec = cast_ray_record(
                shape, bumps, o[i, 0], o[i, 1], o[i, 2], ref_d[i, 0], ref_d[i, 1], ref_d[i, 2], 0.0, 1e9, 0.05, rt, rf
            )
            out[i, 0] = cast_ray(shape, bumps, o2[i, 0], o2[i, 1], o2[i, 2], d[i, 0], d[i, 1], d[i, 2], 0.0, 1e9, 0.05)
            out[i, 1] = cast_ray_guided(
                shape,
                bumps,
                o2[i, 0],
                o2[i, 1],
                o2[i, 2],
                d[i, 0],
                d[i, 1],
                d[i, 2],
                0.0,
                1e9,
                0.05,
                rt,
                rf,
                nrec,
                o[i, 0],
                o[i, 1],
                o[i, 2],
                ref_d[i, 0],
                ref_d[i, 1],
                ref_d[i, 2],
            )
        return out

    cam = rig("validation-triplet", scale=0.25)[0]
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [159, 119], (3000, 2))
    ref = cam.rays(uv)
    sub = cam.rays(uv + rng.uniform(-0.5, 0.5, uv.shape))
    o = np.repeat(cam.projection_centre_mm[None], len(uv), axis=0)
    res = compare(head.shape_vector, head.bump_table, o, ref, sub, o)
    assert ((res[:, 0] >= 0) == (res[:, 1] >= 0)).all() and (res[:, 0] >= 0).sum() > 500
    hit = res[:, 0] >= 0
    assert np.abs(res[hit, 0] - res[hit, 1]).max() < 1e-6
    # shadow-like rays leaving the surface from neighbouring points toward one far point
    p = head.sample_surface(3000, seed=5)
    p = p[p[:, 1] < 0]
    n = head.normals(p)
    q = p + 0.3 * np.cross(n, [0.0, 0.0, 1.0])  # neighbours ~0.3 mm away (near the surface)
    q = head.closest_points(q)
    nq = head.normals(q)
    target = np.array([100.0, -1200.0, -200.0])
    o1, o2 = p + 1e-3 * n, q + 1e-3 * nq
    d1 = (target - o1) / np.linalg.norm(target - o1, axis=1)[:, None]
    d2 = (target - o2) / np.linalg.norm(target - o2, axis=1)[:, None]
    res = compare(head.shape_vector, head.bump_table, o1, d1, d2, o2)
    assert ((res[:, 0] >= 0) == (res[:, 1] >= 0)).all() and (res[:, 0] >= 0).sum() > 10
    hit = res[:, 0] >= 0
    assert np.abs(res[hit, 0] - res[hit, 1]).max() < 1e-6
