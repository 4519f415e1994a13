"""2.5-D meshes of a point cloud triangulated in the template image, textured export (thesis 6.2, 7.7).

The thesis triangulates the measured points in the template image (a 2.5-D surface: one depth per
template pixel) and textures the mesh with the template image. Triangles that bridge depth jumps
(long 3-D edges) or stand steeply to the template view (3-D edge much longer than its image edge)
are removed. Texture coordinates (s, t) ∈ [0, 1]² use the OBJ / VRML convention, origin at the
bottom-left corner of the image: s = (u + 0.5) / w, t = 1 − (v + 0.5) / h for a pixel (u, v)
(OpenCV convention, integers at pixel centres).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.fileio import atomic_write, write_text_atomic

from .cloud import PointCloud

__all__ = ["Mesh", "mesh_from_cloud", "write_obj", "write_vrml", "mesh_to_polydata", "edge_lengths_mm"]


@dataclass(frozen=True, eq=False)
class Mesh:
    """Triangle mesh: vertices (n, 3) [mm], faces (m, 3) vertex indices (counter-clockwise seen from
    the template camera), uv (n, 2) texture coordinates in [0, 1] (origin bottom-left), texture image
    (h, w) or (h, w, 3) uint8 or None, point_index (n,) rows of the source cloud, template camera name.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    texture: np.ndarray | None
    point_index: np.ndarray
    template_camera: str = ""

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def pixels(self, image_size) -> np.ndarray:
        """Texture coordinates back to template pixels (u, v) for an image of size (w, h)."""
        w, h = image_size
        return np.column_stack([self.uv[:, 0] * w - 0.5, (1.0 - self.uv[:, 1]) * h - 0.5])


def edge_lengths_mm(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m, 3) lengths [mm] of the edges (0-1, 1-2, 2-0) of every face."""
    a, b, c = (vertices[faces[:, j]] for j in range(3))
    return np.stack([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1)], 1)


def _texture_uint8(img) -> np.ndarray:
    t = np.asarray(img)
    if t.ndim not in (2, 3) or (t.ndim == 3 and t.shape[2] not in (3, 4)):
        raise InputError(f"texture image must be (h, w), (h, w, 3) or (h, w, 4); got {t.shape}")
    if t.dtype != np.uint8:
        if not np.isfinite(t).all():
            raise InputError("texture image holds NaN")
        t = np.clip(np.rint(t), 0, 255).astype(np.uint8)
    return t


def mesh_from_cloud(
    cloud: PointCloud,
    template_camera_name: str | None = None,
    max_edge_mm: float | None = None,
    *,
    texture_image=None,
    image_size=None,
    edge_factor: float = 3.0,
    max_stretch: float | None = None,
) -> Mesh:
    """Delaunay triangulation of the cloud in its template image (scipy.spatial.Delaunay), textured.

    template_camera_name: the camera whose image points are triangulated (default: the first);
    max_edge_mm: triangles with a longer 3-D edge are removed (default: ``edge_factor`` × the median
    3-D edge length, i.e. about three point spacings); texture_image (h, w[, 3]) or image_size (w, h)
    give the texture coordinates; max_stretch: also remove triangles whose mm-per-pixel edge ratio
    exceeds ``max_stretch`` × the median ratio (steep to the view; None: off).
    """
    if cloud.image_points is None:
        raise InputError("mesh_from_cloud: the cloud has no image points to triangulate in")
    j = 0 if template_camera_name is None else cloud.camera_index(template_camera_name)
    px = cloud.image_points[:, j, :]
    if texture_image is not None:
        tex = _texture_uint8(texture_image)
        size = (tex.shape[1], tex.shape[0])
        if image_size is not None and tuple(image_size) != size:
            raise InputError(f"mesh_from_cloud: image_size {tuple(image_size)} differs from the texture {size}")
    elif image_size is not None:
        tex = None
        size = (int(image_size[0]), int(image_size[1]))
    else:
        raise InputError("mesh_from_cloud: give 'texture_image' or 'image_size' (w, h) for the texture coordinates")
    valid = np.flatnonzero(np.isfinite(px).all(axis=1))
    if valid.size < 3:
        raise InputError(f"mesh_from_cloud: {valid.size} points seen in the template camera; need at least 3")
    p2 = px[valid]
    try:
        tri = Delaunay(p2)
    except Exception as e:  # scipy raises QhullError for degenerate (collinear) input
        raise InputError(f"mesh_from_cloud: template image points cannot be triangulated ({e})") from None
    faces = tri.simplices.astype(np.int64)
    xyz = cloud.xyz[valid]
    L3 = edge_lengths_mm(xyz, faces)
    if max_edge_mm is None:
        max_edge_mm = edge_factor * float(np.median(L3))
    if not max_edge_mm > 0:
        raise InputError("mesh_from_cloud: 'max_edge_mm' must be > 0")
    keep = L3.max(axis=1) <= max_edge_mm
    if max_stretch is not None:
        L2 = edge_lengths_mm(np.column_stack([p2, np.zeros(len(p2))]), faces)
        ratio = L3 / np.maximum(L2, 1e-12)
        keep &= ratio.max(axis=1) <= max_stretch * float(np.median(ratio))
    faces = faces[keep]
    # counter-clockwise seen from the camera: positive area in (u, −v)
    a, b, c = (p2[faces[:, k]] for k in range(3))
    area = (b[:, 0] - a[:, 0]) * (-(c[:, 1] - a[:, 1])) - (-(b[:, 1] - a[:, 1])) * (c[:, 0] - a[:, 0])
    flip = area < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    used = np.unique(faces)
    remap = np.full(len(valid), -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    faces = remap[faces]
    uvpx = p2[used]
    uv = np.column_stack([(uvpx[:, 0] + 0.5) / size[0], 1.0 - (uvpx[:, 1] + 0.5) / size[1]])
    return Mesh(
        vertices=xyz[used],
        faces=faces,
        uv=uv,
        texture=tex,
        point_index=valid[used],
        template_camera=cloud.camera_names[j],
    )


def _write_png(path: Path, img: np.ndarray) -> None:
    from PIL import Image

    with atomic_write(path, "wb") as f:
        Image.fromarray(img).save(f, format="PNG")


def mesh_files(path, textured: bool = True) -> list[Path]:
    """The files :func:`write_obj` (``.obj``: OBJ, MTL, PNG) or :func:`write_vrml` (``.wrl``: VRML, PNG) write
    for ``path`` (each written to a temporary name and renamed when complete)."""
    path = Path(path)
    png = path.with_name(path.stem + "_texture.png")
    if path.suffix.lower() == ".obj":
        return [path, path.with_suffix(".mtl"), png] if textured else [path]
    return [path.with_suffix(".wrl"), png] if textured else [path.with_suffix(".wrl")]


def write_obj(path, mesh: Mesh, texture_image=None) -> Path:
    """Wavefront OBJ + MTL (+ PNG texture ``<stem>_texture.png``) next to each other; returns the OBJ path.

    texture_image overrides ``mesh.texture``; without any texture no MTL is written.
    """
    path = Path(path).with_suffix(".obj")
    tex = _texture_uint8(texture_image) if texture_image is not None else mesh.texture
    lines = [f"# dapuzzo_nb 2.5-D mesh: {len(mesh.vertices)} vertices, {mesh.n_faces} faces, mm"]
    if tex is not None:
        mtl = path.with_suffix(".mtl")
        png = path.with_name(path.stem + "_texture.png")
        _write_png(png, tex)
        write_text_atomic(mtl, f"newmtl template\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {png.name}\n")
        lines.append(f"mtllib {mtl.name}")
    lines += [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in mesh.vertices]
    lines += [f"vt {s:.17g} {t:.17g}" for s, t in mesh.uv]
    if tex is not None:
        lines.append("usemtl template")
    lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in mesh.faces + 1]
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path


def write_vrml(path, mesh: Mesh, texture_path=None) -> Path:
    """VRML97 (.wrl): one Shape, IndexedFaceSet with TextureCoordinate and ImageTexture (as the thesis).

    texture_path: image file the VRML refers to (written as a relative URL when next to it); None with
    a ``mesh.texture``: writes ``<stem>_texture.png`` beside the .wrl.
    """
    path = Path(path).with_suffix(".wrl")
    url = None
    if texture_path is not None:
        tp = Path(texture_path)
        url = tp.name if tp.parent.resolve() == path.parent.resolve() else tp.as_posix()
    elif mesh.texture is not None:
        tp = path.with_name(path.stem + "_texture.png")
        _write_png(tp, mesh.texture)
        url = tp.name
    pts = ",\n".join(f"{x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.vertices)
    tcs = ",\n".join(f"{s:.9g} {t:.9g}" for s, t in mesh.uv)
    idx = ",\n".join(f"{a}, {b}, {c}, -1" for a, b, c in mesh.faces)
    appearance = "appearance Appearance { material Material { diffuseColor 1 1 1 } }"
    if url is not None:
        appearance = f'appearance Appearance {{ texture ImageTexture {{ url "{url}" }} }}'
    text = (
        "#VRML V2.0 utf8\n"
        f"# dapuzzo_nb 2.5-D mesh, {len(mesh.vertices)} vertices, {mesh.n_faces} faces, mm\n"
        "Shape {\n"
        f"  {appearance}\n"
        "  geometry IndexedFaceSet {\n"
        "    solid FALSE\n"
        f"    coord Coordinate {{ point [\n{pts}\n    ] }}\n"
        f"    texCoord TextureCoordinate {{ point [\n{tcs}\n    ] }}\n"
        f"    coordIndex [\n{idx}\n    ]\n"
        f"    texCoordIndex [\n{idx}\n    ]\n"
        "  }\n"
        "}\n"
    )
    write_text_atomic(path, text)
    return path


def mesh_to_polydata(mesh: Mesh):
    """pyvista.PolyData with the faces, active texture coordinates and ``point_index`` point data.

    Render the texture with ``plotter.add_mesh(poly, texture=pyvista.Texture(mesh.texture))``.
    """
    import pyvista as pv

    faces = np.column_stack([np.full(mesh.n_faces, 3, dtype=np.int64), mesh.faces]).ravel()
    poly = pv.PolyData(np.asarray(mesh.vertices, dtype=np.float64), faces)
    poly.active_texture_coordinates = np.asarray(mesh.uv, dtype=np.float32)
    poly.point_data["point_index"] = mesh.point_index
    return poly
