"""PyVista helpers for the synthetic lab's 3-D scenes: head surface, camera frustums, CMM profiles.

Off-screen friendly: nothing here opens a window; use ``pv.Plotter(off_screen=True)`` and
``plotter.screenshot(...)`` in notebooks run by papermill/nbmake (or ``jupyter_backend='static'``).
Units: millimetres, object frame.
"""

from __future__ import annotations

import ctypes.util
import os

import numpy as np

from dapuzzo_nb.errors import InputError


def prepare_offscreen() -> None:
    """Choose an off-screen VTK window that exists: OSMesa crashes VTK where libOSMesa is missing
    (``make test`` asks for it), Mesa EGL works without an X server. Call before the first Plotter."""
    want = os.environ.get("VTK_DEFAULT_OPENGL_WINDOW", "")
    if want in ("", "vtkOSOpenGLRenderWindow") and ctypes.util.find_library("OSMesa") is None:
        if want or not os.environ.get("DISPLAY"):
            os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"


def _pv():
    import pyvista as pv

    return pv


def surface_mesh(head, resolution: int = 128):
    """Triangle mesh (pv.PolyData) of the analytic head surface from a latitude–longitude sphere.

    ``resolution``: number of latitude rings (longitudes: twice as many); vertices lie exactly on the
    surface; point data "normals" (outward) and "radius_mm" (distance from the head centre).
    """
    pv = _pv()
    resolution = int(resolution)
    if resolution < 8:
        raise InputError(f"surface_mesh: resolution must be >= 8, got {resolution}")
    sphere = pv.Sphere(radius=1.0, theta_resolution=2 * resolution, phi_resolution=resolution)
    d = np.asarray(sphere.points, dtype=np.float64)
    d /= np.linalg.norm(d, axis=1)[:, None]
    pts = head.surface_points(d)
    mesh = sphere.copy()
    mesh.points = pts
    mesh.point_data["normals"] = head.normals(pts)
    mesh.point_data["radius_mm"] = np.linalg.norm(pts - head.centre_object_mm, axis=1)
    return mesh


def frustum_polydata(camera, size_mm: float = 100.0):
    """Lines of a camera's viewing pyramid (pv.PolyData): centre → image corners at ``size_mm``."""
    pv = _pv()
    if not (size_mm > 0):
        raise InputError(f"frustum size_mm must be > 0, got {size_mm}")
    w, h = camera.size
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=float)
    rays = camera.rays(corners)
    scale = size_mm / (rays @ camera.viewing_direction)
    far = camera.projection_centre_mm + rays * scale[:, None]
    pts = np.vstack([camera.projection_centre_mm[None], far])
    lines = [2, 0, 1, 2, 0, 2, 2, 0, 3, 2, 0, 4, 5, 1, 2, 3, 4, 1]
    return pv.PolyData(pts, lines=np.array(lines))


def camera_actors(plotter, cameras, size_mm: float = 100.0, color="orange", labels: bool = True) -> list:
    """Add every camera's frustum (and its name) to ``plotter``; returns the actors."""
    actors = []
    cams = list(cameras)
    for cam in cams:
        actors.append(plotter.add_mesh(frustum_polydata(cam, size_mm), color=color, line_width=2))
    if labels and cams:
        pts = np.array([c.projection_centre_mm for c in cams])
        actors.append(plotter.add_point_labels(pts, [c.name for c in cams], font_size=12, point_size=6))
    return actors


def profiles_polydata(points, ids):
    """Polylines (pv.PolyData), one per profile id, in the given point order; cell data "profile"."""
    pv = _pv()
    pts = np.asarray(points, dtype=np.float64)
    ids = np.asarray(ids)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(ids) != len(pts):
        raise InputError(f"profiles_polydata: expected points (n, 3) and ids (n,), got {pts.shape} and {ids.shape}")
    lines, pids = [], []
    for pid in np.unique(ids):
        idx = np.nonzero(ids == pid)[0]
        lines.append(np.concatenate([[len(idx)], idx]))
        pids.append(pid)
    poly = pv.PolyData(pts, lines=np.concatenate(lines) if lines else np.empty(0, dtype=int))
    poly.cell_data["profile"] = np.asarray(pids)
    return poly


def scene_image(
    head,
    cameras=(),
    profiles=None,
    *,
    resolution: int = 96,
    size_mm: float = 300.0,
    window_size=(800, 600),
    camera_position=None,
) -> np.ndarray:
    """Static off-screen picture (h, w, 3) uint8 of the head, the camera frustums and CMM profiles.

    ``profiles``: (points (n, 3) [mm, object frame], ids (n,)) or None. ``camera_position``: a PyVista
    camera position (default: from the front, slightly from the left and above).
    """
    prepare_offscreen()
    pv = _pv()
    p = pv.Plotter(off_screen=True, window_size=tuple(int(v) for v in window_size))
    try:
        p.add_mesh(surface_mesh(head, resolution), color="wheat", smooth_shading=True)
        cams = list(cameras)
        if cams:
            camera_actors(p, cams, size_mm=size_mm)
        if profiles is not None:
            p.add_mesh(profiles_polydata(*profiles), color="royalblue", line_width=3)
        if camera_position is None:
            c = head.centre_object_mm
            if cams:  # from the side and above: head and rig together
                p.camera_position = [
                    tuple(c + np.array([-2200.0, -300.0, 1400.0])),
                    tuple(c + np.array([0, -550.0, 0])),
                    (0.0, 0.0, 1.0),
                ]
                p.reset_camera()
            else:  # the face from the front, slightly from the right (where the profiles are)
                p.camera_position = [tuple(c + np.array([350.0, -900.0, 200.0])), tuple(c), (0.0, 0.0, 1.0)]
        else:
            p.camera_position = camera_position
        return np.asarray(p.screenshot(return_img=True))
    finally:
        p.close()
