"""Viewer maths of thesis appendix A.2.5 (eq. A.1–A.3, figs. A.16, A.18, A.20) and off-screen PyVista views."""

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.surface import PointCloud, mesh_from_cloud
from dapuzzo_nb.viz import pointcloud as V


@pytest.fixture(scope="module")
def cloud():
    rng = np.random.default_rng(2)
    xyz = rng.uniform([-100, -80, -30], [100, 80, 30], (400, 3)) + np.array([5.0, -3.0, 200.0])
    sigma = np.where(xyz[:, 0] < 5.0, 0.1, 0.9)
    colour = rng.integers(0, 256, (400, 3)).astype(np.uint8)
    return PointCloud(xyz, sigma=sigma, colour=colour, diagnostics={"zncc": rng.uniform(0.5, 1, 400)})


def test_initial_view_fits_window(cloud):
    cam = V.initial_view(cloud, (320, 240), persp=10.0)
    assert np.allclose(cam.rotation, np.eye(3))
    centre = V.cloud_centre(cloud)
    dz = np.ptp(cloud.xyz[:, 2])
    np.testing.assert_allclose(cam.projection_centre_mm, centre + [0, 0, 10 * dz])
    uv = V.back_project(cloud, cam)
    assert cam.in_image(uv).all()
    half = np.array([159.5, 119.5])
    r = np.abs(uv - half) / half
    assert r.max() == pytest.approx(0.95, abs=1e-9)  # the farthest point touches the 95 % margin
    np.testing.assert_allclose(cam.project(centre[None])[0], half, atol=1e-9)


def test_zoom_pan_eq_a1_a2(cloud):
    cam = V.rotate(V.initial_view(cloud), 0.3, -0.2, V.cloud_centre(cloud))
    R = cam.rotation
    z = V.zoom(cam, 50.0)
    np.testing.assert_allclose(z.projection_centre_mm - cam.projection_centre_mm, 50.0 * R[:, 2])
    np.testing.assert_allclose(z.rotation, R)
    p = V.pan(cam, 10.0, -4.0)
    np.testing.assert_allclose(p.projection_centre_mm - cam.projection_centre_mm, 10.0 * R[:, 0] - 4.0 * R[:, 1])
    # zooming keeps the aimed-at centre in the image centre and shrinks the image about it
    c = V.cloud_centre(cloud)
    half = np.array([(cam.size[0] - 1) / 2, (cam.size[1] - 1) / 2])
    np.testing.assert_allclose(z.project(c[None])[0], half, atol=1e-6)
    spread = lambda k: np.nanstd(V.back_project(cloud, k), axis=0)  # noqa: E731
    assert (spread(z) < spread(cam)).all()
    # panning right (+x of the camera) moves the image left
    assert p.project(c[None])[0, 0] < half[0]


def test_rotate_eq_a3(cloud):
    c = V.cloud_centre(cloud)
    cam = V.initial_view(cloud)
    d = np.linalg.norm(cam.projection_centre_mm - c)
    for a1, a2 in [(0.4, 0.0), (0.0, -0.7), (0.25, 0.3)]:
        r = V.rotate(cam, a1, a2, c)
        np.testing.assert_allclose(r.rotation @ r.rotation.T, np.eye(3), atol=1e-12)
        assert np.linalg.norm(r.projection_centre_mm - c) == pytest.approx(d)
        half = np.array([(cam.size[0] - 1) / 2, (cam.size[1] - 1) / 2])
        np.testing.assert_allclose(r.project(c[None])[0], half, atol=1e-6)
        if a1 == 0.0 or a2 == 0.0:  # the printed ΔX0 of eq. A.3 (one rotation at a time)
            np.testing.assert_allclose(
                r.projection_centre_mm - cam.projection_centre_mm,
                V.position_change_a3(cam.rotation, d, a1, a2),
                atol=1e-9,
            )
    # rotation 1 by π: looking from the other side mirrors the image horizontally about the centre
    back = V.rotate(cam, np.pi, 0.0, c)
    # a point at the centre's depth mirrors exactly; test with points on the plane Z = centre Z
    flat = np.column_stack([cloud.xyz[:, :2], np.full(len(cloud), c[2])])
    u0 = V.back_project(flat, cam)[:, 0]
    u1 = V.back_project(flat, back)[:, 0]
    np.testing.assert_allclose(u1 - (cam.size[0] - 1) / 2, -(u0 - (cam.size[0] - 1) / 2), atol=1e-6)
    # rotate there and back
    there = V.rotate(cam, 0.5, 0.0, c)
    again = V.rotate(there, -0.5, 0.0, c)
    np.testing.assert_allclose(again.projection_centre_mm, cam.projection_centre_mm, atol=1e-9)


def test_anaglyph(cloud):
    c = V.cloud_centre(cloud)
    cam = V.initial_view(cloud, (200, 160))
    pts = np.array([c, c + [30.0, 0, 40.0], c + [-30.0, 0, -40.0]])  # at, before and behind the centre
    img = V.anaglyph(pts, cam, c)
    assert img.dtype == np.uint8 and img.shape == (160, 200, 3) and not img[..., 2].any()
    red = np.argwhere(img[..., 0])
    green = np.argwhere(img[..., 1])
    assert len(red) == 3 and len(green) == 3
    # the centre point coincides in both eyes; the others show opposite parallax along u
    same = {tuple(p) for p in red} & {tuple(p) for p in green}
    assert same == {(80, 100)}  # (v, u) of the centre ≈ (79.5, 99.5) rounded
    left, right = V.stereo_pair(cam, c)
    du = right.project(pts)[:, 0] - left.project(pts)[:, 0]
    assert abs(du[0]) < 1e-6 and np.sign(du[1]) == -np.sign(du[2]) != 0


def test_selection_and_edit(cloud):
    cam = V.initial_view(cloud, (320, 240))
    uv = V.back_project(cloud, cam)
    poly = [(-10, -10), (159.5, -10), (159.5, 250), (-10, 250)]  # the left half of the window
    mask = V.select_in_polygon(cloud, cam, poly)
    np.testing.assert_array_equal(mask, uv[:, 0] < 159.5)
    assert 100 < mask.sum() < 300
    rect = V.select_in_rectangle(cloud, cam, (0, 0), (159.5, 239))
    np.testing.assert_array_equal(rect, mask)
    kept = V.keep_selected(cloud, mask)
    rest = V.delete_selected(cloud, mask)
    assert len(kept) + len(rest) == len(cloud)
    np.testing.assert_array_equal(kept.xyz, cloud.xyz[mask])
    # after turning the cloud round, the same polygon picks the other side (fig. A.21)
    turned = V.rotate(cam, np.pi, 0.0, V.cloud_centre(cloud))
    m2 = V.select_in_polygon(cloud, turned, poly)
    assert (m2 & mask).sum() < 0.2 * mask.sum()
    m = V.polygon_mask([(0.5, 0.5), (5.5, 0.5), (5.5, 3.5), (0.5, 3.5)], (8, 6))
    assert m.shape == (6, 8) and m.sum() == 15 and m[1:4, 1:6].all()
    with pytest.raises(InputError, match="polygon"):
        V.select_in_polygon(cloud, cam, [(0, 0), (1, 1)])


def test_pyvista_views(cloud, tmp_path):
    img = V.plot_cloud(
        cloud,
        "sigma",
        window_size=(300, 240),
        point_size=12,
        screenshot=tmp_path / "s.png",
        view_vector=(0, 0, 1),
        view_up=(0, 1, 0),
    )
    assert img.shape == (240, 300, 3) and (tmp_path / "s.png").stat().st_size > 1000
    # σ 0.1 on the left (−X), 0.9 on the right: viridis low (dark purple) vs high (yellow)
    purple = np.abs(img.astype(int) - [68, 1, 84]).sum(axis=2) < 60
    yellow = np.abs(img.astype(int) - [253, 231, 37]).sum(axis=2) < 60
    cols = np.arange(300)[None, :].repeat(240, 0)
    assert purple.sum() > 500 and yellow.sum() > 500
    assert cols[purple].mean() < 150 < cols[yellow].mean()
    img2 = V.plot_clouds({"a": cloud, "b": cloud.subset(cloud.xyz[:, 0] > 0)}, "zncc", panel_size=(200, 150))
    assert img2.shape == (150, 400, 3)
    assert (img2[:, :200] != 255).any() and (img2[:, 200:] != 255).any()
    with pytest.raises(InputError, match="nope"):
        V.plot_cloud(cloud, "nope")


def test_textured_mesh_view():
    # a flat patch seen along −Y by a synthetic "template": pixel grid → plane Y = 0, texture red top, green bottom
    us, vs = np.meshgrid(np.arange(0.0, 40.0), np.arange(0.0, 30.0))
    px = np.column_stack([us.ravel(), vs.ravel()])
    xyz = np.column_stack([px[:, 0], np.zeros(len(px)), -px[:, 1]])  # image v down = object Z down
    cloud = PointCloud(xyz, image_points=px[:, None, :], camera_names=["t"])
    tex = np.zeros((30, 40, 3), np.uint8)
    tex[:15, :, 0] = 255
    tex[15:, :, 1] = 255
    mesh = mesh_from_cloud(cloud, texture_image=tex)
    img = V.plot_mesh(mesh, window_size=(200, 160))
    top, bottom = img[:70].reshape(-1, 3).astype(int), img[90:].reshape(-1, 3).astype(int)
    is_red = lambda a: ((a[:, 0] > 200) & (a[:, 1] < 60)).sum()  # noqa: E731
    is_green = lambda a: ((a[:, 1] > 200) & (a[:, 0] < 60)).sum()  # noqa: E731
    assert is_red(top) > 1000 and is_green(bottom) > 1000
    assert is_green(top) < 50 and is_red(bottom) < 50


def test_pick_point(cloud):
    cam = V.initial_view(cloud, (320, 240))
    uv = V.back_project(cloud, cam)
    q = uv[42] + [0.5, 0.5]
    assert V.pick_point(cloud, cam, q, max_px=1.0) == int(np.argmin(np.hypot(*(uv - q).T)))
    assert V.pick_point(cloud, cam, q, max_px=0.1) is None  # nearest is ≈ 0.7 px away
    assert V.pick_point(cloud, cam, (-50, -50)) is None
    # two points on one ray: the one nearer to the camera wins
    c = V.cloud_centre(cloud)
    pts = np.array([c, c + (cam.projection_centre_mm - c) * 0.5])
    assert V.pick_point(pts, cam, cam.project(c[None])[0]) == 1
    info = V.point_info(cloud, 3)
    assert info["index"] == 3 and info["z_mm"] == cloud.xyz[3, 2] and info["colour"] == cloud.colour[3].tolist()
