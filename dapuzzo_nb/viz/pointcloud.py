"""Point-cloud views: the thesis's own viewer maths (appendix A.2.5) and PyVista scenes (fig. 6.8).

Viewer maths (pure functions on a :class:`~dapuzzo_nb.camera.Camera`, the *virtual camera*): the
cloud stays fixed and the camera moves.

- :func:`initial_view` (fig. A.16): all rotation angles 0 (looking along −z), aimed at the cloud
  centre from ``PERSP · Δz`` away, camera constant chosen so that the whole cloud fills the window;
- :func:`zoom` (eq. A.1), :func:`pan` (eq. A.2), :func:`rotate` (eq. A.3, rotations 1 and 2 about the
  cloud centre); :func:`stereo_pair` / :func:`anaglyph` (fig. A.18, α_stereo = 0.1 rad);
- :func:`select_in_polygon` (fig. A.20: hand-drawn region, here with ``matplotlib.path.Path`` on the
  back-projected points), :func:`delete_selected`, :func:`keep_selected`.

Files: :func:`load_cloud` reads a PLY, CSV or VTP cloud with its σ, covariance, colour and diagnostics
(``dapuzzo measure`` writes the VTP beside the PLY: VTK's own PLY reader keeps only the coordinates and
colours); :func:`cloud_from_polydata` turns a PyVista / VTK point set back into a :class:`PointCloud`.

PyVista (off-screen, static screenshots for batch runs): :func:`cloud_to_polydata`,
:func:`plot_cloud` (coloured by σ, colour or any diagnostic), :func:`plot_clouds` (several side by
side as fig. 6.8), :func:`plot_mesh` (textured mesh). Headless: with no ``DISPLAY`` this module sets
``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` (works here with the PyPI VTK wheel; OSMesa is not
installed) unless it is already set.
"""

from __future__ import annotations

import os

import numpy as np
from matplotlib.path import Path as MplPath

from dapuzzo_nb.camera import Camera
from dapuzzo_nb.errors import InputError
from dapuzzo_nb.surface.cloud import PointCloud

if not os.environ.get("DISPLAY"):
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

__all__ = [
    "ALPHA_STEREO",
    "PERSP",
    "anaglyph",
    "back_project",
    "cloud_from_polydata",
    "cloud_to_polydata",
    "delete_selected",
    "initial_view",
    "keep_selected",
    "load_cloud",
    "pan",
    "pick_point",
    "point_info",
    "plot_cloud",
    "plot_clouds",
    "plot_mesh",
    "polygon_mask",
    "position_change_a3",
    "rotate",
    "rotation_a3",
    "select_in_polygon",
    "select_in_rectangle",
    "splat",
    "stereo_pair",
    "zoom",
]

PERSP = 10.0  # virtual camera distance / Δz of the cloud (fig. A.16)
ALPHA_STEREO = 0.1  # rad, default parallax of the stereo view (fig. A.18)


def _xyz(points) -> np.ndarray:
    xyz = points.xyz if isinstance(points, PointCloud) else np.asarray(points, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or xyz.shape[0] == 0:
        raise InputError(f"viewer: points must be a non-empty (n, 3) array or PointCloud, got {xyz.shape}")
    return xyz


def cloud_centre(points) -> np.ndarray:
    """Centre of the bounding box of the points [mm] (the rotation centre of the viewer)."""
    xyz = _xyz(points)
    return 0.5 * (xyz.min(axis=0) + xyz.max(axis=0))


# --- the virtual camera (appendix A.2.5) -----------------------------------------------------
def initial_view(
    points,
    window_px=(640, 480),
    persp: float = PERSP,
    *,
    pixel_mm: float = 0.01,
    margin: float = 0.95,
    name: str = "virtual",
) -> Camera:
    """Fig. A.16: ω = φ = κ = 0, projection centre at the cloud centre + (0, 0, PERSP·Δz), camera
    constant so that every point falls inside ``margin`` × the window (w, h) [px]."""
    xyz = _xyz(points)
    if persp < 1.0:
        raise InputError("initial_view: 'persp' must be ≥ 1 (the camera must stay above the cloud)")
    w, h = int(window_px[0]), int(window_px[1])
    if w < 2 or h < 2:
        raise InputError(f"initial_view: window {window_px} too small")
    centre = cloud_centre(xyz)
    ext = xyz.max(axis=0) - xyz.min(axis=0)
    dz = ext[2] if ext[2] > 0 else ext.max()
    if dz <= 0:
        raise InputError("initial_view: the points all coincide")
    X0 = centre + np.array([0.0, 0.0, persp * dz])
    depth = X0[2] - xyz[:, 2]  # > 0: in front of a camera looking along −z
    tx = np.abs(xyz[:, 0] - X0[0]) / depth
    ty = np.abs(xyz[:, 1] - X0[1]) / depth
    cx = margin * 0.5 * (w - 1) * pixel_mm / tx.max() if tx.max() > 0 else np.inf
    cy = margin * 0.5 * (h - 1) * pixel_mm / ty.max() if ty.max() > 0 else np.inf
    c = min(cx, cy)
    if not np.isfinite(c):
        c = 1.0
    return Camera(name, (w, h), float(c), (pixel_mm, pixel_mm), X0, np.eye(3))


def zoom(cam: Camera, dzoom_mm: float) -> Camera:
    """Eq. A.1: move along the camera's z axis (r13, r23, r33) by Δzoom [mm]; positive = away (zoom out)."""
    return cam.replace(projection_centre_mm=cam.projection_centre_mm + cam.rotation[:, 2] * float(dzoom_mm))


def pan(cam: Camera, dhor_mm: float, dvert_mm: float) -> Camera:
    """Eq. A.2: move in the image plane, Δhor along the camera x axis, Δvert along its y axis [mm]."""
    R = cam.rotation
    return cam.replace(
        projection_centre_mm=cam.projection_centre_mm + R[:, 0] * float(dhor_mm) + R[:, 1] * float(dvert_mm)
    )


def rotation_a3(R: np.ndarray, alpha1: float, alpha2: float) -> np.ndarray:
    """Eq. A.3 rotation part: rotation 1 (α1, about the camera y axis), then rotation 2 (α2, about the
    new x axis). Columns r1, r2, r3 of R are the camera axes in object space. (The printed r32'' has
    sin/cos swapped; this is the orthonormal form.)"""
    R = np.asarray(R, dtype=np.float64)
    r1, r2, r3 = R[:, 0], R[:, 1], R[:, 2]
    c1, s1, c2, s2 = np.cos(alpha1), np.sin(alpha1), np.cos(alpha2), np.sin(alpha2)
    r1n = r1 * c1 - r3 * s1
    r3p = r1 * s1 + r3 * c1
    r2n = r2 * c2 + r3p * s2
    r3n = -r2 * s2 + r3p * c2
    return np.column_stack([r1n, r2n, r3n])


def position_change_a3(R: np.ndarray, d_mm: float, alpha1: float, alpha2: float) -> np.ndarray:
    """Eq. A.3 position part ΔX0 [mm] as printed (exact for one rotation at a time, camera aimed at the centre)."""
    R = np.asarray(R, dtype=np.float64)
    r1, r2, r3 = R[:, 0], R[:, 1], R[:, 2]
    h1, h2 = 0.5 * alpha1, 0.5 * alpha2
    return (
        2.0
        * d_mm
        * (r1 * np.sin(h1) * np.cos(h1) - r3 * np.sin(h1) ** 2 - r2 * np.sin(h2) * np.cos(h2) - r3 * np.sin(h2) ** 2)
    )


def rotate(cam: Camera, alpha1: float, alpha2: float, centre_mm) -> Camera:
    """Eq. A.3: rotate the virtual camera about the cloud centre by α1 (horizontal) and α2 (vertical) [rad].

    The camera orientation becomes :func:`rotation_a3`; the projection centre turns with the same
    object-space rotation M = R'' Rᵀ about ``centre_mm``, so the distance d to the centre and the
    image position of the centre stay fixed (equal to :func:`position_change_a3` for one rotation).
    """
    R = cam.rotation
    Rn = rotation_a3(R, alpha1, alpha2)
    Rn = _orthonormalize(Rn)
    M = Rn @ R.T
    c = np.asarray(centre_mm, dtype=np.float64).reshape(3)
    X0 = c + M @ (cam.projection_centre_mm - c)
    return cam.replace(projection_centre_mm=X0, rotation=Rn)


def _orthonormalize(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    return u @ vt


def back_project(points, cam: Camera) -> np.ndarray:
    """Pixels (n, 2) of the points in the virtual camera (collinearity, eq. 5.1); NaN behind it."""
    return cam.project(_xyz(points))


def stereo_pair(cam: Camera, centre_mm, alpha_stereo: float = ALPHA_STEREO) -> tuple[Camera, Camera]:
    """Fig. A.18: the camera and a second one turned by α1 = α_stereo, α2 = 0 about the centre (left, right eye)."""
    return cam, rotate(cam, alpha_stereo, 0.0, centre_mm)


def splat(points, cam: Camera, values=None, background=0) -> np.ndarray:
    """Image (h, w) or (h, w, ch) of the points drawn as single pixels, the nearest point on top.

    values: (n,) or (n, ch) per point (default 255); returns uint8 if values are uint8, else float.
    """
    xyz = _xyz(points)
    w, h = cam.size
    vals = np.full(len(xyz), 255, dtype=np.uint8) if values is None else np.asarray(values)
    if vals.shape[0] != len(xyz):
        raise InputError("splat: one value per point needed")
    out = np.full((h, w) + vals.shape[1:], background, dtype=vals.dtype)
    uv = cam.project(xyz)
    iu = np.rint(uv[:, 0])
    iv = np.rint(uv[:, 1])
    ok = np.isfinite(uv).all(axis=1) & (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    depth = cam.depth(xyz)
    order = np.flatnonzero(ok)[np.argsort(-depth[ok], kind="stable")]  # far first, near overwrite
    out[iv[order].astype(int), iu[order].astype(int)] = vals[order]
    return out


def anaglyph(points, cam: Camera, centre_mm=None, alpha_stereo: float = ALPHA_STEREO) -> np.ndarray:
    """Fig. A.18/A.19: RGB uint8 image, red = points in the camera (left eye), green = the camera turned by α_stereo."""
    xyz = _xyz(points)
    c = cloud_centre(xyz) if centre_mm is None else centre_mm
    left, right = stereo_pair(cam, c, alpha_stereo)
    img = np.zeros((cam.size[1], cam.size[0], 3), dtype=np.uint8)
    img[..., 0] = splat(xyz, left)
    img[..., 1] = splat(xyz, right)
    return img


def _polygon(polygon_px) -> np.ndarray:
    poly = np.asarray(polygon_px, dtype=np.float64)
    if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3 or not np.isfinite(poly).all():
        raise InputError(f"polygon must be (m ≥ 3, 2) finite pixel vertices, got {poly.shape}")
    return poly


def select_in_polygon(points, cam: Camera, polygon_px) -> np.ndarray:
    """Fig. A.20: boolean mask of the points whose back-projection lies inside the hand-drawn polygon [px]."""
    uv = back_project(points, cam)
    ok = np.isfinite(uv).all(axis=1)
    mask = np.zeros(len(uv), dtype=bool)
    mask[ok] = MplPath(_polygon(polygon_px)).contains_points(uv[ok])
    return mask


def select_in_rectangle(points, cam: Camera, corner_a_px, corner_b_px) -> np.ndarray:
    """Boolean mask of the points whose back-projection lies in the rectangle spanned by two corners [px]."""
    uv = back_project(points, cam)
    lo = np.minimum(corner_a_px, corner_b_px)
    hi = np.maximum(corner_a_px, corner_b_px)
    with np.errstate(invalid="ignore"):
        return np.isfinite(uv).all(axis=1) & (uv >= lo).all(axis=1) & (uv <= hi).all(axis=1)


def polygon_mask(polygon_px, size) -> np.ndarray:
    """Fig. A.20 image mask (h, w) bool: True for pixel centres inside the polygon."""
    w, h = int(size[0]), int(size[1])
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    inside = MplPath(_polygon(polygon_px)).contains_points(np.column_stack([uu.ravel(), vv.ravel()]))
    return inside.reshape(h, w)


def pick_point(points, cam: Camera, pixel_px, max_px: float = 5.0) -> int | None:
    """A.2.5 single-point selection: index of the point back-projected nearest to ``pixel_px``
    (within ``max_px``; of equally near ones the closest to the camera), or None."""
    xyz = _xyz(points)
    uv = cam.project(xyz)
    d = np.hypot(uv[:, 0] - float(pixel_px[0]), uv[:, 1] - float(pixel_px[1]))
    d = np.where(np.isfinite(d), d, np.inf)
    if not np.isfinite(d).any() or d.min() > max_px:
        return None
    near = np.flatnonzero(d <= d.min() + 1e-9)
    return int(near[np.argmin(cam.depth(xyz[near]))])


def point_info(cloud: PointCloud, index: int) -> dict:
    """Point number, 3-D coordinates [mm], σ [mm] and colour of one point (A.2.5 point information)."""
    i = int(index)
    if not 0 <= i < len(cloud):
        raise InputError(f"point_info: index {i} outside 0..{len(cloud) - 1}")
    info = {"index": i, "x_mm": float(cloud.xyz[i, 0]), "y_mm": float(cloud.xyz[i, 1]), "z_mm": float(cloud.xyz[i, 2])}
    if cloud.sigma is not None:
        info["sigma_mm"] = float(cloud.sigma[i])
    if cloud.colour is not None:
        info["colour"] = cloud.colour[i].tolist()
    return info


def delete_selected(cloud: PointCloud, mask) -> PointCloud:
    """The cloud without the selected points."""
    return cloud.subset(~np.asarray(mask, dtype=bool))


def keep_selected(cloud: PointCloud, mask) -> PointCloud:
    """The selected points as a separate cloud."""
    return cloud.subset(np.asarray(mask, dtype=bool))


# --- PyVista scenes ----------------------------------------------------------------------------
def _pv():
    import pyvista as pv

    pv.OFF_SCREEN = True
    return pv


def load_cloud(path) -> PointCloud:
    """A point cloud file (PLY, CSV or VTP; :func:`dapuzzo_nb.surface.io.read_point_cloud`) with every per-point
    quantity it holds (σ, covariance, colour, image points, diagnostics)."""
    from dapuzzo_nb.surface.io import read_point_cloud

    return read_point_cloud(path)


def cloud_from_polydata(poly) -> PointCloud:
    """A PyVista (or VTK) point set → :class:`PointCloud`: points, ``sigma``, ``cov_xx … cov_zz``, ``RGB`` /
    ``grey``, image points and every other point array as a diagnostic (the inverse of :func:`cloud_to_polydata`
    and of the VTP files of ``dapuzzo measure``; the derived ``sigma_x/y/z`` and ``z`` arrays are dropped)."""
    pv = _pv()
    poly = pv.wrap(poly)
    xyz = np.asarray(poly.points, dtype=np.float64).reshape(-1, 3)
    pd_ = {k: np.asarray(poly.point_data[k]) for k in poly.point_data.keys()}
    for k in ("sigma_x", "sigma_y", "sigma_z", "z"):
        pd_.pop(k, None)
    from dapuzzo_nb.surface.cloud import COV_NAMES, cov_from_columns

    sigma = pd_.pop("sigma", None)
    cov = None
    if all(c in pd_ for c in COV_NAMES):
        cov = cov_from_columns(np.column_stack([pd_.pop(c) for c in COV_NAMES]))
    colour = pd_.pop("RGB", None)
    if colour is None:
        colour = pd_.pop("grey", None)
    cams = [k[2:] for k in pd_ if k.startswith("u_") and "v_" + k[2:] in pd_]
    image_points = None
    if cams:
        image_points = np.stack([np.column_stack([pd_.pop("u_" + c), pd_.pop("v_" + c)]) for c in cams], 1)
    diagnostics = {k: v for k, v in pd_.items() if v.ndim == 1}
    return PointCloud(
        xyz,
        sigma=sigma,
        cov=cov,
        colour=None if colour is None else np.asarray(colour, np.uint8),
        image_points=image_points,
        camera_names=tuple(cams),
        diagnostics=diagnostics,
    )


def _as_cloud(cloud) -> PointCloud:
    if isinstance(cloud, PointCloud):
        return cloud
    if isinstance(cloud, (str, os.PathLike)):
        return load_cloud(cloud)
    return cloud_from_polydata(cloud)


def cloud_to_polydata(cloud: PointCloud):
    """pyvista.PolyData of the points with point data sigma, sigma_x/y/z, RGB or grey, diagnostics, z
    (``cloud`` may also be a file name: :func:`load_cloud`)."""
    cloud = _as_cloud(cloud)
    pv = _pv()
    poly = pv.PolyData(np.asarray(cloud.xyz, dtype=np.float64))
    if cloud.sigma is not None:
        poly.point_data["sigma"] = cloud.sigma
    if cloud.cov is not None:
        for k, a in enumerate("xyz"):
            poly.point_data[f"sigma_{a}"] = cloud.sigma_xyz[:, k]
    if cloud.colour is not None:
        poly.point_data["RGB" if cloud.colour.ndim == 2 else "grey"] = cloud.colour
    for key, v in cloud.diagnostics.items():
        if np.issubdtype(np.asarray(v).dtype, np.number) or np.asarray(v).dtype == bool:
            poly.point_data[key] = np.asarray(v, dtype=np.float64)
    poly.point_data["z"] = cloud.xyz[:, 2]
    return poly


def _add_cloud(pl, cloud: PointCloud, scalars, clim, cmap, point_size):
    cloud = _as_cloud(cloud)
    poly = cloud_to_polydata(cloud)
    if scalars in ("colour", "color", "rgb"):
        if cloud.colour is None:
            raise InputError("plot_cloud: the cloud has no colour")
        if cloud.colour.ndim == 2:
            pl.add_mesh(poly, scalars="RGB", rgb=True, point_size=point_size, style="points")
        else:
            pl.add_mesh(
                poly,
                scalars="grey",
                cmap="gray",
                clim=(0, 255),
                point_size=point_size,
                style="points",
                show_scalar_bar=False,
            )
        return
    if scalars is None:
        pl.add_mesh(poly, color="grey", point_size=point_size, style="points")
        return
    if scalars not in poly.point_data:
        raise InputError(
            f"plot_cloud: no per-point quantity {scalars!r}; available: {', '.join(poly.point_data.keys())}"
        )
    pl.add_mesh(
        poly,
        scalars=scalars,
        clim=clim,
        cmap=cmap,
        point_size=point_size,
        style="points",
        scalar_bar_args={"title": scalars},
    )


def _set_view(pl, view_vector, view_up):
    pl.view_vector(tuple(view_vector), viewup=tuple(view_up))
    pl.reset_camera()


def plot_cloud(
    cloud: PointCloud,
    scalars: str | None = "sigma",
    *,
    clim=None,
    cmap: str = "viridis",
    point_size: float = 3.0,
    window_size=(800, 600),
    screenshot=None,
    background="white",
    view_vector=(0.0, -1.0, 0.0),
    view_up=(0.0, 0.0, 1.0),
    title: str | None = None,
) -> np.ndarray:
    """Off-screen PyVista view of a cloud (a :class:`PointCloud`, a PLY/CSV/VTP file name or a PyVista point
    set) coloured by ``scalars`` ("sigma", "sigma_x", "colour", "z", any diagnostic, or None); returns the
    image (h, w, 3) uint8 and saves it to ``screenshot`` if given.
    The default view looks from −Y (the rigs' cameras) with Z up."""
    pv = _pv()
    pl = pv.Plotter(off_screen=True, window_size=tuple(window_size))
    try:
        pl.set_background(background)
        _add_cloud(pl, cloud, scalars, clim, cmap, point_size)
        if title:
            pl.add_text(title, font_size=10, color="black")
        _set_view(pl, view_vector, view_up)
        img = pl.screenshot(None if screenshot is None else str(screenshot), return_img=True)
    finally:
        pl.close()
    return img


def plot_clouds(
    clouds_by_label: dict,
    scalars: str | None = "sigma",
    *,
    shape=None,
    clim=None,
    cmap: str = "viridis",
    point_size: float = 2.0,
    panel_size=(400, 400),
    screenshot=None,
    background="white",
    view_vector=(0.0, -1.0, 0.0),
    view_up=(0.0, 0.0, 1.0),
) -> np.ndarray:
    """Fig. 6.8: several clouds side by side (one panel each, same colour scale); returns the image."""
    if not clouds_by_label:
        raise InputError("plot_clouds: no clouds given")
    n = len(clouds_by_label)
    rows, cols = shape if shape is not None else (1 + (n - 1) // 3, min(n, 3))
    if rows * cols < n:
        raise InputError(f"plot_clouds: shape {shape} has fewer than {n} panels")
    if clim is None and scalars not in (None, "colour", "color", "rgb"):
        polys = [cloud_to_polydata(c) for c in clouds_by_label.values()]
        vals = [p.point_data[scalars] for p in polys if scalars in p.point_data]
        if vals:
            allv = np.concatenate([np.asarray(v) for v in vals])
            clim = (float(allv.min()), float(allv.max()))
    pv = _pv()
    pl = pv.Plotter(off_screen=True, shape=(rows, cols), window_size=(panel_size[0] * cols, panel_size[1] * rows))
    try:
        for i, (label, cloud) in enumerate(clouds_by_label.items()):
            pl.subplot(i // cols, i % cols)
            pl.set_background(background)
            _add_cloud(pl, cloud, scalars, clim, cmap, point_size)
            pl.add_text(str(label), font_size=10, color="black")
            _set_view(pl, view_vector, view_up)
        img = pl.screenshot(None if screenshot is None else str(screenshot), return_img=True)
    finally:
        pl.close()
    return img


def plot_mesh(
    mesh,
    *,
    window_size=(800, 600),
    screenshot=None,
    background="white",
    view_vector=(0.0, -1.0, 0.0),
    view_up=(0.0, 0.0, 1.0),
    lighting: bool = False,
) -> np.ndarray:
    """Off-screen view of a :class:`~dapuzzo_nb.surface.Mesh` with its texture (grey if it has none)."""
    from dapuzzo_nb.surface.mesh import mesh_to_polydata

    pv = _pv()
    poly = mesh_to_polydata(mesh)
    pl = pv.Plotter(off_screen=True, window_size=tuple(window_size))
    try:
        pl.set_background(background)
        if mesh.texture is not None:
            tex = mesh.texture if mesh.texture.ndim == 3 else np.repeat(mesh.texture[..., None], 3, axis=2)
            pl.add_mesh(poly, texture=pv.Texture(np.ascontiguousarray(tex)), lighting=lighting)
        else:
            pl.add_mesh(poly, color="lightgrey", lighting=True)
        _set_view(pl, view_vector, view_up)
        img = pl.screenshot(None if screenshot is None else str(screenshot), return_img=True)
    finally:
        pl.close()
    return img
