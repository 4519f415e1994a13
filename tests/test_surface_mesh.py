"""2.5-D mesh in the template image: depth jumps cut, texture coordinates back to template pixels, exports."""

import re

import numpy as np
import pytest

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.surface import PointCloud, edge_lengths_mm, mesh_from_cloud, mesh_to_polydata, write_obj, write_vrml
from dapuzzo_nb.synth.rigs import rig


@pytest.fixture(scope="module")
def step_scene():
    """Template = centre camera (160×120); a grid of its pixels sees a step: plane Y = −40 mm
    left of u = 80 and Y = +40 mm right of it (80 mm depth jump)."""
    cams = rig("validation-triplet", scale=0.25)
    tmpl = cams[1]
    us, vs = np.meshgrid(np.arange(40.0, 121.0, 2.0), np.arange(30.0, 91.0, 2.0))
    px = np.column_stack([us.ravel(), vs.ravel()])
    d = tmpl.rays(px)
    C = tmpl.projection_centre_mm
    Y = np.where(px[:, 0] < 80, -40.0, 40.0)
    xyz = C + d * ((Y - C[1]) / d[:, 1])[:, None]
    ip = np.stack([c.project(xyz) for c in cams], axis=1)
    ip[:, 1] = px  # the template pixels exactly
    rng = np.random.default_rng(0)
    tex = rng.integers(0, 256, (tmpl.size[1], tmpl.size[0], 3)).astype(np.uint8)
    cloud = PointCloud(xyz, image_points=ip, camera_names=[c.name for c in cams], colour=np.zeros(len(xyz)))
    return cams, cloud, px, tex


def test_mesh_cuts_depth_jump_and_maps_texture(step_scene):
    cams, cloud, px, tex = step_scene
    m = mesh_from_cloud(cloud, "centre", texture_image=tex)
    assert m.template_camera == "centre"
    side = px[m.point_index, 0] < 80
    across = side[m.faces].any(axis=1) & ~side[m.faces].all(axis=1)
    assert not across.any()
    # every grid cell of each half gives two triangles: 2·(20 − 1)·30 + 2·(21 − 1)·30 in total
    assert m.n_faces == 2 * 19 * 30 + 2 * 20 * 30
    L = edge_lengths_mm(m.vertices, m.faces)
    assert L.max() < 10.0  # ~2.7 mm spacing; the jump is 80 mm
    # texture coordinates → template pixels, exactly
    np.testing.assert_allclose(m.pixels(cams[1].size), px[m.point_index], atol=1e-9)
    assert (m.uv >= 0).all() and (m.uv <= 1).all()
    np.testing.assert_array_equal(m.vertices, cloud.xyz[m.point_index])
    # faces counter-clockwise seen from the template camera: normals towards it
    a, b, c = (m.vertices[m.faces[:, k]] for k in range(3))
    nrm = np.cross(b - a, c - a)
    assert (np.einsum("ij,ij->i", nrm, cams[1].projection_centre_mm - a) > 0).all()
    # explicit threshold above the jump keeps bridging triangles
    m2 = mesh_from_cloud(cloud, "centre", max_edge_mm=500.0, image_size=cams[1].size)
    assert m2.n_faces > m.n_faces and m2.texture is None


def test_steep_triangles_removed(step_scene):
    cams, cloud, px, tex = step_scene
    xyz = cloud.xyz.copy()
    col = px[:, 0] == 60.0
    xyz[col, 1] += 6.0  # a 6 mm ridge along one pixel column: edges ≈ 6.6 mm, under the long-edge limit
    ridge = PointCloud(xyz, image_points=cloud.image_points, camera_names=cloud.camera_names)
    plain = mesh_from_cloud(ridge, "centre", image_size=cams[1].size)
    steep = mesh_from_cloud(ridge, "centre", image_size=cams[1].size, max_stretch=1.5)
    on_ridge = lambda m: col[m.point_index][m.faces].any(axis=1).sum()  # noqa: E731
    assert on_ridge(plain) > 0 and on_ridge(steep) == 0
    assert steep.n_faces == plain.n_faces - on_ridge(plain)


def test_exports(tmp_path, step_scene):
    pv = pytest.importorskip("pyvista")
    from PIL import Image

    cams, cloud, px, tex = step_scene
    m = mesh_from_cloud(cloud, "centre", texture_image=tex)
    obj = write_obj(tmp_path / "head.obj", m)
    text = obj.read_text()
    assert text.count("\nv ") == len(m.vertices) and text.count("\nvt ") == len(m.vertices)
    assert text.count("\nf ") == m.n_faces and "mtllib head.mtl" in text
    assert "map_Kd head_texture.png" in (tmp_path / "head.mtl").read_text()
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "head_texture.png")), tex)
    back = pv.read(obj)
    assert back.n_cells == m.n_faces
    np.testing.assert_allclose(np.unique(back.points, axis=0), np.unique(m.vertices, axis=0), rtol=1e-6)
    wrl = write_vrml(tmp_path / "head.wrl", m)
    w = wrl.read_text()
    assert w.startswith("#VRML V2.0 utf8") and 'ImageTexture { url "head_texture.png" }' in w
    assert "IndexedFaceSet" in w and "TextureCoordinate" in w and len(re.findall(r"\d, -1(?:,|\n)", w)) == 2 * m.n_faces
    pts = w.split("coord Coordinate { point [\n")[1].split("\n    ]")[0].split(",\n")
    np.testing.assert_allclose(np.array([p.split() for p in pts], float), m.vertices, rtol=1e-8)
    poly = mesh_to_polydata(m)
    assert poly.n_cells == m.n_faces and poly.n_points == len(m.vertices)
    np.testing.assert_allclose(poly.active_texture_coordinates, m.uv, atol=1e-7)


def test_bad_input(step_scene):
    cams, cloud, px, tex = step_scene
    with pytest.raises(InputError, match="image_size"):
        mesh_from_cloud(cloud)
    with pytest.raises(InputError, match="image points"):
        mesh_from_cloud(PointCloud(cloud.xyz), image_size=(160, 120))
    with pytest.raises(InputError, match="nope"):
        mesh_from_cloud(cloud, "nope", image_size=(160, 120))
    few = cloud.subset(np.arange(2))
    with pytest.raises(InputError, match="at least 3"):
        mesh_from_cloud(few, "centre", image_size=(160, 120))
    line = cloud.subset(np.flatnonzero(px[:, 1] == 30.0))
    with pytest.raises(InputError, match="triangulated"):
        mesh_from_cloud(line, "centre", image_size=(160, 120))
