"""Figures of the comparison with a CMM reference (thesis figs. 6.13–6.15).

- :func:`error_histogram` — distribution of the signed (fig. 6.13) or absolute (fig. 6.14)
  distances [mm], matplotlib;
- :func:`deviation_image` — colour map of the deviations on the surface (fig. 6.15) as an RGB
  array: PyVista off-screen, with a matplotlib 3-D scatter as fallback where VTK cannot render;
- :func:`png_bytes` — a matplotlib figure or RGB array as PNG bytes (for the HTML report).
"""

from __future__ import annotations

import ctypes.util
import io
import os

import numpy as np

from dapuzzo_nb.errors import InputError


def _prepare_vtk_offscreen() -> None:
    """Pick an off-screen VTK window that exists here: OSMesa crashes VTK when libOSMesa is absent
    (seen on this project's machines); Mesa EGL works without an X server."""
    want = os.environ.get("VTK_DEFAULT_OPENGL_WINDOW", "")
    if want in ("", "vtkOSOpenGLRenderWindow") and ctypes.util.find_library("OSMesa") is None:
        if want or not os.environ.get("DISPLAY"):
            os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"


def error_histogram(distances_mm, *, absolute: bool = False, bin_width_mm: float = 0.05, ax=None, title=None):
    """Histogram of the distances (fig. 6.13 signed, fig. 6.14 absolute); returns the figure."""
    import matplotlib.pyplot as plt

    from dapuzzo_nb.compare.stats import histogram

    d = np.asarray(distances_mm, dtype=np.float64)
    d = d[np.isfinite(d)]
    if absolute:
        d = np.abs(d)
    counts, edges = histogram(d, bin_width_mm=bin_width_mm)
    if ax is None:
        fig, ax = plt.subplots(figsize=(6, 3.2), dpi=100)
    else:
        fig = ax.figure
    ax.bar(edges[:-1], counts, width=np.diff(edges), align="edge", color="#4477aa", edgecolor="white", linewidth=0.3)
    ax.set_xlabel("absolute distance [mm]" if absolute else "distance [mm]")
    ax.set_ylabel("reference points")
    ax.set_title(title or ("Absolute error distribution (fig. 6.14)" if absolute else "Error distribution (fig. 6.13)"))
    ax.axvline(float(d.mean()), color="#cc3311", lw=1, label=f"mean {d.mean():.3f} mm")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def deviation_image(
    points_mm,
    distances_mm,
    *,
    faces=None,
    clim_mm=None,
    window_size=(640, 480),
    view_up=(0, 1, 0),
    view_direction=None,
    backend: str = "auto",
    title: str = "deviation [mm]",
    backdrop_mm=None,
    backdrop_faces=None,
    point_size: float = 6.0,
) -> np.ndarray:
    """Colour map of per-point deviations [mm] on the surface (fig. 6.15) as an (h, w, 3) uint8 image.

    ``points_mm`` (n, 3) carry ``distances_mm`` (n,); with ``faces`` (f, 3) the mesh is coloured,
    otherwise the points. ``clim_mm`` symmetric colour limit (default: 99th percentile of |d|).
    ``view_direction`` points from the surface towards the camera (default +z).
    ``backend``: "pyvista", "matplotlib" or "auto" (PyVista, falling back to matplotlib).
    ``backdrop_mm`` (m, 3) with optional ``backdrop_faces``: the measured surface drawn in grey
    behind coloured reference points.
    """
    pts = np.asarray(points_mm, dtype=np.float64)
    d = np.asarray(distances_mm, dtype=np.float64).reshape(-1)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) != len(d):
        raise InputError(f"points_mm (n, 3) and distances_mm (n,) must match, got {pts.shape} and {d.shape}")
    keep = np.isfinite(d) & np.isfinite(pts).all(axis=1)
    if faces is None:
        pts, d = pts[keep], d[keep]
    if len(d) == 0 or not np.isfinite(d).any():
        raise InputError("deviation_image: no valid deviations to draw")
    lim = float(np.nanpercentile(np.abs(d), 99)) if clim_mm is None else float(clim_mm)
    lim = lim if lim > 0 else 1.0
    vdir = np.array([0.0, 0.0, 1.0]) if view_direction is None else np.asarray(view_direction, dtype=float)
    if backend not in ("auto", "pyvista", "matplotlib"):
        raise InputError(f"backend: expected auto, pyvista or matplotlib, got {backend!r}")
    if backend in ("auto", "pyvista"):
        try:
            return _pyvista_image(
                pts, d, faces, lim, window_size, view_up, vdir, title, backdrop_mm, backdrop_faces, point_size
            )
        except Exception:
            if backend == "pyvista":
                raise
    return _matplotlib_image(pts, d, lim, window_size, view_up, vdir, title, backdrop_mm)


def _polydata(pv, pts, faces):
    if faces is None:
        return pv.PolyData(np.asarray(pts, dtype=np.float64))
    f = np.asarray(faces, dtype=np.int64)
    return pv.PolyData(np.asarray(pts, dtype=np.float64), np.hstack([np.full((len(f), 1), 3), f]).ravel())


def _pyvista_image(pts, d, faces, lim, window_size, view_up, vdir, title, backdrop, backdrop_faces, point_size):
    _prepare_vtk_offscreen()
    import pyvista as pv

    mesh = _polydata(pv, pts, faces)
    mesh["deviation [mm]"] = d
    pl = pv.Plotter(off_screen=True, window_size=list(window_size))
    try:
        pl.set_background("white")
        if backdrop is not None:
            bd = _polydata(pv, backdrop, backdrop_faces)
            bkw = {} if backdrop_faces is not None else {"point_size": 2}
            pl.add_mesh(bd, color="lightgrey", **bkw)
        kw = {} if faces is not None else {"point_size": point_size, "render_points_as_spheres": True}
        pl.add_mesh(
            mesh,
            scalars="deviation [mm]",
            cmap="RdBu_r",
            clim=[-lim, lim],
            nan_color="lightgrey",
            scalar_bar_args={"title": title, "color": "black", "n_labels": 5, "fmt": "%.2f"},
            **kw,
        )
        c = pts.mean(axis=0)
        r = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
        pl.camera_position = [tuple(c + 1.7 * r * vdir / np.linalg.norm(vdir)), tuple(c), tuple(view_up)]
        img = pl.screenshot(return_img=True)
    finally:
        pl.close()
    return np.ascontiguousarray(img[..., :3], dtype=np.uint8)


def _matplotlib_image(pts, d, lim, window_size, view_up, vdir, title, backdrop=None):
    import matplotlib.pyplot as plt

    # project on a view plane: x' right, y' up
    z = vdir / np.linalg.norm(vdir)
    up = np.asarray(view_up, dtype=float)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c = pts - pts.mean(axis=0)
    order = np.argsort(c @ z)
    w, h = window_size
    fig, ax = plt.subplots(figsize=(w / 100, h / 100), dpi=100)
    if backdrop is not None:
        b = np.asarray(backdrop, dtype=float) - pts.mean(axis=0)
        ax.scatter(b @ x, b @ y, s=0.5, color="lightgrey", zorder=0)
    sc = ax.scatter((c @ x)[order], (c @ y)[order], c=d[order], s=3, cmap="RdBu_r", vmin=-lim, vmax=lim)
    ax.set_aspect("equal")
    ax.axis("off")
    fig.colorbar(sc, ax=ax, label=title, shrink=0.8)
    fig.tight_layout()
    img = figure_to_array(fig)
    plt.close(fig)
    return img


def figure_to_array(fig) -> np.ndarray:
    """Render a matplotlib figure to an (h, w, 3) uint8 array."""
    fig.canvas.draw()
    return np.ascontiguousarray(np.asarray(fig.canvas.buffer_rgba())[..., :3])


def png_bytes(obj) -> bytes:
    """PNG encoding of a matplotlib figure or an (h, w, 3) uint8 image."""
    buf = io.BytesIO()
    if hasattr(obj, "savefig"):
        obj.savefig(buf, format="png", dpi=100)
    else:
        import matplotlib.image as mpimg

        mpimg.imsave(buf, np.asarray(obj), format="png")
    return buf.getvalue()
