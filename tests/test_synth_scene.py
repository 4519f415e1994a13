"""PyVista scene helpers of the synthetic lab (off screen)."""

import numpy as np
import pytest

pv = pytest.importorskip("pyvista")

from dapuzzo_nb.errors import InputError  # noqa: E402
from dapuzzo_nb.synth import DummyHead, cmm_profiles, rig  # noqa: E402
from dapuzzo_nb.viz.scene import (  # noqa: E402
    camera_actors,
    frustum_polydata,
    prepare_offscreen,
    profiles_polydata,
    scene_image,
    surface_mesh,
)


def test_surface_mesh_lies_on_the_head():
    head = DummyHead()
    mesh = surface_mesh(head, resolution=32)
    assert mesh.n_points > 32 * 60 and mesh.n_cells > 0
    pts = np.asarray(mesh.points)
    assert np.abs(head.signed_distance(pts)).max() < 1e-6
    assert 150 < np.ptp(pts[:, 0]) < 180  # width [mm]
    with pytest.raises(InputError, match="resolution"):
        surface_mesh(head, resolution=2)


def test_frustum_and_profiles():
    cam = rig("validation-triplet", scale=0.25)[1]
    f = frustum_polydata(cam, size_mm=200.0)
    pts = np.asarray(f.points)
    np.testing.assert_allclose(pts[0], cam.projection_centre_mm)
    np.testing.assert_allclose(cam.depth(pts[1:]), 200.0, atol=1e-6)
    uv = cam.project(pts[1:])
    np.testing.assert_allclose(uv, [[0, 0], [159, 0], [159, 119], [0, 119]], atol=1e-4)
    ref, ids, _ = cmm_profiles(DummyHead(), n_profiles=4, n_points=40, seed=0)
    poly = profiles_polydata(ref, ids)
    assert poly.n_cells == 4 and poly.n_points == 40
    with pytest.raises(InputError, match="profiles_polydata"):
        profiles_polydata(ref[:, :2], ids)


def test_off_screen_screenshot(monkeypatch):
    # as `make test` sets it: OSMesa, which crashes VTK where libOSMesa is missing; the helper copes
    monkeypatch.setenv("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
    head = DummyHead()
    _, ids, _, pts = cmm_profiles(head, 5, 100, return_true_points=True)
    img = scene_image(head, rig("validation-triplet", scale=0.25), (pts, ids), resolution=24, window_size=(200, 150))
    assert img.shape == (150, 200, 3) and img.std() > 5
    prepare_offscreen()
    p = pv.Plotter(off_screen=True, window_size=(200, 150))
    p.add_mesh(surface_mesh(head, resolution=24), color="wheat")
    actors = camera_actors(p, rig("validation-triplet", scale=0.25), size_mm=150.0)
    assert len(actors) == 4
    img = p.screenshot(return_img=True)
    p.close()
    assert img.shape[:2] == (150, 200) and img.std() > 5
